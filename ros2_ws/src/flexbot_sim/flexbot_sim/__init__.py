"""flexbot_sim: the simulated FANUC M-16iB/20-like robot with flexible joints.

Owns the plant's truth (config/m16ib20_truth.yaml, read through truth.py, by the simulator
only), the dynamics of eqs 2.9-2.10 (dynamics.py), encoders and IMU (sensors.py) and the `sim`
node. The schema of the parameter file, the URDF and the two-mass model come from
flexbot_description, the shared ROS plumbing from flexbot_runtime.
"""
