"""Identification of one joint, experiment -> estimate -> fit (dissertation sec 2.5, sec 5.3).

The functional core of the identifier node (flexbot_tuning.identifier_node); no rclpy.  The node
validates a goal with :func:`make_spec`, runs the blocks of :func:`plan_blocks` through the
servo (set_mode identification + run_iteration, or for the step method set_trajectory +
run_iteration in pid mode), turns each finished iteration into a :class:`Record` and hands the
records to :func:`identify`.  Offline (identification_bag.py) the records come from an MCAP file
instead; the same :func:`identify` then gives the same result, because it reads only what a
record holds: the injected torque, the encoders, the gains the servo reported and the time base.

**Postures** (the role of Fig 2.8, "robot postures for system identification", one per joint;
the text does not show them): J1 and J4-J6 are identified at the parameter file's
'identification' posture [0, 0.6, 0.6, 0, -pi/2, 0] (upper arm 0.6 rad forward, forearm level,
tool pointing down), J2 and J3 at the same posture with the forearm folded down, q3 =
DECOUPLED_Q3 = -1.6 rad (:func:`default_posture`).  Diagonal of the nominal mass matrix at the
'identification' posture, with the 2 kg payload [kg m^2]: J1 48.8 (home 17.1, arm stretched to
q2 = 1.0, q3 = 0.3: 72.0), J2 63.6 (home 54.5, the largest reachable about 66), J3 9.2 (10.2
with the wrist straight), J4 0.177 (the largest: J5 = -90 deg puts the wrist and payload off
the J4 axis; 0.109 at zero), J5 0.0905 and J6 0.0068 (constant).  So J1 sees a large load
inertia of a working posture (2.8x its home value, like a robot reaching over a table), J2 and
J3 carry gravity (the reducers are preloaded, as in operation: no backlash crossing), and the
tool pointing down leaves J5 and J6 without a gravity torque.  J1 is not taken at full reach
because J2's gravity torque would grow from 419 to 573 N m for 48 % more J1 inertia.

Why J2 and J3 need their own posture: eq 2.7 is a one-joint model, and it holds only where the
joint's load is not coupled to another flexible joint.  At the 'identification' posture the
nominal mass matrix has M23 = -17.3 kg m^2 against M22 = 63.6 and M33 = 9.2, a coupling
M23 / sqrt(M22 M33) = 0.72: J2's load then moves J3's load through J3's own spring, the J2 record
shows J3's 9.5-11 Hz mode and the eq 2.7 fit locks onto it (measured on the stack: J2
antiresonance / resonance -32 / -40 %, k_2 -73 %; J3 -4 / -6 %, k_3 -23 %, both against the
truth's eq 2.7 at that posture; a linear model of the coupled plant with the other joints held
by their Table 2.1 loops gives the same -32 / -39 / -69 % and -4 / -6 / -21 %, so the coupling
is the cause, not the estimator).  M23 depends on q3 alone and vanishes at q3 = -1.595 rad in
the nominal model (coupling 0.02 at -1.6 rad; the off-diagonal terms to J1 stay below 0.03);
there the same linear model puts the eq 2.7 fits of J2 and J3 within 0.7 % of the truth's eq
2.7 values (measured on the stack with eq 2.7 alone: J2 -0.5 / -1.9 %, k_2 -11 %, which the
coupling does not explain: the load side's friction and the reducer's transmission error do,
see Fits; J3 within 0.2 %).  The price: J2's load inertia is 28.9 instead of 63.6
kg m^2 (its nominal modes move from 14.7 / 19.7 Hz to 21.8 / 25.4 Hz, still below the
wrist's; J_l / (N^2 J_m) falls to 0.36, so k_2 becomes sensitive to the resonance), and J2's
gravity torque drops from 417 to 272 N m (J3: 31 N m, still one-signed).  A goal may name
another posture
(parameter-file name or six angles); the servo then holds that one
(flexbot_msgs/Excitation.posture).

**Sweep in blocks**: the dissertation's sweep is one 1-100 Hz chirp over 180 s.  Here it runs as
consecutive servo iterations ("blocks", default about 15 s each) that together sweep the band at
the same logarithmic rate: block i sweeps its share [f_i, f_i+1] at full amplitude, extended by
a raised-cosine fade of ``fade`` seconds and a margin of 1 s at full amplitude at both ends (the
sweep continues at the same rate through them; the margins are not analysed, so the H1 segments
stay clear of the fades and of the record's end, where the response would ring on). Why: (1) J1
runs with K_p = K_v = 0 (Table 2.1) and drifts: with 4 N m its position wanders by 0.1 rad in 20
s and a 180 s chirp would hit the servo's 0.2 rad abort; every block starts from the servo's
reset at the posture.  (2) Feedback and cancel per block (the action's contract), and the signals
of one block (about 10 MB) instead of 160 MB in one service response.  Each block's FRF is the H1
estimate of its own record (flexbot_tuning.frf.h1_frf) kept inside the block's full-amplitude
band, which is read back from the record's excitation (the envelope and instantaneous frequency
of its analytic signal), so a recorded run gives the same bands.

**The wrist's sweep**: a block's torque is capped at the excursion of the free inertia at its
lowest frequency (plan_blocks), so a block of J5 or J6 spanning 2.7-11.6 Hz of a 60 s sweep gets
0.077 / 0.015 N m, below FRICTION_MARGIN x their nominal Coulomb friction (0.137 / 0.058 N m),
and no point of the eq 3.17 fit band (1-8 Hz) is clear of friction.  Where the standard blocks
leave the fit band so (J5, J6; not J4, whose second block clears it from 3.2 Hz),
:func:`wrist_edges` moves the start of the block in which the torque could clear it to the
lowest frequency where the cap with WRIST_EXCURSION (0.1 rad, half the servo's abort; at most
half the posture's distance to the joint limits) reaches WRIST_HEADROOM x FRICTION_MARGIN x the
friction, and gives that block this bound (the first block is split instead).  The sweep keeps
its band, rate and total duration; J1-J4's blocks are unchanged.  The cap is the steady
excursion; the fade's velocity offset adds a drift that the joint's damping and friction stop:
the nominal free inertia with its nominal damping and friction, integrated sample by sample,
reaches 0.10 rad in that block (test_identification), frictionless it would drift to about
0.5 rad (J4's standard second block: 0.055 / 0.20 rad).

**Sine by sine, torque per frequency**: one servo iteration per tone; each tone starts in
sine phase (flexbot_control.excitation.sine_by_sine), so a joint without position feedback (J1
and J4-J6 in Table 2.1) gets a mean velocity A / (J w) at the start that it integrates into a
drift (J1 at 2 Hz with 4 N m: past the servo's 0.2 rad abort).  :func:`tone_excursion` predicts
the load-side excursion of a tone from the nominal model (the free inertia J, its viscous
damping with the servo's velocity gain, and the Coulomb friction as its describing function on
the tone: the averaged equation J dv/dt = -D v - F_c (2/pi) asin(v / v0), v0 = A / (J w)), and
:func:`plan_blocks` lowers each tone's amplitude (Excitation.amplitudes) until the prediction is
within ``tone_excursion`` (default 0.1 rad, half the abort).  The nominal friction is below the
truth's, so the prediction errs on the large side.

**Closed loop -> open loop** (eqs 2.13-2.20): G_cl = u_ref -> encoder velocity (the
backward-difference velocity the servo uses), C(z) the sampled cascade with the gains the
servo REPORTED for the iteration (IterationResult.gains: the controller actually running),
closed_loop.open_loop(output='velocity_bd') and frf.sampled_to_continuous remove the loop, the
difference and the hold: the continuous u -> dtheta_m of eq 2.7.

**Fits**: J1-J3 eq 2.7 (fitting.fit_two_mass, N from the nominal model, band default 2-30 Hz,
weights |H| / std of the estimate, bins below coherence 0.8 dropped) with two terms of eqs
2.9-2.10 that eq 2.7 leaves out and that biased k_2 by -10.5 % (README): the load side's
damping to ground D_l (its viscous friction and the describing function of its Coulomb friction,
15 N m at J2 against a spring damping of a few hundred N m s/rad: alone -4 % on k_2, measured
on a sim run without transmission error), and the load side's effective ratio N_e.  Why N_e:
the RV reducer's transmission error q~ = A sin(h theta + phi) (eq 2.1, h = 8) changes the
deflection theta/N - q - q~ by 1/N - A h cos(h theta + phi) per motor radian; in the blocks
that hold the modes the motor moves by a few hundredths of a radian, so the load sees a ratio
N_e fixed by the posture (J2 at its posture: up to 1.09 N), while eq 2.10 feeds the reducer
torque back with 1/N.  The motor side then shows k_j / (N N_e) and no fit of u -> dtheta_m
alone can tell N_e from k_j (-6 % on k_2).  The load side seen by the tool IMU gives the
transmissibility theta_l / theta_m, which is fitted together with u -> dtheta_m below 0.8 x the
antiresonance (T_BELOW; there it is N_e^-1 / (1 - (w/w_a)^2) whatever the amplitude-dependent
friction does to the notch) and separates them, at the points whose T is good enough
(MIN_COHERENCE of T's H1 coherence; sine by sine :func:`_lockin_quality`, from the lock-in's
standard errors: the broadband snr it used before judged the IMU by all its noise and left out
every J2 tone below 13 Hz, so J2's sine by sine fell back to the motor side).  Without the IMU
over every iteration, or with fewer than fitting.T_MIN_POINTS such points, the fit is the motor
side's alone; the result's message says which (TwoMassFit.load_note).

**The load side from the IMU** (sec 2.5's third measurement; a real M-16iB has no load
encoder, and the sim's ground truth IterationSignals.load_position is never used for an
estimate, DESIGN.md sec 7): /flexbot/imu's specific force f in tool0, captured per servo sample
on the iteration's grid (or read back from a record; IterationSignals.tool_acceleration is not
filled by the servo).  Linearised about the identification posture with the NOMINAL kinematics
(:func:`imu_load`), a load-side deflection theta_k of joint k gives f = V_k theta_k'' + G_k
theta_k: V_k the LOCAL Jacobian's linear column (r d: lever arm and direction), G_k = e_k x R^T g
the tool's tilt under gravity (f = a - R^T g; 0 for J1's vertical axis).  Joint j is solved for
together with the flexible joints whose axes are parallel to its own (J2 with J3): at J2's folded
posture the tool0 origin is 0.037 m from J2's axis and 0.74 m from J3's, so J3's small
deflection under J2's excitation (its mode at 9.5-11 Hz) would swamp J2's in the projection on
d_2 alone (measured: +0.4..+0.65 dB on T at 10-15 Hz, k_2 -6.4 %); with the two columns, the x
and z axes of the IMU separate them (least squares, ImuLoad.projection p(w), theta_j = p . f).
T = (p . H_u->f) / (p . H_u->z), z = V_j theta_m'' + G_j theta_m the same operator on the motor
encoder (central differences), from the sweep's H1 or the tone's lock-in: dividing by the
operator at the bin's centre instead was biased by the leakage over a bin, which weights w^2
unevenly (0.4 dB in the lowest bins, N_e +2.9 % on a linear model: test_identification).  What
the projection neglects: the joints with non-parallel axes (J1 under J2's excitation, the
wrist's modes, 30-65 Hz, above the fit band) and a third parallel axis (J5, whose deflection the
IMU's two in-plane axes cannot separate from J2's and J3's); the centripetal terms (second order
in the oscillation's velocity); the nominal model's kinematic errors in V and G; the IMU's noise
and bias (the bias is constant: the detrending removes it).

J4-J6 the damped
inertia of eq 3.17 (fitting.fit_damped_inertia, 1-8 Hz) with the frequency up to which it
holds.

**Step** (sec 5.3): with ``ilc_iterations`` > 0 (the action's default 20, sec 5.4) the shaper's
own routine, flexbot_tuning.shaping.identify_step: a fast motor-side step (0.1 rad by default,
ILC_STEP_AMPLITUDE: 0.2 rad at J1's identification posture, J_l 49 kg m^2, asked the ILC for
more than the 40 N m limit) made exact by ILC on an added feedforward, eqs 5.1-5.6 on the best
run's IMU (captured per sample; k_j, d_j come from it, :func:`step_result` ``source``) and on its
load position (in the sim the ground truth: reported beside, to judge the IMU's).  The analysis is STEP_METHOD, step_id's
'ode': the load side's ODE with its tanh Coulomb friction (v_s the nominal model's), driven by
the motor's measured motion (encoder / N: the ILC holds the motor only up to a residual the
resonant load answers), fitted as an output error, the nominal D_l taken off (the decay's
damping is d_j + D_l): step_id's module docstring.  Beside it (k_j_single_mass_<source>, ...)
eqs 5.1-5.6 as printed, SINGLE_MASS_METHOD: the damped sinusoid with a Coulomb term in the
envelope, the motor taken as held (J1's d_1 +26 %, J2's x3.6).  With ``ilc_iterations`` 0 the
plain step: the motor-side step of sec 5.4 (0.2 rad on the joint in ``rise`` s, hold ``hold`` s,
back) in pid mode; flexbot_tuning.step_id on the free decay during the hold, from two sources:
the IMU (k_j, d_j by default) and the load-side position (IterationSignals.load_position, in the
sim its ground truth) (the tool's specific
force projected on the direction the joint moves the tool0 origin, from the nominal kinematics
at the held posture: the tangential acceleration r ddq_j), J_l from the nominal model at the
posture.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from flexbot_tuning import closed_loop, fitting, frf, step_id

__all__ = ['JOINT_NAMES', 'METHODS', 'DEFAULT_AMPLITUDE', 'STEP_AMPLITUDE', 'Spec', 'Block',
           'Record', 'FrfEstimate', 'Result', 'make_spec', 'plan_blocks', 'default_frequencies',
           'estimate_frf', 'fit_response', 'analyse_step', 'identify', 'step_points',
           'step_result', 'imu_step', 'STEP_SOURCES',
           'imu_direction', 'imu_load', 'ImuLoad', 'imu_on_grid', 'check_record', 'default_posture', 'tone_excursion',
           'tone_amplitude', 'DECOUPLED_Q3', 'sweep_cap', 'wrist_edges']

JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))
METHODS = ('sweep', 'sine_by_sine', 'step')
FLEXIBLE = (0, 1, 2)               # J1-J3: eq 2.7; J4-J6: eq 3.17
# Default torque amplitudes [N m, motor side]: 10 % of the torque limit for J1-J3 (about 16x
# the motor's Coulomb friction of 0.25 N m incl. the load side's 15 N m / N: the friction's
# equivalent damping 4 F_c / (pi V) then adds a few degrees of phase instead of 25-40), 10 %
# for J4-J6.
DEFAULT_AMPLITUDE = (4.0, 4.0, 2.0, 0.5, 0.5, 0.25)
STEP_AMPLITUDE = 0.2               # rad, load side (sec 5.4)
ILC_STEP_AMPLITUDE = 0.1           # rad: the ILC step's default (module docstring, Step)
STEP_METHOD = 'ode'                # step_id's analysis of the decay (module docstring)
SINGLE_MASS_METHOD = 'fit_coulomb'  # eqs 5.1-5.6 as printed, beside it (Coulomb envelope)
DEFAULT_SWEEP = {'f_start': 1.0, 'f_end': 100.0, 'duration': 180.0}
DEFAULT_DWELL = 2.0
DEFAULT_SETTLE = 1.0
DEFAULT_BLOCK = 15.0               # s of sweep per servo iteration
DEFAULT_FADE = 0.5                 # s of raised-cosine fade at each end of a block
DEFAULT_MARGIN = 1.0               # s of full amplitude at each end of a block not analysed
DEFAULT_RESOLUTION = 0.2           # Hz, Welch bins of the sweep's H1 estimate (5 s segments)
MIN_COHERENCE = 0.8
DECOUPLED_Q3 = -1.6                # rad: J2/J3 identification posture (module docstring)
TONE_EXCURSION = 0.1               # rad, load side: predicted excursion bound of a tone
TWO_MASS_BAND = (2.0, 30.0)
INERTIA_BAND = (1.0, 8.0)
T_BELOW = 0.8                      # transmissibility fitted below 0.8 x the antiresonance
# eq 3.17 is fitted where the injected torque A is at least FRICTION_MARGIN x the Coulomb
# friction F_c: the friction's describing function adds a damping 4 F_c / (pi V) on the velocity
# amplitude V = A / (J w), a phase of atan(4 F_c / (pi A)) against the inertia line, within the
# validity's 10 deg for A >= 4 / (pi tan 10 deg) F_c = 7.2 F_c
FRICTION_MARGIN = 4.0 / (math.pi * math.tan(math.radians(10.0)))
# The wrist's sweep block that starts where the torque clears the friction (plan_blocks,
# module docstring: the wrist's sweep): WRIST_HEADROOM x FRICTION_MARGIN x the nominal Coulomb
# friction (the friction's phase 5 deg at the nominal friction, 10 deg at twice it: friction is
# the least certain nominal parameter), excursion bound WRIST_EXCURSION (the tones' bound, half
# the servo's 0.2 rad abort; at most half the posture's distance to the joint's limits)
WRIST_HEADROOM = 2.0
WRIST_EXCURSION = TONE_EXCURSION


def default_frequencies(f_start=1.5, f_end=40.0, count=24):
    """The default sine-by-sine frequencies [Hz]: ``count`` points spaced logarithmically."""
    return [float(f'{f:.3g}') for f in np.geomspace(f_start, f_end, count)]


def default_posture(params, j):
    """The identification posture of joint index ``j`` (module docstring, Postures): the
    parameter file's 'identification' posture, for J2 and J3 with q3 = DECOUPLED_Q3 (where the
    nominal J2-J3 inertia coupling vanishes).  Returns (q (6,), name)."""
    q = np.asarray(params.posture('identification'), dtype=float).copy()
    if j in (1, 2):
        q[2] = DECOUPLED_Q3
        return q, f'identification, q3 = {DECOUPLED_Q3:g} (J2-J3 decoupled)'
    return q, 'identification'


# ----------------------------------------------------------------------------------- the goal
@dataclass
class Spec:
    """A validated goal.  posture: (6,) load side [rad]; amplitude [N m]; band (f_lo, f_hi)
    [Hz] of the analysis; the rest as in flexbot_msgs/action/Identify."""
    joint: str
    method: str
    amplitude: float
    f_start: float
    f_end: float
    duration: float
    frequencies: list
    dwell: float
    settle: float
    posture: np.ndarray
    posture_name: str
    block_duration: float = DEFAULT_BLOCK
    fade: float = DEFAULT_FADE
    upper: float | None = None          # the joint's upper position limit [rad] (the step)
    ilc_iterations: int = 0             # the step's ILC iterations (0: the plain step)
    lower: float | None = None          # the joint's lower position limit [rad] (the sweep)

    @property
    def j(self) -> int:
        return JOINT_NAMES.index(self.joint)


def _num(name, v):
    try:
        v = float(v)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a number, got {v!r}') from exc
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {v!r}')
    return v


def make_spec(goal: dict, params, dt: float, block_duration: float = DEFAULT_BLOCK,
              fade: float = DEFAULT_FADE) -> Spec:
    """Validate a goal (a dict with the fields of Identify.Goal; missing or 0 = default) against
    the nominal ``params`` (torque and position limits, postures) and the servo period ``dt``.
    Raises ValueError naming the field and the allowed range; changes nothing."""
    joint = goal.get('joint', '')
    if joint not in JOINT_NAMES:
        raise ValueError(f'unknown joint {joint!r}; valid: {", ".join(JOINT_NAMES)}')
    j = JOINT_NAMES.index(joint)
    method = goal.get('method') or 'sweep'
    if method not in METHODS:
        raise ValueError(f'unknown method {method!r}; valid: {", ".join(METHODS)}')
    lim = float(params.torque_limit[j])
    amp = _num('amplitude', goal.get('amplitude', 0.0) or 0.0)
    ilc = goal.get('ilc_iterations', 0) or 0
    if isinstance(ilc, (bool, np.bool_)) or not float(ilc).is_integer() or ilc < 0:
        raise ValueError(f'ilc_iterations must be an integer >= 0, got {ilc!r}')
    ilc = int(ilc) if method == 'step' else 0
    if method == 'step':
        amp = amp or (ILC_STEP_AMPLITUDE if ilc else STEP_AMPLITUDE)
        if not 0 < amp <= 0.5:
            raise ValueError(f'step amplitude must be in (0, 0.5] rad (load side), got {amp}')
    else:
        amp = amp or DEFAULT_AMPLITUDE[j]
        if amp < 0 or amp > lim:
            raise ValueError(f'amplitude {amp:g} N m is beyond the torque limit of {joint} '
                             f'({lim:g} N m); allowed (0, {lim:g}]')
    nyq4 = 0.25 / dt
    f0 = _num('f_start', goal.get('f_start', 0.0) or DEFAULT_SWEEP['f_start'])
    f1 = _num('f_end', goal.get('f_end', 0.0) or DEFAULT_SWEEP['f_end'])
    duration = goal.get('duration', 0.0)
    duration = DEFAULT_SWEEP['duration'] if duration == 0 else _num('duration', duration)
    dwell = goal.get('dwell', 0.0)
    dwell = DEFAULT_DWELL if dwell == 0 else _num('dwell', dwell)
    settle = _num('settle', goal.get('settle', 0.0) or 0.0) or DEFAULT_SETTLE
    freqs = [float(f) for f in (goal.get('frequencies') or [])]
    if method == 'sweep':
        if f0 <= 0 or f1 <= 0:
            raise ValueError(f'f_start and f_end must be > 0 Hz, got {f0:g}, {f1:g}')
        if f0 >= f1:
            raise ValueError(f'f_start ({f0:g} Hz) must be below f_end ({f1:g} Hz)')
        if f1 > nyq4:
            raise ValueError(f'f_end {f1:g} Hz is above a quarter of the sample rate '
                             f'({nyq4:g} Hz at {1 / dt:g} Hz): the hold and the backward '
                             'difference distort the record there')
        if duration <= 0:
            raise ValueError(f'duration must be > 0 s, got {duration:g}')
        if duration < 2.0:
            raise ValueError(f'duration {duration:g} s is too short for a sweep (>= 2 s)')
    if method == 'sine_by_sine':
        if not freqs:
            raise ValueError('the frequency list is empty: give at least one frequency [Hz] '
                             f'(e.g. the default set {default_frequencies()[:3]} ...)')
        bad = [f for f in freqs if not (math.isfinite(f) and 0 < f <= nyq4)]
        if bad:
            raise ValueError(f'frequencies must be in (0, {nyq4:g}] Hz (a quarter of the sample '
                             f'rate), got {bad}')
        if dwell <= 0:
            raise ValueError(f'dwell must be > 0 s, got {dwell:g}')
    if settle < 0:
        raise ValueError(f'settle must be >= 0 s, got {settle:g}')
    # posture
    name = goal.get('posture') or ''
    pos = list(goal.get('posture_positions') or [])
    if name:
        q = params.posture(name)                  # ValueError for an unknown name
    elif pos:
        q = np.asarray(pos, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f'posture_positions must be 6 finite angles [rad], got {pos}')
        name = 'explicit'
    else:
        q, name = default_posture(params, j)
    lo, hi = np.asarray(params.position_lower), np.asarray(params.position_upper)
    if np.any(q < lo) or np.any(q > hi):
        raise ValueError(f'posture {np.round(q, 4).tolist()} is outside the joint limits')
    if method == 'step' and not (lo[j] <= q[j] + amp <= hi[j] or lo[j] <= q[j] - amp <= hi[j]):
        raise ValueError(f'a {amp:g} rad step of {joint} from {q[j]:g} rad leaves its limits')
    return Spec(joint, method, amp, f0, f1, duration, freqs, dwell, settle, q, name,
                float(block_duration), float(fade), float(hi[j]), ilc, float(lo[j]))


# --------------------------------------------------------------------------------- the blocks
@dataclass
class Block:
    """One servo iteration of the experiment: ``excitation`` (the fields of
    flexbot_msgs/Excitation, for set_mode identification) or ``trajectory`` (step: times and
    positions for set_trajectory); ``f_report`` the frequency for the feedback [Hz]."""
    index: int
    count: int
    excitation: dict | None
    trajectory: dict | None
    f_report: float
    duration: float


def tone_duration(f, dwell, settle, min_periods=10):
    """Length [s] of one sine-by-sine tone as the servo builds it
    (flexbot_control.excitation.sine_by_sine): ceil(settle f) + max(min_periods, ceil(dwell f))
    whole periods."""
    return (math.ceil(settle * f - 1e-9) + max(min_periods, math.ceil(dwell * f - 1e-9))) / f


def tone_excursion(amplitude, f, duration, inertia, N, damping=0.0, friction=0.0, steps=400):
    """Predicted largest load-side excursion [rad] of a tone u = A sin(w t) switched on at
    t = 0 (sine phase) on a free inertia (module docstring, Sine by sine): the oscillation
    A / (J w^2) plus the drift of the mean velocity v(t), which starts at v0 = A / (J w) and
    decays by J dv/dt = -D v - F_c (2/pi) asin(v / v0) (the period average of the Coulomb
    friction F_c sign(v_mean - v0 cos w t)); RK4 over ``duration`` s.  Motor side: ``inertia``
    J = J_m + J_l / N^2 [kg m^2], ``damping`` D [N m s/rad], ``friction`` F_c [N m];
    ``amplitude`` A [N m] a scalar or an array (vectorised); divided by N for the load side."""
    A = np.asarray(amplitude, dtype=float)
    w = 2 * math.pi * float(f)
    J = float(inertia)
    if not (J > 0 and N > 0 and w > 0 and duration >= 0 and damping >= 0 and friction >= 0):
        raise ValueError('tone_excursion needs inertia, N, f > 0 and duration, damping, '
                         'friction >= 0')
    v0 = A / (J * w)
    safe = np.where(v0 > 0, v0, 1.0)

    def acc(v):
        return (-damping * v - friction * (2 / math.pi) * np.arcsin(np.clip(v / safe, -1, 1))) \
            / J
    v, x = v0.copy(), np.zeros_like(v0)
    h = duration / steps
    for _ in range(steps):
        k1 = acc(v)
        k2 = acc(v + 0.5 * h * k1)
        k3 = acc(v + 0.5 * h * k2)
        k4 = acc(v + h * k3)
        x = x + h * (v + h * (k1 + k2 + k3) / 6)
        v = np.maximum(v + h * (k1 + 2 * k2 + 2 * k3 + k4) / 6, 0.0)
    return (x + A / (J * w ** 2)) / N


def tone_amplitude(amplitude, f, duration, inertia, N, damping=0.0, friction=0.0,
                   bound=TONE_EXCURSION):
    """The largest amplitude <= ``amplitude`` [N m] whose :func:`tone_excursion` stays within
    ``bound`` [rad] (bisection; the excursion grows with the amplitude)."""
    def exc(a):
        return float(tone_excursion(a, f, duration, inertia, N, damping, friction))
    if exc(amplitude) <= bound:
        return float(amplitude)
    lo, hi = 0.0, float(amplitude)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if exc(mid) <= bound else (lo, mid)
    return lo


def sweep_cap(f, bound, inertia, N, kp=0.0, kv=0.0):
    """The largest sweep torque [N m, motor side] whose excursion A / |J (j w)^2 + K_v j w +
    K_v K_p| at ``f`` [Hz] in the joint's own loop (free inertia for K_p = K_v = 0) stays within
    ``bound`` [rad] on the load side (plan_blocks)."""
    w = 2 * math.pi * f
    return bound * N * abs(complex(kv * kp - inertia * w ** 2, kv * w))


def _block_start(edge, rate, fade):
    """(f [Hz] where a sweep block whose analysed part starts at ``edge`` begins, its fade [s]):
    the fade lasts at least 3 periods of the block's lowest frequency, then 1 s of margin."""
    fd = max(fade, 3.0 / float(edge))
    return float(edge * math.exp(-rate * (fd + DEFAULT_MARGIN))), fd


