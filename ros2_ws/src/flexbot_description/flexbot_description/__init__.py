"""FlexBot robot description: URDF, nominal parameters, two-mass joint model (no rclpy)."""
