# Sampled signals of one iteration, returned by servo/run_iteration when asked.
# Every 2-D signal is stored row-major as samples x joints (index k*n_joints + j).

string[] joint_names
# Sample times from the start of the iteration [s].
float64[] time
# Motor-side reference and measurement [rad, rad/s, motor side].
float64[] motor_position_ref
float64[] motor_velocity_ref
float64[] motor_position
float64[] motor_velocity
# Load-side reference and ground truth [rad, load side].
float64[] load_position_ref
float64[] load_position
# Motor torque command [N*m], its feedforward part [N*m] and the injected excitation [N*m].
float64[] torque
float64[] feedforward
float64[] excitation
# Tool0 linear acceleration from the IMU, gravity removed, base frame [m/s^2], samples x 3.
# Reserved: the servo does not subscribe to the IMU and leaves it empty; the identifier and the
# shaper capture /flexbot/imu per sample themselves (flexbot_tuning ImuCapture).
float64[] tool_acceleration
