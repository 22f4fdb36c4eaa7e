# lab.yaml's obstacles as a ROS map_server / Nav2 map (make_lab_map.py writes it).
image: lab_map.pgm
mode: trinary
resolution: 0.05
origin: [-2.0, -1.0, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.25