def wrist_edges(spec: Spec, edges, rate, inertia, N, friction, band, max_excursion=0.05,
                kp=0.0, kv=0.0):
    """The wrist's sweep blocks (module docstring: the wrist's sweep): (edges, bounds [rad]
    per block).  For eq 3.17 (J4-J6) whose standard blocks ``edges`` give no block with a
    torque of FRICTION_MARGIN x ``friction`` (the nominal Coulomb friction, motor side) starting
    inside ``band`` (the fit band), the block edge is placed at the lowest frequency e where the
    cap with WRIST_EXCURSION (and half the posture's distance to the joint's limits) reaches
    WRIST_HEADROOM x FRICTION_MARGIN x friction: the block that contained e now starts there
    (or, the first block, is split there) and gets that bound.  Otherwise (J1-J3, J4, a goal
    torque below that, no such e below the band's end) the edges and ``max_excursion`` stand."""
    edges = [float(e) for e in edges]
    n = len(edges) - 1
    bounds = [float(max_excursion)] * n
    need = FRICTION_MARGIN * float(friction)
    target = WRIST_HEADROOM * need
    if spec.j in FLEXIBLE or band is None:
        return edges, bounds
    try:
        b_lo, b_hi = (float(x) for x in band)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'the eq 3.17 fit band must be two frequencies [Hz], got {band!r}') \
            from exc
    if not (math.isfinite(b_lo) and math.isfinite(b_hi) and 0 <= b_lo < b_hi):
        raise ValueError(f'the eq 3.17 fit band must be 0 <= f_lo < f_hi [Hz], got {band!r}')
    if friction <= 0 or spec.amplitude < target:
        return edges, bounds
    if any(min(spec.amplitude, sweep_cap(_block_start(edges[i], rate, spec.fade)[0],
                                         max_excursion, inertia, N, kp, kv)) >= need
           and edges[i] < b_hi for i in range(n)):
        return edges, bounds
    q = float(spec.posture[spec.j])
    room = [q - spec.lower if spec.lower is not None else math.inf,
            spec.upper - q if spec.upper is not None else math.inf]
    bound = min(WRIST_EXCURSION, 0.5 * min(room))

    def clear(e):
        return sweep_cap(_block_start(e, rate, spec.fade)[0], bound, inertia, N, kp, kv) >= target

    lo, hi = edges[0], min(b_hi, edges[-1])
    if bound <= 0 or not clear(hi):
        return edges, bounds
    if clear(lo):
        bounds[0] = bound
        return edges, bounds
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if clear(mid) else (mid, hi)
    e = hi
    i = max(k for k in range(n) if edges[k] < e)
    if i == 0:
        edges.insert(1, e)
        bounds.insert(1, bound)
    else:
        edges[i] = e
        bounds[i] = bound
    return edges, bounds


