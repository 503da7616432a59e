"""Shared ROS plumbing of the FlexBot per-sample nodes (codecs, stream QoS, spinning)."""
