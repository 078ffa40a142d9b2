"""The process harness, below nodes and cli (no rclpy at import): starting and stopping node processes, the
stack's configuration and supervisor, and the lifecycle client that drives a managed node's transitions."""
