# Result of one task iteration of the servo (topic /flexbot/servo/iteration and the
# response of servo/run_iteration).

string STATUS_OK=ok
string STATUS_UNSTABLE=unstable
string STATUS_LIMIT=limit
string STATUS_TIMEOUT=timeout
string STATUS_ABORTED=aborted

# header.stamp: (sim) time at which the iteration finished.
std_msgs/Header header
# Running iteration counter of the servo (1 for the first iteration since start).
uint32 iteration
# Task name (e.g. arc:joint_1) or "trajectory" for an explicit trajectory.
string task
# Servo mode during the iteration: pid, dob or identification.
string mode
# One of the STATUS_* constants.
string status
# Human-readable explanation of the status.
string message
# (Sim) time of the first and last sample of the iteration.
builtin_interfaces/Time start_time
builtin_interfaces/Time end_time
# Number of servo samples run.
uint32 samples
# Servo sample time [s].
float64 sample_time
# Cost of eq. 3.27: sum over samples of e_m' W1 e_m + de_m' W2 de_m [rad^2 and (rad/s)^2 weighted].
float64 cost
# Weights used (scalars applied to every joint): W1 on position error, W2 on velocity error.
float64 w1
float64 w2
# Joint names, the order of every per-joint array below.
string[] joint_names
# Per-joint share of the cost [same unit as cost].
float64[] joint_cost
# Motor-side position error RMS and maximum absolute value [rad, motor side].
float64[] motor_error_rms
float64[] motor_error_max
# Motor-side velocity error RMS [rad/s, motor side].
float64[] motor_velocity_error_rms
# Load-side position error (ground truth vs load reference) RMS and maximum [rad, load side].
float64[] load_error_rms
float64[] load_error_max
# Load-side cost: eq. 3.27 on the load-side error in motor units, sum of W1 (N e_l)^2 +
# W2 (N de_l)^2 (de_l by central differences) [same unit as cost]; NaN without ground truth.
float64 load_cost
float64[] load_joint_cost
# Peak absolute motor torque commanded [N*m].
float64[] peak_torque
# Number of samples in which a joint's torque command was saturated at its limit.
uint32[] saturation_count
# Gains in effect during the iteration.
JointGains[] gains
