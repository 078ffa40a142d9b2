# The node graph of `dels3d stack`: each node with its params file and optional overrides.
# Later nodes (pose_cnn, pose_gru, segmenter) are added here as entries.
restart: false
nodes:
  - name: map_server
    params: params/map_server.yaml
  - name: renderer
    params: params/renderer.yaml
