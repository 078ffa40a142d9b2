segmenter:
  ros__parameters:
    weights: ""              # empty: the package's segnet_pose_rnn (the segment CNN with the label prior)
    fallback_weights: ""     # empty: the package's segnet (the image alone, for frames without a label map)
    threads: 1               # torch threads
    device: auto             # auto: CUDA when torch sees it, else the CPU; cpu; cuda; cuda:N
    prior_timeout_s: 0.5     # an image waits this long for its label map, then is segmented alone
    overlay_alpha: 0.5       # class colours over the image on /dels3d/segmentation/color
    pairing_capacity: 30     # frames waiting for their image or label map
    camera_reliability: best_effort   # camera drivers; reliable for a reliable publisher (bag_replay)
    image_transport: raw     # raw: sensor_msgs/Image (rgb8, bgr8, mono8, bayer_*); compressed: JPEG/PNG on /camera/image_raw/compressed
    rectify: true            # with /camera/camera_info's distortion (K, D -> P); false: images rectified already
    camera_info_wait_s: 0.5  # at configure: a camera_info of an aspect the weights were not trained for is refused
    max_age_s: 0.5           # s; a frame input that waited longer since it was published is skipped
    newest_first: true       # frame inputs at queue depth 1: the newest replaces the one waiting (counted as skipped)
