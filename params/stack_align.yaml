# params/stack.yaml's graph with the alignment (issue 36): pose_cnn registers each image's segmentation to the
# map after its passes and publishes that pose (core/localization/align_track.py), and pose_gru smooths with the GRU trained on
# such poses (`dels3d train pose-gru --variant align`). `make demo` runs this graph.
restart: false
nodes:
  - name: map_server
    params: map_server.yaml
  - name: renderer
    params: renderer.yaml
  - name: pose_cnn        # image + coarse label map -> CNN pose -> aligned pose
    params: pose_cnn.yaml
    parameters:
      align: true
  - name: pose_gru        # aligned poses over time -> refined pose with covariance
    params: pose_gru.yaml
    parameters:
      weights: pose_gru_align.safetensors   # a bare name: the package's file of that name
  - name: segmenter
    params: segmenter.yaml
