recorder:
  ros__parameters:
    output: data/bags/recorded
    topics: ["/dels3d/render/coarse"]
    queue_depth: 100
