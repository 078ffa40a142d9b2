pose_cnn:
  ros__parameters:
    weights: ""              # empty: the weights the package ships (dels3d_ros/weights/pose_cnn.safetensors)
    threads: 1               # torch threads; the renderer and the GRU share the other core
    device: auto             # auto: CUDA when torch sees it, else the CPU; cpu; cuda; cuda:N
    iterations: 2            # pose CNN passes (declared default 1); more than one renders again from map_path
    map_path: data/synthtown-small/map
    tile_radius: 150.0       # m of map_path held around the pose for those renders (read on demand, as the renderer)
    pairing_capacity: 30     # frames waiting for their image or label map
    align: false             # true: the image registered to the map after the CNN (needs map_path; params/stack_align.yaml)
    segmenter_weights: ""    # for align: the segment CNN without a prior; empty: the one the package ships
    camera_reliability: best_effort   # camera drivers; reliable for a reliable publisher (bag_replay)
    image_transport: raw     # raw: sensor_msgs/Image (rgb8, bgr8, mono8, bayer_*); compressed: JPEG/PNG on /camera/image_raw/compressed
    rectify: true            # with /camera/camera_info's distortion (K, D -> P); false: images rectified already
    camera_info_wait_s: 0.5  # at configure: a camera_info of an aspect the weights were not trained for is refused
    # for align, /vehicle/twist: the vehicle's frames, as pose_gru's (the twist of base_frame moved to the camera)
    base_frame: base_link
    camera_frame: camera_optical
    camera_in_base_link: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # identity: from /tf_static
    max_age_s: 0.5           # s; a frame input that waited longer since it was published is skipped
    newest_first: true       # frame inputs at queue depth 1: the newest replaces the one waiting (counted as skipped)