def plan_blocks(spec: Spec, dt: float, inertia: float | None = None, N: float | None = None,
                max_excursion: float = 0.05, damping: float = 0.0, friction: float = 0.0,
                tone_bound: float = TONE_EXCURSION, kp: float = 0.0, kv: float = 0.0,
                band=None) -> list:
    """The servo iterations of the experiment (module docstring: sweep in blocks; sine by sine:
    one iteration per frequency; step: one iteration).  A sweep block's fade lasts at least 3
    periods of its lowest frequency (a sine switched on abruptly leaves a velocity offset
    A / (J w) that a joint without position feedback, J1 in Table 2.1, integrates into a
    drift); with ``inertia`` (J_m + J_l/N^2 of the nominal model) and ``N`` a block's amplitude
    is limited so that the excursion A / |J (j w)^2 + K_v j w + K_v K_p| of the inertia in the
    joint's own loop (``kp``, ``kv``: its Table 2.1 gains, motor side; 0 for J1 and J4-J6: the
    free inertia A / (J w^2)) at its lowest frequency stays below ``max_excursion`` rad on the
    load side (the loop holds J2 and J3 at the low end, where the free-inertia bound would leave
    them a torque below their Coulomb friction), and a tone's amplitude so that its
    :func:`tone_excursion` (with the motor-side ``damping`` and Coulomb ``friction`` of the
    nominal model) stays below ``tone_bound`` rad.  J4-J6 with ``friction`` and ``band`` (the
    eq 3.17 fit band): :func:`wrist_edges` (module docstring, the wrist's sweep)."""
    q = [float(x) for x in spec.posture]
    base = {'joint': spec.joint, 'amplitude': spec.amplitude, 'posture': q}
    if spec.method == 'step':
        t, pos = step_points(spec.posture, spec.j, spec.amplitude, spec.settle,
                             upper=spec.upper)
        return [Block(1, 1, None, {'time': t, 'positions': pos}, 0.0, float(t[-1]))]
    if spec.method == 'sine_by_sine':
        out = []
        n = len(spec.frequencies)
        for i, f in enumerate(spec.frequencies):
            amp = spec.amplitude
            if inertia is not None and N is not None:
                amp = tone_amplitude(amp, f, tone_duration(f, spec.dwell, spec.settle),
                                     inertia, N, damping, friction, tone_bound)
            ex = dict(base, type='sine_by_sine', frequencies=[f], dwell=spec.dwell,
                      settle=spec.settle, amplitude=float(amp), amplitudes=[float(amp)])
            out.append(Block(i + 1, n, ex, None, f,
                             tone_duration(f, spec.dwell, spec.settle) + 0.5))
        return out
    # sweep: logarithmic, in blocks at the rate of the whole sweep
    rate = math.log(spec.f_end / spec.f_start) / spec.duration      # ln(f) per second
    n = max(1, int(math.ceil(spec.duration / spec.block_duration - 1e-9)))
    edges = spec.f_start * np.exp(rate * spec.duration * np.arange(n + 1) / n)
    bounds = [max_excursion] * n
    if inertia is not None and N is not None:
        edges, bounds = wrist_edges(spec, edges, rate, inertia, N, friction, band,
                                    max_excursion, kp, kv)
    n = len(edges) - 1
    out = []
    for i in range(n):
        fa, fade = _block_start(edges[i], rate, spec.fade)
        ext = fade + DEFAULT_MARGIN
        fb = float(min(edges[i + 1] * math.exp(rate * ext), 0.45 / dt))
        dur = math.log(fb / fa) / rate
        amp = spec.amplitude
        if inertia is not None and N is not None:
            amp = min(amp, sweep_cap(fa, bounds[i], inertia, N, kp, kv))
        ex = dict(base, type='sweep', f_start=fa, f_end=fb, duration=dur, logarithmic=True,
                  fade=fade, amplitude=float(amp))
        out.append(Block(i + 1, n, ex, None, float(edges[i + 1]), dur))
    return out


