# DreamFlow scenario file (docs/simulator.md, "Scenario files")
image: pits-0.3-seed3.png
resolution: 0.1
origin: [0, 0, 0.0]
height_scale: 1.610285
height_offset: -0.68831456
negate: 0
name: pits-3-d0.3
start: [6.6312284, 0.6464686, 2.5981667]
goal: [3.2926917, 1.9261143]
