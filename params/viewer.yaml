viewer:
  ros__parameters:
    host: 127.0.0.1          # 0.0.0.0 serves other machines
    port: 8765               # Foxglove: Open connection -> ws://localhost:8765
    topics: ["/camera/image_raw", "/gnss_imu/pose", "/ground_truth/pose", "/dels3d/pose/cnn", "/dels3d/pose/refined", "/dels3d/path/refined", "/dels3d/render/coarse", "/dels3d/render/refined", "/dels3d/segmentation/color", "/dels3d/map/points", "/diagnostics", "/tf", "/tf_static"]
    queue_depth: 10