def step_points(q0, j, amplitude, settle=DEFAULT_SETTLE, rise=0.3, hold=1.0, upper=None):
    """The step of sec 5.4 as JointTrajectory points (time [s], positions (K, 6) [rad]) with
    zero velocity and acceleration at every point (the servo's quintic Hermite: a minimum-jerk
    move between them): 0.2 rad on joint j in ``rise`` s, hold ``hold`` s, back, and ``settle`` s
    at rest.  Positive, unless that would pass ``upper`` (the joint's upper limit [rad]): then
    negative (make_spec checked that one direction stays inside)."""
    q0 = np.asarray(q0, dtype=float)
    d = np.zeros(6)
    d[j] = amplitude if upper is None or q0[j] + amplitude <= upper else -amplitude
    t = np.array([0.0, rise, rise + hold, 2 * rise + hold, 2 * rise + hold + max(settle, 0.5)])
    pos = np.array([q0, q0 + d, q0 + d, q0, q0])
    return t, pos


# -------------------------------------------------------------------------------- the records
@dataclass
class Record:
    """One finished servo iteration: ``task`` (e.g. 'identification:joint_1', 'trajectory'),
    ``status``, ``dt`` [s], the gains reported for it (kp, kv, ki arrays of 6) and its signals
    (arrays samples x 6: excitation, motor_position, motor_velocity, load_position,
    load_position_ref; time (n,) from the start), ``start_time`` [s] of its first sample, and
    optionally the IMU over its window: imu_t (m,) [s, same clock], imu_acc (m, 3) [m/s^2]."""
    task: str
    status: str
    dt: float
    gains: dict
    signals: dict
    start_time: float = 0.0
    imu_t: np.ndarray | None = None
    imu_acc: np.ndarray | None = None
    meta: dict = field(default_factory=dict)


def check_record(rec: Record, what='record'):
    """ValueError unless the record's signals are complete: uniform time base, every signal
    with as many rows as samples, finite motor signals (a gap or a truncated message)."""
    s = rec.signals
    t = np.asarray(s.get('time', []), dtype=float)
    if t.size < 16:
        raise ValueError(f'{what}: only {t.size} samples')
    d = np.diff(t)
    if np.any(np.abs(d - rec.dt) > 1e-3 * rec.dt):
        k = int(np.argmax(np.abs(d - rec.dt)))
        raise ValueError(f'{what}: the samples have a gap of {d[k]:.6g} s at {t[k]:.4f} s '
                         f'(sample time {rec.dt:g} s)')
    for k in ('excitation', 'motor_position', 'motor_velocity'):
        a = s.get(k)
        if a is None or np.shape(a)[0] != t.size:
            raise ValueError(f'{what}: signal {k} missing or not {t.size} samples long')
        if not np.all(np.isfinite(a)):
            raise ValueError(f'{what}: signal {k} has non-finite samples')


# -------------------------------------------------------------------------------- estimation
@dataclass
class FrfEstimate:
    """Closed-loop u_ref -> encoder velocity (G_cl, sampled), the open-loop u -> dtheta_m (G,
    continuous), coherence (sweep) or 1 - 10^(-snr/10) (sine by sine), the standard error of
    G_cl, per point; method 'sweep' or 'sine_by_sine'; ``T`` the transmissibility
    theta_l / theta_m with theta_l from the tool IMU (module docstring) when every record holds
    it (None otherwise): the ratio of u_ref -> theta_l to u_ref -> theta_m, in which the loop
    cancels (both are driven by the same applied torque); ``T_coherence`` its quality, the H1
    coherence (sweep) or :func:`_lockin_quality` (sine by sine: from the lock-in's standard
    errors, not the broadband snr)."""
    f: np.ndarray
    G_cl: np.ndarray
    G: np.ndarray
    coherence: np.ndarray
    std: np.ndarray
    method: str
    blocks: list = field(default_factory=list)
    amplitude: np.ndarray | None = None     # the injected torque's amplitude [N m], per point
    T: np.ndarray | None = None             # theta_l / theta_m (theta_l from the IMU), per point
    T_coherence: np.ndarray | None = None   # T's coherence (sweep) or _lockin_quality


