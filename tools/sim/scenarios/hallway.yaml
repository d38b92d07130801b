# DreamFlow scenario file (docs/simulator.md, "Scenario files")
image: hallway.png
resolution: 0.1
origin: [0, 0, 0.0]
height_scale: 1
height_offset: 0
negate: 0
name: hallway
start: [0.5, 1.95, 0]
goal: [9.5, 1.95]
