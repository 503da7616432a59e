# Identification excitation (Fig. 2.7): a torque injected at the feedforward point of one joint.

string TYPE_NONE=none
string TYPE_SWEEP=sweep
string TYPE_SINE_BY_SINE=sine_by_sine

# One of the TYPE_* constants.
string type
# Joint that receives the excitation (joint_1 ... joint_6).
string joint
# Torque amplitude [N*m], motor side.
float64 amplitude
# Sweep: start and end frequency [Hz].
float64 f_start
float64 f_end
# Sweep: duration [s]. Sine-by-sine: ignored (see dwell/settle).
float64 duration
# Sweep: true for a logarithmic sweep, false for linear.
bool logarithmic
# Sine-by-sine: frequencies to visit [Hz], in order.
float64[] frequencies
# Sine-by-sine: minimum excitation time per frequency [s] (rounded up to whole periods).
float64 dwell
# Sine-by-sine: pause between frequencies [s].
float64 settle
# Sweep: raised-cosine fade in and out over the first and last `fade` seconds [s]; 0 = none.
float64 fade
# Sine-by-sine: torque amplitude per frequency [N*m], one per entry of frequencies; empty =
# `amplitude` for every frequency.
float64[] amplitudes
# Load-side posture held during the experiment [rad], joint_1 ... joint_6 (6 values); empty =
# the parameter file's 'identification' posture.
float64[] posture
