pose_gru:
  ros__parameters:
    weights: ""              # empty: the weights the package ships (dels3d_ros/weights/pose_gru.safetensors)
    threads: 1
    max_gap_s: 1.0           # a longer silence restarts the GRU
    max_jump_m: 15.0         # so does a pose this far from the last estimate
    map_frame: map           # poses in another frame are dropped
    path_length: 500         # refined poses on /dels3d/path/refined (nav_msgs/Path, latched); 0: off
