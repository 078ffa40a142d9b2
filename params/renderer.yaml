renderer:
  ros__parameters:
    output_width: 152          # the coarse label map: the pose CNN's input size
    output_height: 128
    refined_width: 304         # the refined label map: the segmenter's prior
    refined_height: 256
    render_depth: false
    tile_radius: 150.0         # m of map kept loaded around the vehicle
    refetch_distance: 25.0     # m moved before asking map_server again
    tile_answer_points: 1000000   # points per tile answer, nearest tiles first; the rest is asked for at once
    splat_range: [0.0, 0.0]    # m, Eq. 2 sizes are mapped into this range; [0, 0]: from the map's point spacing
    lod_pixels: 8.0            # cells where a 5 cm splat is under 8 px draw a thinned subsample (0 = all)
    camera_reliability: best_effort   # camera_info from a driver; reliable for a reliable publisher (bag_replay)
    gnss_timeout_s: 0.5        # camera time without a GPS/IMU pose before the refined pose, predicted, stands in
    gnss_error_after_s: 5.0    # an outage this long is an ERROR in /diagnostics (WARN before)
    gnss_wait_s: 0.4           # a camera frame waits this long (wall) for a GPS/IMU pose after it, then extrapolates
    gnss_max_gap_s: 0.5        # GPS/IMU poses further apart are not interpolated between
    gnss_max_extrapolation_s: 0.1   # past the last GPS/IMU pose at constant velocity; further: the outage path
    gnss_gate: 22.458          # chi-square(6) 0.999: a GPS/IMU pose further from the tracked one is refused; 0: none
    gnss_lost_after_s: 3.0     # refused this long: the tracked pose is lost, relocalize from GPS/IMU
    base_frame: base_link      # the vehicle's frame: /gnss_imu/pose is its pose in map
    camera_frame: camera_optical
    camera_in_base_link: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # x y z qx qy qz qw; identity: from /tf_static
    max_age_s: 0.5           # s; a frame input that waited longer since it was published is skipped
    newest_first: true       # frame inputs at queue depth 1: the newest replaces the one waiting (counted as skipped)
