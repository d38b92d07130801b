# DreamFlow scenario file (docs/simulator.md, "Scenario files")
image: maze-easy.png
resolution: 0.1
origin: [0, 0, 0.0]
height_scale: 1
height_offset: 0
negate: 0
name: maze-easy
start: [1, 1, 1.5707964]
goal: [1, 5.5]
