# A ROS map_server-style occupancy image (black = occupied) read as
# heights: negate turns black into full scale, 1.0 m; white (254) is
# 0.004 m. No start or goal: they are sampled from the seed.
image: rooms.pgm
resolution: 0.1
origin: [0.0, 0.0, 0.0]
height_scale: 1.0
height_offset: 0.0
negate: 1
occupied_thresh: 0.65
free_thresh: 0.196
