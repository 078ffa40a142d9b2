pose_gru:
  ros__parameters:
    weights: ""              # empty: the weights the package ships (dels3d_ros/weights/pose_gru.safetensors)
    threads: 1
    max_gap_s: 1.0           # a longer silence restarts the GRU
    max_jump_m: 15.0         # so does a pose this far from the last estimate
    map_frame: map           # poses in another frame are dropped
    gnss_timeout_s: 0.5      # GPS/IMU older than this (camera time): tracking from the map alone
    # drift of map-only tracking: the covariance gets (rate x outage time)^2 per axis; the mean of
    # `dels3d eval outage --calibrate --round round_00` (0.269 m/s, 0.059 deg/s) and round_01 (0.373, 0.071),
    # SynthTown small's train drives
    outage_drift_m_per_s: 0.32
    outage_drift_deg_per_s: 0.065
    path_length: 500         # refined poses on /dels3d/path/refined (nav_msgs/Path, latched); 0: off