def _excited_band(u, dt, level=0.9, margin=DEFAULT_MARGIN):
    """The analysed band of a chirp [Hz]: the instantaneous frequency (derivative of the analytic
    signal's phase) where its envelope is within ``level`` of the maximum, without the first and
    last ``margin`` seconds of that part (there the window of the H1 segments reaches into the
    fade, and at the end the response rings on after the record stops)."""
    z = sps.hilbert(u)
    env = np.abs(z)
    finst = np.diff(np.unwrap(np.angle(z))) / (2 * np.pi * dt)
    full = env[1:] >= level * env.max()
    n = finst.size
    full[: n // 50] = False                  # the analytic signal's own end effects
    full[n - n // 50:] = False
    k = np.flatnonzero(full)
    if k.size:
        m = int(round(margin / dt))
        full[:k[0] + m] = False
        full[max(k[-1] + 1 - m, 0):] = False
    if np.count_nonzero(full) < 16:
        raise ValueError('the excitation has no full-amplitude part longer than twice the '
                         f'margin of {margin:g} s')
    f = finst[full]
    return float(np.percentile(f, 1)), float(np.percentile(f, 99))


def _runs(u, min_gap):
    """(start, stop) sample ranges where u is not identically zero, separated by at least
    ``min_gap`` zero samples."""
    nz = u != 0
    if not np.any(nz):
        return []
    idx = np.flatnonzero(nz)
    breaks = np.flatnonzero(np.diff(idx) > min_gap)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    stops = np.concatenate([idx[breaks] + 1, [idx[-1] + 1]])
    return list(zip(starts.tolist(), stops.tolist()))


def _tone_frequency(u, dt):
    """Frequency [Hz] of a pure tone record: zero-padded FFT peak refined by a parabola."""
    n = u.size
    nfft = 8 * int(2 ** math.ceil(math.log2(n)))
    spec = np.abs(np.fft.rfft(u * np.hanning(n), nfft))
    k = int(np.argmax(spec[1:])) + 1
    if 1 <= k < spec.size - 1:
        a, b, c = np.log(spec[k - 1:k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2 * b + c)
    return k / (nfft * dt)


def _controller(rec: Record, j, f):
    g = rec.gains
    return closed_loop.controller_frf(f, float(g['kp'][j]), float(g['kv'][j]),
                                      float(g['ki'][j]), rec.dt)


def _to_open_loop(f, G_cl, C, dt):
    P = closed_loop.open_loop(f, G_cl, C, dt, output='velocity_bd')
    return frf.sampled_to_continuous(f, P, dt, output='velocity_bd')


@dataclass
class ImuLoad:
    """How the tool IMU sees joint j's load side at a posture (module docstring, the load side
    from the IMU), in tool0: ``V`` (3, m) the linear Jacobian columns [m] and ``G`` (3, m) the
    gravity tilt terms e_k x R^T g [m/s^2 per rad] of joint j (column 0) and of the flexible
    joints whose axes are parallel to j's (``joints``, j first): a deflection theta_k gives
    f = V_k theta_k'' + G_k theta_k."""
    V: np.ndarray
    G: np.ndarray
    joints: tuple = ()

    @property
    def lever(self):
        """r [m]: the tool0 origin's acceleration per unit acceleration of joint j."""
        return float(np.linalg.norm(self.V[:, 0]))

    @property
    def direction(self):
        """d: that acceleration's unit vector in tool0."""
        return self.V[:, 0] / self.lever

    @property
    def gravity(self):
        """g_p = d.(e x R^T g) [m/s^2 per rad]: d.f = (g_p - r w^2) theta_j."""
        return float(self.direction @ self.G[:, 0])

    def columns(self, f):
        """(nf, 3, m): f(jw) per unit theta_k(jw), -w^2 V_k + G_k."""
        w2 = (2.0 * np.pi * np.atleast_1d(np.asarray(f, dtype=float))) ** 2
        return -w2[:, None, None] * self.V[None] + self.G[None]

    def projection(self, f):
        """(nf, 3): p(w) with theta_j(jw) = p . f(jw) (least squares over the m columns: the
        first row of their pseudo-inverse; p . c_j = 1)."""
        return np.linalg.pinv(self.columns(f))[:, 0, :]

    def operator(self, x, dt):
        """(n, 3): V_j x'' + G_j x of a sampled signal (central second difference, zero phase;
        the end samples repeat their neighbours'): what the IMU reads of theta_j, applied to
        the motor position for the sweep's T (estimate_frf)."""
        x = np.asarray(x, dtype=float)
        a = np.empty_like(x)
        a[1:-1] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / dt ** 2
        a[0], a[-1] = a[1], a[-2]
        return np.outer(a, self.V[:, 0]) + np.outer(x, self.G[:, 0])


def imu_load(model, q, j, frame='tool0', companions=None) -> ImuLoad:
    """:class:`ImuLoad` of joint j at posture q from ``model`` (the NOMINAL kinematics: the
    LOCAL frame Jacobian's columns, linear part v and angular part e, and tool0's rotation R for
    gravity's tilt term e x R^T g).  ``companions`` (default: the other flexible joints, J1-J3,
    whose axes are parallel to j's within 1 deg and that move the IMU) are solved for beside
    theta_j: at J2's folded posture the tool0 origin is 0.037 m from J2's axis and 0.74 m from
    J3's, so J3's deflection would swamp J2's in d.f.  ValueError when j barely moves the IMU."""
    import pinocchio as pin
    data = model.createData()
    fid = model.getFrameId(frame)
    q = np.asarray(q, float)
    pin.framesForwardKinematics(model, data, q)
    J = np.asarray(pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL))
    g_t = data.oMf[fid].rotation.T @ np.asarray(model.gravity.linear, float)
    r = float(np.linalg.norm(J[:3, j]))
    if r < 1e-3:
        raise ValueError(f'joint {j + 1} barely moves the IMU at this posture (lever arm '
                         f'{r:.2g} m): the IMU cannot see its load side')
    if companions is None:
        ej = J[3:, j] / max(np.linalg.norm(J[3:, j]), 1e-12)
        companions = [k for k in FLEXIBLE if k != j and
                      abs(ej @ J[3:, k]) > math.cos(math.radians(1.0)) * np.linalg.norm(J[3:, k])
                      and np.linalg.norm(J[:3, k]) > 1e-3]
    js = (j,) + tuple(int(k) for k in companions)
    V = np.column_stack([J[:3, k] for k in js])
    G = np.column_stack([np.cross(J[3:, k], g_t) for k in js])
    return ImuLoad(V, G, js)


def imu_on_grid(rec: Record):
    """The record's IMU specific force (n, 3) on its sample grid (sample k at start_time + k dt:
    ``imu_t`` rounded to the nearest sample; without ``imu_t`` ``imu_acc`` must already be n
    rows), or None when it is missing or any sample has none (a gap: no load channel)."""
    if rec.imu_acc is None:
        return None
    n = np.shape(rec.signals['time'])[0]
    acc = np.asarray(rec.imu_acc, dtype=float)
    if acc.ndim != 2 or acc.shape[1] != 3:
        return None
    if rec.imu_t is None:
        out = acc if acc.shape[0] == n else None
    else:
        k = np.rint((np.asarray(rec.imu_t, float) - rec.start_time) / rec.dt).astype(int)
        m = (k >= 0) & (k < n)
        out = np.full((n, 3), np.nan)
        out[k[m]] = acc[m]
    if out is None or not np.all(np.isfinite(out)):
        return None
    return out


def _imu_transmissibility(imu, f, Hf, Hz, cf, cz):
    """T = (p . H_u->f) / (p . H_u->z) per bin (p = ImuLoad.projection, z = ImuLoad.operator of
    the motor position, both (nf, 3)) and its coherence: the smaller of the coherences of the
    axis that carries most of p . H in each (the combined channel's own coherence would need the
    whole cross-spectral matrix)."""
    P = imu.projection(f)
    nf_, nz_ = P * Hf, P * Hz
    kf = np.argmax(np.abs(nf_), axis=1)
    kz = np.argmax(np.abs(nz_), axis=1)
    i = np.arange(P.shape[0])
    return nf_.sum(axis=1) / nz_.sum(axis=1), np.minimum(cf[i, kf], cz[i, kz])


def _lockin_quality(H, std):
    """The sine-by-sine counterpart of the sweep's coherence for a ratio of lock-in phasors
    (T = H[1] / H[0], both per unit u_ref): S / (S + N) = 1 / (1 + var(T) / |T|^2) of the
    estimate itself, var(T) / |T|^2 = sum (std_k / |H_k|)^2 to first order (the standard errors
    of frf.sine_by_sine_frf: the residual's variance times the regression's covariance, i.e. the
    noise WITHIN the lock-in's bandwidth; the input's share, nil for the servo's exact tone, is
    counted twice).  H1's coherence gamma^2 is the same S / (S + N) within a bin.  MIN_COHERENCE
    (0.8) then admits a T whose standard error is below 50 %.  The broadband 1 - 10^(-snr/10)
    of the motor side (snr over the whole residual) would judge the IMU by all its noise up to
    the Nyquist frequency, of which a dwell of n samples passes about 2/n: at J2's posture
    (tool0 0.037 m from J2's axis) the IMU's broadband snr is -3..+3 dB on every tone below
    13 Hz (that measure 0-0.2: every tone left out, the fit fell back to the motor side) while
    T's standard error there is 1.3-3.5 % (this measure > 0.998)."""
    H, std = np.asarray(H, complex), np.asarray(std, float)
    with np.errstate(divide='ignore', invalid='ignore'):
        rel2 = float(np.sum((std / np.abs(H)) ** 2))
    if not np.isfinite(rel2):
        return 0.0
    return 1.0 / (1.0 + rel2)


def estimate_frf(records, j, method, resolution=DEFAULT_RESOLUTION, settle=DEFAULT_SETTLE,
                 frequencies=None, min_gap=20, imu=None) -> FrfEstimate:
    """The FRF of joint ``j`` from the identification records (module docstring).  Sweep: the
    H1 estimate of each block inside its full-amplitude band; sine by sine: each tone (a run of
    non-zero excitation) analysed by frf.sine_by_sine_frf over its whole periods after
    ``settle`` s, at its frequency (``frequencies`` when they match the tones in number, else
    read from the excitation).  With ``imu`` (:class:`ImuLoad` at the posture, nominal model)
    and every record holding the IMU on every sample (:func:`imu_on_grid`): also the
    transmissibility theta_l / theta_m (FrfEstimate.T) from the IMU (module docstring:
    (p . H_u->f) / (p . H_u->z)).  The records' load_position (the sim's ground truth) is never
    read."""
    if not records:
        raise ValueError('no identification iteration to estimate from')
    fs, gcl, coh, std, blocks, tr, tcoh = [], [], [], [], [], [], []
    tones = []
    grids = [imu_on_grid(r) for r in records] if imu is not None else []
    load = imu is not None and all(g is not None for g in grids)
    a_imu = grids if load else [None] * len(records)
    for r, ap in zip(records, a_imu):
        u = np.asarray(r.signals['excitation'])[:, j]
        v = np.asarray(r.signals['motor_velocity'])[:, j]
        dt = r.dt
        if method == 'sweep':
            lo, hi = _excited_band(u, dt)
            nper = int(round(1.0 / (resolution * dt)))
            nper = min(nper, u.size // 2)
            y = v if not load else np.column_stack([
                v, imu.operator(np.asarray(r.signals['motor_position'])[:, j], dt), ap])
            F = frf.h1_frf(u, y, dt, nperseg=nper, band=(lo, hi))     # v, z (3), f (3)
            blocks.append({'band': (lo, hi), 'n_points': int(F.f.size),
                           'amplitude': float(np.max(np.abs(u)))})
            fs.append(F.f)
            if load:
                gcl.append(F.H[:, 0])
                coh.append(F.coherence[:, 0])
                std.append(F.std[:, 0])
                t_, c_ = _imu_transmissibility(imu, F.f, F.H[:, 4:7], F.H[:, 1:4],
                                               F.coherence[:, 4:7], F.coherence[:, 1:4])
                tr.append(t_)
                tcoh.append(c_)
            else:
                gcl.append(F.H)
                coh.append(F.coherence)
                std.append(F.std)
        else:
            for a, b in _runs(u, min_gap):
                tones.append((r, a, b, ap))
    if method == 'sweep':
        # neighbours overlap by their fades: each block keeps the bins below the next one's
        order = np.argsort([b['band'][0] for b in blocks])
        keep_f, keep = [], []
        for n, i in enumerate(order):
            nxt = blocks[order[n + 1]]['band'][0] if n + 1 < len(order) else np.inf
            m = fs[i] < nxt
            keep.append((fs[i][m], gcl[i][m], coh[i][m], std[i][m],
                         np.full(np.count_nonzero(m), blocks[i]['amplitude'])) +
                        ((tr[i][m], tcoh[i][m]) if load else ()))
        f = np.concatenate([k[0] for k in keep])
        G_cl = np.concatenate([k[1] for k in keep])
        c = np.concatenate([k[2] for k in keep])
        s = np.concatenate([k[3] for k in keep])
        amp = np.concatenate([k[4] for k in keep])
        T = np.concatenate([k[5] for k in keep]) if load else None
        tc = np.concatenate([k[6] for k in keep]) if load else None
    else:
        if not tones:
            raise ValueError('the records hold no excitation tone')
        use_given = frequencies is not None and len(frequencies) == len(tones)
        f_l, g_l, c_l, s_l = [], [], [], []
        for k, (r, a, b, ap) in enumerate(tones):
            u = np.asarray(r.signals['excitation'])[a:b, j]
            ft = float(frequencies[k]) if use_given else _tone_frequency(u, r.dt)
            per = 1.0 / (ft * r.dt)                      # samples per period
            n_set = int(round(math.ceil(settle * ft - 1e-9) * per))
            n_dw = int(math.floor((b - a - n_set) / per + 1e-6))
            if n_dw < 2:
                raise ValueError(f'the tone at {ft:.3g} Hz is shorter than its settle time '
                                 f'plus two periods')
            start = a + n_set
            stop = a + int(round((math.ceil(settle * ft - 1e-9) + n_dw) * per))
            seg = {'freq_hz': [ft], 'start': np.array([start]), 'stop': np.array([stop])}
            v = np.asarray(r.signals['motor_velocity'])[:, j]
            u_all = np.asarray(r.signals['excitation'])[:, j]
            if load:
                # one tone, one projection p (real: the columns -w^2 V + G are real), so
                # p . z and p . f are formed before the lock-in, which is linear: T is the same
                # as (p . H_u->f) / (p . H_u->z), and each of the two has its own standard error
                pv = imu.projection([ft])[0]
                z = imu.operator(np.asarray(r.signals['motor_position'])[:, j], r.dt)
                y = np.column_stack([v, z @ pv, ap @ pv])
            else:
                y = v
            F = frf.sine_by_sine_frf(u_all, y, r.dt, seg)
            H0 = F.H[0] if not load else F.H[0, 0]
            snr = np.atleast_1d(F.snr_db[0])
            f_l.append(ft)
            g_l.append(H0)
            c_l.append(1.0 - 10 ** (-snr[0] / 10))
            s_l.append(np.atleast_1d(F.std[0])[0])
            if load:
                tr.append(F.H[0, 2] / F.H[0, 1])
                tcoh.append(_lockin_quality(F.H[0, 1:3], F.std[0, 1:3]))
            blocks.append({'frequency': ft, 'snr_db': float(snr[0]),
                           'amplitude': float(np.max(np.abs(u)))})
        o = np.argsort(f_l)
        f, G_cl = np.asarray(f_l)[o], np.asarray(g_l)[o]
        c, s = np.asarray(c_l)[o], np.asarray(s_l)[o]
        amp = np.asarray([b['amplitude'] for b in blocks])[o]
        T = np.asarray(tr)[o] if load else None
        tc = np.asarray(tcoh)[o] if load else None
    rec0 = records[0]
    C = _controller(rec0, j, f)
    G = _to_open_loop(f, G_cl, C, rec0.dt)
    return FrfEstimate(f, G_cl, G, np.clip(c, 0, 1), s, method, blocks, amp, T,
                       None if tc is None else np.clip(tc, 0, 1))


@dataclass
class Result:
    """What the action returns (flexbot_msgs/action/Identify.Result), without ROS types."""
    joint: str
    method: str
    frequencies: np.ndarray = field(default_factory=lambda: np.zeros(0))
    closed_loop: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    open_loop: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    coherence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    model_name: str = ''
    parameter_names: list = field(default_factory=list)
    parameter_values: list = field(default_factory=list)
    parameter_units: list = field(default_factory=list)
    fit_residual: float = float('nan')
    resonance: list = field(default_factory=list)
    antiresonance: list = field(default_factory=list)
    k_j: float = float('nan')
    d_j: float = float('nan')
    zeta: float = float('nan')
    omega_d: float = float('nan')
    fit: object = None
    step: dict = field(default_factory=dict)
    estimate: FrfEstimate | None = None
    message: str = ''

    def parameter(self, name):
        return self.parameter_values[self.parameter_names.index(name)]


def fit_response(est: FrfEstimate, j, N, band=None, min_coherence=MIN_COHERENCE,
                 friction=None):
    """Eq 2.7 (J1-J3) or eq 3.17 (J4-J6) fitted to the open-loop estimate: returns
    (model_name, names, values, units, residual [dB], resonances, antiresonances, fit).

    J1-J3 (module docstring, Fits): eq 2.7 with the load side's damping to ground D_l, and,
    when the estimate holds the load side's transmissibility, fitted together with it and the
    load side's effective ratio N_e (fitting.two_mass_frf); the motor-only fit (nominal N, as
    eq 2.7 alone can) is reported beside it as k_j_motor.  The resonance reported is eq 2.7's
    of the fitted parameters (nominal N: the truth's eq 2.7 is judged the same way); the
    resonance the joint shows at the posture is resonance_local.

    J4-J6: with ``friction`` (the joint's Coulomb friction, motor side [N m], from the nominal
    model) the points whose injected torque is below FRICTION_MARGIN times it are left out of
    the fit and of the validity scan: there the friction, not the inertia, moves the joint (J4's
    first sweep block gets 0.017 N m against 0.02-0.03 of friction and sits 13 dB below any
    inertia line) and no linear model holds.  ``valid_from``/``valid_up_to``: the band from the
    first such point up to where the measurement departs from 1/(J s + D) by more than 1 dB or
    10 deg (Figs 3.6-3.8: "accurate up to about 10 Hz")."""
    f, G = est.f, est.G
    good = (est.coherence >= min_coherence) & np.isfinite(G) & (G != 0)
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = np.abs(est.std) / np.abs(est.G_cl)
    w = np.where(good & np.isfinite(rel) & (rel > 0), 1.0 / np.maximum(rel, 1e-3), 0.0)
    if est.method == 'sine_by_sine':
        w = np.where(good, 1.0, 0.0)           # few points: equal weights
    if j in FLEXIBLE:
        b = band or TWO_MASS_BAND
        H = np.where(good, G, 1.0)
        motor = fitting.fit_two_mass(f, H, N, band=b, weights=w, load_damping=True)
        fit = motor
        if est.T is None:
            note = ('the motor side alone: the estimate holds no load side (no IMU map at '
                    'the posture, or the IMU missed samples)')
        else:
            # the load side's ratio only below the antiresonance (T_BELOW of the motor-only
            # fit's): there T is N_e^-1 / (1 - (w / w_a)^2) whatever the damping, which the
            # friction makes amplitude dependent near the modes (J1: the fit then traded N_e
            # for the notch's depth, k_1 +7 %)
            f_t = T_BELOW * motor.f_antiresonance
            below = (f >= b[0]) & (f <= min(b[1], f_t)) & (w > 0)
            tw = np.where(below & (est.T_coherence >= min_coherence), w, 0.0)
            n_b, n_t = int(np.count_nonzero(below)), int(np.count_nonzero(tw))
            pts = 'tones' if est.method == 'sine_by_sine' else 'points'
            x0 = [motor.Jm, motor.Jl, motor.kj, motor.dj, motor.dm]
            try:
                fit = fitting.fit_two_mass(f, H, N, band=b, weights=w, x0=x0,
                                           load_damping=True, T=est.T, T_weights=tw)
                note = (f'the motor side with the IMU\'s transmissibility at {n_t} {pts} '
                        f'from {b[0]:g} Hz to {T_BELOW:g} x the antiresonance, {f_t:.3g} Hz')
            except ValueError as exc:
                note = (f'the motor side alone, the load side not used: {n_t} of the {n_b} '
                        f'{pts} from {b[0]:g} Hz to {T_BELOW:g} x the antiresonance, '
                        f'{f_t:.3g} Hz, have a load-side quality >= {min_coherence:g}; {exc}')
        fit.load_note = note
        names = ['J_m', 'J_l', 'k_j', 'd_j', 'd_m', 'N', 'J_m+J_l/N^2', 'D_l', 'N_e',
                 'resonance_local', 'k_j_motor', 'J_l_motor']
        values = [fit.Jm, fit.Jl, fit.kj, fit.dj, fit.dm, fit.N, fit.reduced_inertia, fit.Dl,
                  fit.Ne, fit.f_resonance_local, motor.kj, motor.Jl]
        units = ['kg*m^2', 'kg*m^2', 'N*m/rad', 'N*m*s/rad', 'N*m*s/rad', '1', 'kg*m^2',
                 'N*m*s/rad', '1', 'Hz', 'N*m/rad', 'kg*m^2']
        return ('two_mass', names, values, units, fit.rms_db, [fit.f_resonance],
                [fit.f_antiresonance], fit)
    b = band or INERTIA_BAND
    valid_from = None
    if friction is not None and est.amplitude is not None:
        clear = est.amplitude >= FRICTION_MARGIN * float(friction)
        inside = (f >= b[0]) & (f <= b[1])
        if np.count_nonzero(clear & inside & (w > 0)) >= 2:
            w = np.where(clear, w, 0.0)
        if np.any(clear & (f >= b[0])):
            # otherwise (every point of the band below the margin: a wrist sweep whose plan
            # could not clear the friction there, wrist_edges) the fit keeps them, and the
            # scan starts at the first clear point
            valid_from = float(f[clear & (f >= b[0])][0])
    fit = fitting.fit_damped_inertia(f, np.where(good, G, 1.0), band=b, weights=w,
                                     valid_from=valid_from)
    names = ['J', 'D', 'valid_up_to', 'valid_from']
    values = [fit.J, fit.D, fit.valid_up_to_hz, fit.valid_from_hz]
    units = ['kg*m^2', 'N*m*s/rad', 'Hz', 'Hz']
    return ('damped_inertia', names, values, units, fit.rms_db, [], [], fit)


def imu_direction(model, q, j, frame='tool0'):
    """Unit vector, in the tool0 frame, of the acceleration of the tool0 origin per unit joint
    acceleration of joint j (the linear part of the LOCAL frame Jacobian's column j) and its
    length r [m] (the lever arm)."""
    import pinocchio as pin
    data = model.createData()
    fid = model.getFrameId(frame)
    J = pin.computeFrameJacobian(model, data, np.asarray(q, float), fid, pin.LOCAL)
    col = np.asarray(J[:3, j]).reshape(3)
    r = float(np.linalg.norm(col))
    if r < 1e-3:
        raise ValueError(f'joint {j + 1} barely moves the IMU at this posture (lever arm '
                         f'{r:.2g} m): the IMU cannot see its oscillation')
    return col / r, r


def analyse_step(rec: Record, j, Jl, direction=None, amplitude=None, N=None, load_damping=0.0,
                 lever_arm=1.0, coulomb_velocity=None):
    """Eqs 5.1-5.6 on the free decay of the step's hold (from the end of the rise to the start
    of the return, read from the load-side reference): the load position when the record has
    it for every sample (in the sim its ground truth), and the IMU when the record has it
    (projected on ``direction``, ``lever_arm`` its r).  With the gear ratio ``N`` the fit
    takes the load's response to the motor's recorded motion (motor_position / N) in, and
    ``load_damping`` (the nominal D_l) off eq 5.6's damping (step_id module docstring); the
    fits without either beside ('single_mass', SINGLE_MASS_METHOD); ``coulomb_velocity`` v_s
    (the nominal model's) for STEP_METHOD 'ode' (without it: SINGLE_MASS_METHOD, the motor's
    motion and D_l still in).  Returns {'position': StepIdResult or None,
    'imu': StepIdResult or None, 'window': (t0, t1), 'imu_error': str, 'position_error': str,
    'single_mass': {source: StepIdResult}}."""
    s = rec.signals
    t = np.asarray(s['time'], dtype=float)
    qref = np.asarray(s['load_position_ref'])[:, j]
    dq = np.abs(np.gradient(qref, rec.dt))
    moving = dq > 1e-6 * max(dq.max(), 1e-12)
    idx = np.flatnonzero(moving)
    if idx.size == 0:
        raise ValueError('the record holds no step of the joint (its reference does not move)')
    breaks = np.flatnonzero(np.diff(idx) > 1)
    if breaks.size == 0:
        raise ValueError('the record holds no hold between the step and its return')
    t0 = t[idx[breaks[0]]] + rec.dt
    t1 = t[idx[breaks[0] + 1]] - rec.dt
    out = {'window': (float(t0), float(t1)), 'imu': None, 'imu_error': '', 'record': rec,
           'position': None, 'position_error': '', 'single_mass': {}}
    method = STEP_METHOD if coulomb_velocity is not None else SINGLE_MASS_METHOD
    motor = None
    if N is not None and 'motor_position' in s:
        motor = np.asarray(s['motor_position'], float)[:, j] / float(N)
        if not np.all(np.isfinite(motor)):
            motor = None
    q = np.asarray(s['load_position'])[:, j] if 'load_position' in s else None
    if q is None or not np.all(np.isfinite(q)):
        out['position_error'] = 'the record has no load-side position for every sample'
    else:
        try:
            out['position'] = step_id.identify_from_step(t, q, Jl, 'position', method,
                                                         t_start=t0, t_end=t1, motor=motor,
                                                         load_damping=load_damping,
                                                         coulomb_velocity=coulomb_velocity)
            out['single_mass']['load_position'] = step_id.identify_from_step(
                t, q, Jl, 'position', SINGLE_MASS_METHOD, t_start=t0, t_end=t1)
        except ValueError as exc:
            out['position_error'] = str(exc)
    if rec.imu_t is not None and direction is not None:
        try:
            ti = np.asarray(rec.imu_t, float) - rec.start_time
            a = np.asarray(rec.imu_acc, float) @ np.asarray(direction, float)
            out['imu_signal'] = a
            # the motor at the IMU's sample times (the servo's own when captured per sample)
            mi = None if motor is None else np.interp(ti, t, motor)
            out['imu'] = step_id.identify_from_step(ti, a, Jl, 'acceleration', method,
                                                    t_start=t0, t_end=t1, motor=mi,
                                                    load_damping=load_damping,
                                                    scale=lever_arm,
                                                    coulomb_velocity=coulomb_velocity)
            out['single_mass']['imu'] = step_id.identify_from_step(
                ti, a, Jl, 'acceleration', SINGLE_MASS_METHOD, t_start=t0, t_end=t1)
        except ValueError as exc:
            out['imu_error'] = str(exc)
    return out


STEP_SOURCES = ('imu', 'load_position')


def step_result(joint, st, Jl, note='', source='imu') -> Result:
    """The Result of a step analysis ``st`` ({'position': StepIdResult or None, 'imu':
    StepIdResult or None, 'imu_error': str, ...}, from :func:`analyse_step` or the identifier's
    ILC step): k_j, d_j, zeta, omega_d from ``source`` (STEP_SOURCES: 'imu', the tool IMU as
    sec 5.4 measured the robot, the default; 'load_position', a load-side position, in the
    simulator its ground truth, so only a sim study that says so picks it: DESIGN.md sec 7),
    and each source's own beside them (k_j_imu, ..., k_j_load_position, ...: in a sim run the
    ground truth's judges the IMU's).  d_j is the estimate's (step_id: the fit with the motor's
    measured motion, less the nominal D_l when given); beside it d_j_decay (eq 5.6's 2 sigma J_l
    = d_j + D_l), D_l (what was taken off), and, when ``st`` has them ('single_mass'), eqs
    5.1-5.6 as printed (motor held, D_l not taken off): k_j_single_mass_<source>, ...
    ValueError when ``source`` has no analysis (saying why)."""
    if source not in STEP_SOURCES:
        raise ValueError(f'step source must be one of {list(STEP_SOURCES)}, got {source!r}')
    im, p = st.get('imu'), st.get('position')
    prim = im if source == 'imu' else p
    if prim is None:
        why = ((st.get('imu_error') or 'no IMU in the record') if source == 'imu' else
               (st.get('position_error') or 'no load-side position in the record'))
        raise ValueError(f'{joint} step: no estimate from the '
                         f'{"tool IMU" if source == "imu" else "load position"}: {why}')
    res = Result(joint, 'step')
    res.step = st
    res.k_j, res.d_j, res.zeta, res.omega_d = prim.kj, prim.dj, prim.zeta, prim.omega_d
    res.model_name = 'log_decrement'
    names = ['k_j', 'd_j', 'zeta', 'omega_d', 'J_l']
    vals = [prim.kj, prim.dj, prim.zeta, prim.omega_d, Jl]
    units = ['N*m/rad', 'N*m*s/rad', '1', 'rad/s', 'kg*m^2']
    for tag, r in (('imu', im), ('load_position', p)):
        if r is not None:
            names += [f'k_j_{tag}', f'd_j_{tag}', f'zeta_{tag}', f'omega_d_{tag}']
            vals += [r.kj, r.dj, r.zeta, r.omega_d]
            units += ['N*m/rad', 'N*m*s/rad', '1', 'rad/s']
    if p is not None and np.isfinite(p.coulomb):
        names.append('F_c_load_position')       # the Coulomb envelope: a position fit only
        vals.append(p.coulomb)
        units.append('N*m')
    names += ['d_j_decay', 'D_l']
    vals += [prim.d_decay, prim.load_damping]
    units += ['N*m*s/rad', 'N*m*s/rad']
    for tag, r in (('imu', im), ('load_position', p)):
        if r is not None:
            names += [f'd_j_decay_{tag}', f'motor_share_rms_{tag}']
            vals += [r.d_decay, r.drive_rms]
            units += ['N*m*s/rad', 'rad' if tag == 'load_position' else 'm/s^2']
    for tag, r in (st.get('single_mass') or {}).items():
        if r is not None:
            names += [f'k_j_single_mass_{tag}', f'd_j_single_mass_{tag}']
            vals += [r.kj, r.dj]
            units += ['N*m/rad', 'N*m*s/rad']
    res.parameter_names, res.parameter_values, res.parameter_units = names, vals, units
    res.fit_residual = prim.rms_residual
    res.resonance = [prim.omega_n / (2 * np.pi)]
    other = p if source == 'imu' else im
    other_text = ''
    if other is not None:
        other_text = (f'; {"load position (in the sim its ground truth)" if source == "imu" else "IMU"}'
                      f': k_j {other.kj:.4g}, d_j {other.dj:.4g} (zeta {other.zeta:.4f}, f_d '
                      f'{other.f_d:.3f} Hz)')
    elif source == 'load_position' and st.get('imu_error'):
        other_text = f'; IMU: {st["imu_error"]}'
    how = ''
    if prim.driven or prim.load_damping:
        how = (f' (the decay\'s {prim.d_decay:.4g}'
               + (' with the motor\'s measured motion modelled' if prim.driven else '')
               + (f', less the nominal D_l {prim.load_damping:.3g}' if prim.load_damping
                  else '') + ')')
    res.message = (f'{joint} step{note}: k_j {prim.kj:.4g} N m/rad, d_j {prim.dj:.4g} N m s/rad '
                   f'(zeta {prim.zeta:.4f}, f_d {prim.f_d:.3f} Hz) from the '
                   f'{"tool IMU" if source == "imu" else "load position"}{how}' + other_text)
    return res


def imu_step(t, imu, direction, Jl, window, f_range=None, method=STEP_METHOD, motor=None,
             load_damping=0.0, lever_arm=1.0, coulomb_velocity=None):
    """Eqs 5.1-5.6 on the IMU of a step (sec 5.4): the tool's specific force (T, 3) [m/s^2]
    (NaN rows: no sample) projected on ``direction`` (:func:`imu_direction`), the damped
    sinusoid fitted to it in ``window`` (t0, t1) [s] (the acceleration's offset, e.g. gravity's
    share, is a free parameter of the fit), its damped frequency looked for in ``f_range``
    [Hz] (the IMU also sees the wrist's modes and its noise).  ``motor`` (theta_m / N at the
    samples of ``t``), ``load_damping``, ``coulomb_velocity``: step_id.identify_from_step's,
    the motor's share scaled by ``lever_arm`` [m] (:func:`imu_direction`'s r).  Returns
    (StepIdResult, projected signal)."""
    imu = np.asarray(imu, dtype=float)
    t = np.asarray(t, dtype=float)
    ok = np.all(np.isfinite(imu), axis=1)
    if np.count_nonzero(ok) < 16:
        raise ValueError('no IMU samples in the step')
    a = imu @ np.asarray(direction, dtype=float)
    if motor is not None:
        motor = np.asarray(motor, dtype=float)
        if motor.shape != t.shape:
            raise ValueError(f'motor must have the samples of t ({t.shape}), got {motor.shape}')
        motor = motor[ok]
    return step_id.identify_from_step(t[ok], a[ok], Jl, 'acceleration', method,
                                      t_start=window[0], t_end=window[1],
                                      f_range=f_range, motor=motor,
                                      load_damping=load_damping, scale=lever_arm,
                                      coulomb_velocity=coulomb_velocity), a


def identify(records, spec_joint, method, N, Jl=None, band=None, settle=DEFAULT_SETTLE,
             frequencies=None, imu_dir=None, resolution=DEFAULT_RESOLUTION,
             friction=None, imu=None, step_source='imu', load_damping=0.0,
             imu_lever_arm=1.0, coulomb_velocity=None) -> Result:
    """Everything from the records of one experiment (live or from a bag): estimate, CL->OL,
    fit (sweep / sine by sine) or the log decrement (step).  ``N`` the gear ratio and ``Jl``
    the load inertia (step) from the nominal model; ``imu`` (:class:`ImuLoad`, nominal model at
    the posture) gives the sweep / sine by sine the load side from the records' IMU;
    ``step_source`` (STEP_SOURCES) the step's (:func:`step_result`), ``load_damping`` (the
    nominal D_l), ``imu_lever_arm`` (:func:`imu_direction`'s r) and ``coulomb_velocity`` (the
    nominal v_s) its :func:`analyse_step`'s."""
    j = JOINT_NAMES.index(spec_joint)
    for i, r in enumerate(records):
        check_record(r, f'iteration {i + 1}')
    res = Result(spec_joint, method)
    if method == 'step':
        if len(records) != 1:
            raise ValueError(f'the step method expects one iteration, got {len(records)}')
        return step_result(spec_joint, analyse_step(records[0], j, Jl, imu_dir, N=N,
                                                    load_damping=load_damping,
                                                    lever_arm=imu_lever_arm,
                                                    coulomb_velocity=coulomb_velocity), Jl,
                           source=step_source)
    est = estimate_frf(records, j, method, resolution=resolution, settle=settle,
                       frequencies=frequencies, imu=imu if j in FLEXIBLE else None)
    res.estimate = est
    res.frequencies, res.closed_loop, res.open_loop = est.f, est.G_cl, est.G
    res.coherence = est.coherence
    (res.model_name, res.parameter_names, res.parameter_values, res.parameter_units,
     res.fit_residual, res.resonance, res.antiresonance, res.fit) = fit_response(
         est, j, N, band, friction=friction)
    if j in FLEXIBLE:
        fit = res.fit
        res.k_j, res.d_j = fit.kj, fit.dj
        v = dict(zip(res.parameter_names, res.parameter_values))
        res.message = (f'{spec_joint} {method}: {est.f.size} points; eq 2.7 (+ D_l) fit '
                       f'{fit.band[0]:g}-{fit.band[1]:g} Hz, {fit.sources} ({fit.load_note}): '
                       f'antiresonance '
                       f'{fit.f_antiresonance:.3f} Hz, resonance {fit.f_resonance:.3f} Hz '
                       f'(at the posture {fit.f_resonance_local:.3f}), k_j {fit.kj:.4g} N m/rad, '
                       f'J_l {fit.Jl:.4g} kg m^2, D_l {fit.Dl:.3g} N m s/rad, N_e/N '
                       f'{fit.Ne / fit.N:.4f}, residual {fit.rms_db:.2f} dB RMS; motor side '
                       f'alone k_j {v["k_j_motor"]:.4g}')
    else:
        fit = res.fit
        res.message = (f'{spec_joint} {method}: {est.f.size} points; eq 3.17 fit: J '
                       f'{fit.J:.4g} kg m^2, D {fit.D:.4g} N m s/rad, within 1 dB / 10 deg from '
                       f'{fit.valid_from_hz:.3g} up to {fit.valid_up_to_hz:.3g} Hz, residual '
                       f'{fit.rms_db:.2f} dB RMS')
    return res


def db(H):
    return 20.0 * np.log10(np.abs(H))


def deg(H):
    return np.degrees(np.angle(H))
