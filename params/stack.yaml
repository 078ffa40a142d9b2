# The node graph of `dels3d stack`: each node with its params file (a relative path: beside this file, else from the
# working directory) and optional overrides (parameters).
# Image + GPS/IMU pose in; refined pose and segmentation out (docs: README, "The node graph").
restart: false
nodes:
  - name: map_server      # the semantic map: tiles on request, the road grid, a viewer cloud
    params: map_server.yaml
  - name: renderer        # label maps at the coarse pose (pose CNN input) and at the refined pose (segmenter prior)
    params: renderer.yaml
  - name: pose_cnn        # image + coarse label map -> corrected pose
    params: pose_cnn.yaml
  - name: pose_gru        # corrected poses over time -> refined pose with covariance
    params: pose_gru.yaml
  - name: segmenter       # image + label map at the refined pose -> per-pixel classes
    params: segmenter.yaml
