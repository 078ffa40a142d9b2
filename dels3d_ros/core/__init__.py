"""The dels3d library: pure Python, numpy and torch. Nothing below here imports rclpy."""
