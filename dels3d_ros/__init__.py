"""dels3d: DeLS-3D localization and segmentation against a semantic 3D map, as ROS 2 nodes."""

__version__ = "0.1.0"
