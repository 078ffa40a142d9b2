bag_replay:
  ros__parameters:
    bag_path: data/bags/synthtown-small-test
    rate: 1.0
    loop: false
    start_offset: 0.0
    duration: 0.0             # s; 0 plays to the end
    topics: [""]              # empty: every topic of the bag
    remap: [""]               # e.g. ["/camera/image_raw:=/cam0/image"]
    wait_for_subscribers: 1   # every topic needs a subscriber before the first message
    topic_subscribers: [""]   # "topic:=n": that topic needs n (the graph's known readers; dels3d demo sets them)
    topic_readers: [""]       # "topic:=node,node": those nodes must subscribe to it first (dels3d demo sets them)
    wait_timeout: 30.0
    wait_for_ready: ""        # e.g. /dels3d/render/ready: a latched Bool that must read true first
    ready_timeout: 60.0
    initial_pose_from: ""     # e.g. /gnss_imu/pose: its first message goes out on /initialpose while waiting
    queue_depth: 100
    progress_period: 5.0      # s between progress lines; 0: none
    publish_clock: false
    lockstep_topic: ""        # e.g. /camera/image_raw: its next message waits until lockstep_answers answered it
    lockstep_answers: [""]    # e.g. ["/dels3d/pose/refined", "/dels3d/segmentation"] (what dels3d demo waits for)
    lockstep_timeout: 10.0    # s; then the next frame goes anyway, counted
