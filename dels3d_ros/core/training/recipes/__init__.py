"""The training recipes, one module per model: a recipe dataclass in, the weights and their sidecar out (the CLI
only parses and writes). Light at import: the CLI reads the variants here for its --help."""

# the pose CNN's variants -> (the weights' stem, its samples' options)
POSE_CNN_VARIANTS = {"semantic": ("pose_cnn", {}),
                     "no-semantic": ("pose_cnn_no_semantic", {"road_prior": False, "class_weights": False}),
                     "posenet": ("posenet", {})}
# the pose GRU's variants (what measures its drives) -> the weights' stem
POSE_GRU_VARIANTS = {"cnn": "pose_gru", "no-cnn": "pose_gru_no_cnn", "align": "pose_gru_align"}
# the segment CNN's priors (--prior) -> the weights' stem
SEGNET_PRIORS = {"none": "segnet", "gt": "segnet_gt", "pose-cnn": "segnet_pose_cnn", "pose-rnn": "segnet_pose_rnn"}
# the GRUs whose variances `train calibrate` scales -> the evaluation row (evaluation/protocol) whose chain ends in it
CALIBRATED_CHAINS = {"pose_gru": "cnn_rnn_it2", "pose_gru_align": "cnn_align_rnn"}
