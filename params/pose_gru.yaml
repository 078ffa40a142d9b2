pose_gru:
  ros__parameters:
    weights: ""              # empty: the weights the package ships (dels3d_ros/weights/pose_gru.safetensors)
    threads: 1
    device: auto             # auto: CUDA when torch sees it, else the CPU; cpu; cuda; cuda:N
    max_gap_s: 1.0           # a longer silence restarts the GRU
    max_jump_m: 15.0         # so does a pose this far from the last estimate
    map_frame: map           # poses in another frame are dropped
    gnss_timeout_s: 0.5      # GPS/IMU older than this (camera time): tracking from the map alone
    # drift of map-only tracking: the covariance gets (rate x outage time)^2 per axis; the mean of
    # `dels3d eval outage --calibrate --round round_00` (0.269 m/s, 0.059 deg/s) and round_01 (0.373, 0.071),
    # SynthTown small's train drives
    outage_drift_m_per_s: 0.32
    outage_drift_deg_per_s: 0.065
    # with odometry (/vehicle/twist) an outage is tracked by the GRU when its weights take odometry (the shipped
    # ones), else by a Kalman filter of the dead reckoning and the pose CNN's poses (core/localization/outage.DeadReckoningFilter);
    # the drift above is then used only where odometry is missing
    base_frame: base_link               # the vehicle's frame: /dels3d/pose/refined is its pose in map
    camera_frame: camera_optical        # /tf_static: base_link -> camera_optical
    camera_in_base_link: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # the renderer's; identity: from /tf_static
    publish_tf: true                    # /tf: map -> odom (odom -> base_link on /tf) or map -> base_link
    odom_frame: odom
    odometry_speed_error: 0.01          # the odometry's speed-scale error (fraction) and gyro bias (deg/s per
    odometry_gyro_error_deg_per_s: 0.05 # axis) the filter assumes: the drive bags' (core/localization/odometry.OdometryNoise)
    # the filter's (a GRU without odometry): the pose CNN's covariance x this before fusing; while tracking, its
    # errors follow the scene and are correlated from frame to frame; from offline runs of the outage on the
    # train drives (round_00, round_01)
    outage_cnn_inflation: 4.0
    path_length: 500         # refined poses on /dels3d/path/refined (nav_msgs/Path, latched); 0: off
