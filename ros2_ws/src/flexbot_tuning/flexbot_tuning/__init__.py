"""flexbot_tuning: supervision nodes that drive the servo between task iterations.

Cores (no rclpy): identification (frf, closed_loop, fitting, step_id: sec 2.5, eqs 5.1-5.6),
extremum-seeking tuning (esc, barrier, stepsize, initial_gains: ch. 3), the DOB framework's
analysis (dob_analysis: ch. 4), input shaping (trajectory_modification, ilc, shapers: ch. 5).
Nodes: tuner, identifier, shaper (actions /flexbot/tuning/tune, /flexbot/identification/identify,
/flexbot/shaping/shape), with command-line front ends tune, identify, shape and the DOB
stable-range study dob_range.
"""
