"""One ESC tuning run against a servo (ch. 3, sec 3.7): the tuner node's functional core.

The node (:mod:`flexbot_tuning.tuner_node`) only translates the Tune goal into
:func:`make_config`, the servo's services into a :class:`ServoPort`, and the reports into
feedback and the result.  Everything the run decides is here, testable with a fake servo.
No rclpy here.

A run of ``iterations`` task iterations (the budget counts every iteration, run or refused):

1. :meth:`EscTuning.start`: the initial gains x_1 (the goal's, or the servo's current gains),
   checked on the barrier's model (the NOMINAL two-mass joints, DESIGN.md sec 7) before anything
   moves: every continuous closed-loop pole left of -sigma_0 and the servo's sampled check;
   then ``set_trajectory`` (a task the servo refuses ends the run, nothing changed), ``set_mode``
   (pid, or dob with C_t = C), and ``set_gains(x_1)`` (the servo's own check).
2. Iteration 1 runs x_1 (eps_0 = 0 in eq 3.4).  Its per-joint cost J(x_1) fixes what the goal
   left automatic: sigma_0 = half the slowest pole's distance from the imaginary axis, and
   gamma such that B(x_1) = J(x_1)/10 per joint ("an order of magnitude less", sec 3.7); then
   the :class:`~flexbot_tuning.esc.ExtremumSeeker` (Fig 3.1, eq 3.2) with the
   :class:`~flexbot_tuning.stepsize.StepSizeRule` (eq 3.16, the poles left of -sigma_0 and the
   servo's sampled check as hard constraints) takes that cost as its own iteration 0.
3. Iterations 2 .. N-1 run x_k + eps_n.  Before the servo is asked, the perturbed gains are
   checked on the barrier's model too (the step rule keeps only the centre inside): a point
   outside, or one the servo's set_gains refuses, is not run (status ``refused``) and the
   seeker restarts from its last good centre with a smaller alpha_0
   (:meth:`~flexbot_tuning.esc.ExtremumSeeker.tell_unstable`).  An iteration that comes back
   not ok (unstable, limit, timeout, aborted) does the same, and the servo gets the last gains
   that ran ok at once; ``on_unstable`` = ``stop`` ends the run there instead.  An iteration
   the servo calls ok but whose cost exceeds ``outlier_ratio`` (5) times J(x_1) is treated the
   same way (status ``outlier``): one such spike in the band-passed cost otherwise dominates
   the gradient for a whole window (seen on the sim: a 1500x spike moved Kv by -60 % in one
   update).  And no update moves a gain by more than ``max_relative_step`` (10 %, the
   perturbation amplitude: eq 3.9's small-step assumption; check [2] of the step-size tree).
   With ``perturbation_margin`` (off by default; pid mode only) the step also keeps the box
   centre +- a_i x_1,i (the perturbation) inside the barrier's domain and the sampled check
   (``margin`` of the step-size tree), so the perturbed iterations after it are not refused;
   measured on J1 (README) it also stops the descent where the slow pole ~ -Ki/Kv reaches
   -sigma_0 at the box's corner, which is why it is not the default.
4. Iteration N runs the final centre x_N unperturbed: the final gains are measured, never
   guessed.  :meth:`EscTuning.finish` then leaves on the servo the final gains (apply_final,
   when that iteration was ok), else the best gains that ran ok (cancel, stop, a failed final
   iteration), or restores the servo's original gains and mode (apply_final false).  The tuner
   never leaves gains on the servo that did not run with status ok (except the servo's own
   original gains when asked to restore them).

Costs.  The performance cost is eq 3.27 summed over the TUNED joints only (the servo's
``joint_cost``, or ``load_joint_cost`` for cost_side load; the other joints' errors hardly
depend on these gains and only add their noise).  The goal's W1/W2 are the servo's when they
agree with the weights the result reports; otherwise the cost is recomputed from the
iteration's signals with the goal's weights (motor side: eq 3.27; load side: the servo's
definition, N e_l and its central difference).  The reported cost is performance + barrier
B(x run) (eq 3.11), the quantity the result's ``best_cost`` ranks.

DOB mode (ch. 4; ESC on C_t is sec 6.2's future work).  The fixed C of eq 4.9 is x_1 and C_t of
eq 4.10 starts at C: the run sets the servo to ``pid``, sends x_1 as the cascade gains (the
servo's C is its cascade, eq 4.9), switches to ``dob`` (C_t = C, Q of eq 4.11 at the servo's
default 20 Hz), and from then on every iteration's gains go through ``set_gains``, which in dob
mode replaces C_t only (C untouched).  A restarted servo gets the same sequence again.

Which barrier in dob mode. Not eq 3.13: in the framework the loop is closed by C_ue* of eq 4.3,
not by C_t, and its stability rests on eqs 4.6-4.7 (sec 4.3), not on the poles of C_t alone with
the two-mass joint (eq 3.10) - the point of ch. 4 is that C_t may leave the range where it would
stabilise the plant by itself (Table 4.1). The barrier is eq 4.7's small-gain margin m =
||C_t^-1 C Q/(1 - Q + C G)||_inf on the same NOMINAL two-mass models, in the form of eq 3.13, B
= gamma/(1 - m)^2 (:mod:`flexbot_tuning.dob_barrier`), continuous and sampled; eq 4.6 and C
stabilising G are checked once at the start (a C that fails them is refused). The step-size
tree's hard constraints [3]/[4] become C_t^-1 stable, m < 1 (continuous / sampled) and the
servo's own refusal rule (C_ue* stable). Eq 4.7 is only sufficient, and its guarantee is what
the barrier keeps: the Table 4.1 study found the DOB stable far outside it, so "no barrier, the
servo's admission as the only guard" would also have been defensible; the guarantee was
preferred because ESC here runs on a real (simulated) plant. But eq 4.7 may fail already at C_t
= C (the nominal J1 at home with Table 3.1's gains: m = 2.32, sampled 2.45, though C_ue* = C
then), and a barrier cannot start outside its domain: for such a start the run uses no barrier
(B = 0) and the servo's admission rule (C_t^-1 stable and proper, C_ue* stable) as the only hard
constraint, and says so in the result's message (``dob_barrier`` 'eq 4.7' or 'admission'). gamma
follows the same rule as in pid mode (B(x_1) = J(x_1)/10); sigma_0 has no meaning here (a goal's
non-zero sigma_0 is refused). The cost side is unchanged: eq 3.27 on the motor-side error of the
tuned joints (the servo computes it the same way in both modes), plus B.

A servo that is in dob mode at the start: servo/get_gains then returns C_t, not its cascade, so
the run reads the cascade by switching to pid first, and restores cascade, mode and C_t at the
end (apply_final false, or a refused goal); a Q bandwidth other than 20 Hz is not restored.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol

import numpy as np

from .barrier import Barrier, choose_barrier_parameters, closed_loop_poles
from .dob_barrier import DobBarrier
from .esc import (DEFAULT_B, DEFAULT_WINDOW, PAPER_FREQUENCIES, SCALINGS, ExtremumSeeker,
                  check_independence, propose_frequencies)
from .stepsize import StepSizeRule

JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))
COST_SIDES = ('motor', 'load')
MODES = ('pid', 'dob')
ON_UNSTABLE = ('continue', 'stop')
OK = 'ok'
REFUSED = 'refused'
OUTLIER = 'outlier'
GAIN_KEYS = ('kp', 'kv', 'ki')
# task name meaning: run the trajectory the servo has loaded (e.g. an explicit one sent with
# servo/set_trajectory); the tuner does not send a task then, and cannot re-send it to a
# servo that restarted (that run stops with an error)
TASK_LOADED = 'loaded'


class TuneError(ValueError):
    """A goal or a servo answer that ends the run before or while it runs (clear message)."""


class ServoError(RuntimeError):
    """The servo did not answer (within the port's timeouts, retries included)."""


# ----------------------------------------------------------------------------------- the port
@dataclass
class IterationData:
    """What the tuner needs of one servo/run_iteration answer (IterationResult, plain)."""
    status: str
    message: str = ''
    iteration: int = 0
    joint_names: tuple = JOINT_NAMES
    joint_cost: tuple = ()
    load_joint_cost: tuple = ()
    w1: float = math.nan
    w2: float = math.nan
    sample_time: float = 5e-4
    signals: Optional[dict] = None       # (T, 6) arrays by IterationSignals field name
    not_run: bool = False                # the servo refused to start (e.g. no task loaded)
    lost: bool = False                   # the request was lost (the servo went away)


class ServoPort(Protocol):
    """The servo's services as the run uses them (see tuner_node.ServoClient).

    Optional: ``run_with_gains(gains, return_signals=False) -> IterationData``, set_gains and
    run_iteration in one request (servo/run_iteration with its gains field): status REFUSED,
    nothing run, when the servo refuses the gains. A port with it saves a round trip per
    iteration; without it the run calls set_gains, then run_iteration."""

    def get_gains(self) -> tuple[dict, str]:
        """({joint: (kp, kv, ki)} for every joint, mode 'pid'|'dob'|'identification')."""

    def set_gains(self, gains: dict) -> tuple[bool, str]:
        ...

    def set_trajectory(self, task: str) -> tuple[bool, str]:
        ...

    def set_mode(self, mode: str) -> tuple[bool, str]:
        ...

    def run_iteration(self, return_signals: bool = False) -> IterationData:
        ...


# ----------------------------------------------------------------------------------- the goal
@dataclass
class TuneConfig:
    joints: tuple
    task: str
    iterations: int
    amplitudes: np.ndarray        # relative, 3J
    frequencies: np.ndarray       # rad/iteration, 3J
    b: float = DEFAULT_B
    alpha0: float = 0.5
    alpha_r: float = 0.5
    sigma0: float = 0.0           # 0 = automatic
    gamma: float = 0.0            # 0 = automatic
    w1: float = 1.0
    w2: float = 0.3
    cost_side: str = 'motor'
    mode: str = 'pid'
    apply_final: bool = True
    initial_gains: Optional[dict] = None     # {joint: (kp, kv, ki)} or None
    on_unstable: str = 'continue'
    window: int = DEFAULT_WINDOW
    barrier_ratio: float = 0.1


def _finite(name, v, lo=None, lo_open=False, hi=None, hi_open=True) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise TuneError(f'{name} must be a number, got {v!r}') from None
    if not math.isfinite(x):
        raise TuneError(f'{name} must be finite, got {v!r}')
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise TuneError(f'{name} must be {">" if lo_open else ">="} {lo:g}, got {x:g}')
    if hi is not None and (x >= hi if hi_open else x > hi):
        raise TuneError(f'{name} must be {"<" if hi_open else "<="} {hi:g}, got {x:g}')
    return x


def default_frequencies(n_joints: int, b: float = DEFAULT_B) -> np.ndarray:
    """Sec 3.7's set for one joint; for several, distinct independent sets
    (:func:`flexbot_tuning.esc.propose_frequencies`)."""
    if n_joints == 1:
        return np.array(PAPER_FREQUENCIES)
    try:
        return propose_frequencies(n_joints, b=b)
    except ValueError as exc:
        raise TuneError(f'no default frequencies for {n_joints} joints: {exc}; tune fewer '
                        'joints at once or give the frequencies') from None


def make_config(joints, task='', iterations=65, amplitudes=(0.1,), frequencies=(), b=0.1,
                alpha_0=0.5, alpha_r=0.5, sigma_0=0.0, gamma=0.0, w1=1.0, w2=0.3,
                cost_side='motor', mode='pid', apply_final=True, initial_gains=None,
                on_unstable='continue', window=DEFAULT_WINDOW) -> TuneConfig:
    """The Tune goal's fields, validated (TuneError naming the field and the rule)."""
    joints = tuple(str(j) for j in joints)
    if not joints:
        raise TuneError(f'no joints to tune: name one or more of {list(JOINT_NAMES)}')
    for j in joints:
        if j not in JOINT_NAMES:
            raise TuneError(f'unknown joint {j!r}; known: {list(JOINT_NAMES)}')
    dup = sorted({j for j in joints if joints.count(j) > 1})
    if dup:
        raise TuneError(f'joint {dup[0]} named twice in joints')
    P = 3 * len(joints)
    window = int(window)
    try:
        n_it = int(iterations)
    except (TypeError, ValueError):
        raise TuneError(f'iterations must be an integer, got {iterations!r}') from None
    if n_it != iterations or n_it < window + 2:
        raise TuneError(f'iterations = {iterations} is shorter than the gradient filter: the '
                        f'first estimate needs the window of eq 3.8 ({window} iterations), then '
                        f'one update and the final iteration, so at least {window + 2}')
    b = _finite('b', b, lo=0.0, lo_open=True, hi=2.0)
    a = np.array([_finite('amplitudes', v) for v in amplitudes] or [0.1], dtype=float)
    if a.size == 1:
        a = np.full(P, a[0])
    if a.size != P:
        raise TuneError(f'amplitudes: give 1 value or 3 per joint ({P}), got {a.size}')
    if np.any(a <= 0) or np.any(a >= 1):
        raise TuneError(f'amplitudes are fractions of the initial gains and must lie in (0, 1) '
                        f'(the gains stay positive), got {a.tolist()}')
    if len(frequencies) == 0:
        w = default_frequencies(len(joints), b)
    else:
        w = np.array([_finite('frequencies', v) for v in frequencies], dtype=float)
        if w.size != P:
            raise TuneError(f'frequencies: give 3 per joint ({P}) or none, got {w.size}')
        if np.any(w <= 0) or np.any(w >= np.pi):
            raise TuneError(f'frequencies must lie in (0, pi) rad/iteration, got '
                            f'{(w / np.pi).round(4).tolist()} pi')
        rel = check_independence(w, max_order=2, b=b)
        if rel is not None:
            raise TuneError(f'frequencies are not independent (sec 3.2): {rel.text}')
    alpha0 = _finite('alpha_0', alpha_0, lo=0.0, lo_open=True)
    alpha_r = _finite('alpha_r', alpha_r, lo=0.0, lo_open=True, hi=1.0)
    sigma0 = _finite('sigma_0', sigma_0, lo=0.0)
    gamma = _finite('gamma', gamma, lo=0.0)
    w1 = _finite('w1', w1, lo=0.0)
    w2 = _finite('w2', w2, lo=0.0)
    if w1 == 0 and w2 == 0:
        raise TuneError('w1 and w2 are both 0: the cost of eq 3.27 would be 0')
    if cost_side not in COST_SIDES:
        raise TuneError(f'cost_side must be one of {list(COST_SIDES)}, got {cost_side!r}')
    if mode not in MODES:
        raise TuneError(f'mode must be one of {list(MODES)}, got {mode!r}')
    if mode == 'dob' and sigma0 != 0.0:
        raise TuneError(f'sigma_0 = {sigma0:g} has no meaning in dob mode: its barrier is the '
                        'small-gain margin of eq 4.7, not the pole bound of eq 3.13 (leave '
                        'sigma_0 at 0)')
    if on_unstable not in ON_UNSTABLE:
        raise TuneError(f'on_unstable must be one of {list(ON_UNSTABLE)}, got {on_unstable!r}')
    init = None
    if initial_gains:
        init = {}
        for name, *vals in initial_gains:
            if name not in joints:
                raise TuneError(f'initial gains for {name!r}, which is not a tuned joint '
                                f'({list(joints)})')
            if name in init:
                raise TuneError(f'initial gains name {name} twice')
            g = tuple(_finite(f'initial {name} {k}', v, lo=0.0, lo_open=True)
                      for k, v in zip(GAIN_KEYS, vals))
            init[name] = g
    task = str(task or f'arc:{joints[0]}')
    return TuneConfig(joints, task, n_it, a, w, b, alpha0, alpha_r, sigma0, gamma, w1, w2,
                      cost_side, mode, bool(apply_final), init, on_unstable, window)


# ------------------------------------------------------------------------------- the records
@dataclass
class IterationReport:
    """One iteration as feedback and history carry it."""
    index: int                    # 1-based
    kind: str                     # 'initial' | 'esc' | 'final'
    gains: np.ndarray             # gains run (or refused), 3J
    centre: np.ndarray            # x_k
    status: str                   # IterationResult STATUS_* or 'refused'
    performance: float            # eq 3.27 over the tuned joints (nan when not ok)
    barrier: float                # B(gains run)
    cost: float                   # performance + barrier
    step_size: float              # alpha_k of the update after it (0: no update)
    refused_steps: int            # cumulative
    note: str = ''
    load_performance: float = math.nan
    servo_time: float = 0.0       # wall in servo/run_iteration [s]
    tuner_time: float = 0.0       # wall of the rest of the step [s]
    step_exponent: int = -1       # n_k of eq 3.16 of the update after it (-1: none tried)
    step_cuts: tuple = ()         # the tree's check that cut each smaller n ('[2]', '[3]', ..)
    small_gain: float = math.nan  # dob mode: eq 4.7's margin m of the gains run (largest joint)
    scale: float = math.nan       # c_k of D_k in the update after it (adaptive scaling)


@dataclass
class TuneSummary:
    success: bool
    message: str
    joints: tuple
    initial: np.ndarray
    final: np.ndarray
    best: np.ndarray
    best_cost: float
    history: list = field(default_factory=list)
    refused_steps: int = 0
    non_ok_iterations: int = 0
    left_on_servo: str = ''       # which gains the servo holds now
    sigma0: Optional[np.ndarray] = None
    gamma: Optional[np.ndarray] = None


def gains_dict(joints, x) -> dict:
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    return {j: tuple(float(v) for v in x[i]) for i, j in enumerate(joints)}


def gains_vector(joints, gains: dict) -> np.ndarray:
    return np.array([gains[j][k] for j in joints for k in range(3)], dtype=float)


def performance_cost(data: IterationData, joints, cost_side='motor', w1=1.0, w2=0.3,
                     gear_ratios=None) -> float:
    """Eq 3.27 summed over ``joints`` (see the module docstring for the weights)."""
    idx = [list(data.joint_names).index(j) for j in joints]
    same = (math.isclose(data.w1, w1, rel_tol=1e-9, abs_tol=1e-12)
            and math.isclose(data.w2, w2, rel_tol=1e-9, abs_tol=1e-12))
    if same:
        per = data.joint_cost if cost_side == 'motor' else data.load_joint_cost
        if len(per) == len(data.joint_names):
            return float(sum(per[i] for i in idx))
    if data.signals is None:
        raise TuneError('the servo\'s result has no per-joint cost with these weights and no '
                        'signals to recompute it')
    s = data.signals
    if cost_side == 'motor':
        e = s['motor_position_ref'][:, idx] - s['motor_position'][:, idx]
        de = s['motor_velocity_ref'][:, idx] - s['motor_velocity'][:, idx]
    else:
        n = np.asarray(gear_ratios, dtype=float)
        e = (s['load_position_ref'][:, idx] - s['load_position'][:, idx]) * n
        de = np.gradient(e, data.sample_time, axis=0) if e.shape[0] > 1 else np.zeros_like(e)
    return float(w1 * np.sum(e * e) + w2 * np.sum(de * de))


# ---------------------------------------------------------------------------------- the run
class EscTuning:
    """The run of the module docstring.  ``models``: the nominal (or identified) two-mass
    joint per tuned joint (flexbot_description.linearize.TwoMass).  ``clock``: wall clock for
    the time split of the reports."""

    def __init__(self, config: TuneConfig, servo: ServoPort, models, dt: float = 5e-4,
                 barrier_points: int = 600, n_max: int = 12,
                 max_relative_step: Optional[float] = 0.1, outlier_ratio: float = 5.0,
                 clock: Callable[[], float] = time.perf_counter, scaling: str = 'adaptive',
                 perturbation_margin: bool = False):
        self.cfg = config
        self.perturbation_margin = bool(perturbation_margin)   # module docstring, item 3
        self.servo = servo
        self.models = list(models)
        if len(self.models) != len(config.joints):
            raise TuneError('one two-mass model per tuned joint is needed')
        self.dt = float(dt)
        self.barrier_points = int(barrier_points)
        self.n_max = int(n_max)
        self.max_relative_step = max_relative_step
        self.outlier_ratio = float(outlier_ratio)
        if scaling not in SCALINGS:
            raise TuneError(f'scaling must be one of {list(SCALINGS)}, got {scaling!r}')
        self.scaling = scaling                           # D_k of eq 3.2 (flexbot_tuning.esc)
        self.clock = clock
        self.history: list[IterationReport] = []
        self.seeker: Optional[ExtremumSeeker] = None
        self.barrier: Optional[Barrier] = None
        self.original: Optional[dict] = None
        self.original_mode = 'pid'
        self.x1: Optional[np.ndarray] = None
        self.last_ok: Optional[np.ndarray] = None       # last gains run with status ok
        self.best: Optional[np.ndarray] = None
        self.best_cost = math.inf
        self.refused = 0
        self.non_ok = 0
        self.stopped = ''                                # why the run ended early
        self.final_ok = False
        self.sigma0 = None
        self.gamma = None
        self._need_signals = False
        self._pre = None                                 # the pre-setup barrier (cached)
        self._touched = False                            # start() sent the servo something
        self.dob_barrier = ''                            # dob: 'eq 4.7' or 'admission'
        self.dob_margin_x1: Optional[list] = None        # dob: eq 4.7's m per joint at x_1
        self.original_cascade: Optional[dict] = None     # the servo's cascade gains (its C)

    # -------------------------------------------------------------------- helpers
    @property
    def index(self) -> int:
        return len(self.history) + 1

    @property
    def done(self) -> bool:
        return bool(self.stopped) or len(self.history) >= self.cfg.iterations

    def _gear(self):
        return [m.N for m in self.models]

    def _pre_barrier(self, x):
        """A barrier object for the domain checks before sigma_0/gamma are final (dob: the
        DobBarrier of C = x_1, which does not depend on gamma)."""
        if self.cfg.mode == 'dob':
            if self._pre is None:
                self._pre = self._dob_barrier(1.0)
            return self._pre
        s0 = self.cfg.sigma0 or 1e-9
        return Barrier(self.models, s0, 1.0, self.dt, self.barrier_points)

    def _dob_barrier(self, gamma, guarantee=None) -> DobBarrier:
        if guarantee is None:
            guarantee = self.dob_barrier != 'admission'
        try:
            return DobBarrier(self.models, self.x1, gamma, self.dt, guarantee=guarantee)
        except ValueError as exc:
            raise TuneError(f'the DOB framework does not apply with C = the initial gains '
                            f'{gains_dict(self.cfg.joints, self.x1)}: {exc}') from None

    def _set(self, x) -> tuple[bool, str]:
        return self.servo.set_gains(gains_dict(self.cfg.joints, x))

    def _run(self, x, kind, centre):
        """set_gains + run_iteration; re-configures a servo that lost its task (restart) once.
        Returns (status, data or None, servo seconds, note)."""
        combined = getattr(self.servo, 'run_with_gains', None)
        if combined is None:
            ok, msg = self._set(x)
            if not ok:
                return REFUSED, None, 0.0, f'servo refused the gains: {msg}'
        t0 = self.clock()
        if combined is not None:
            data = combined(gains_dict(self.cfg.joints, x), self._need_signals)
            if data.status == REFUSED:
                return REFUSED, None, 0.0, f'servo refused the gains: {data.message}'
        else:
            data = self.servo.run_iteration(self._need_signals)
        if data.not_run or data.lost:
            # a restarted servo has no task, its preset gains and mode: send them again
            self._configure(x)
            data = self.servo.run_iteration(self._need_signals)
            if data.not_run or data.lost:
                raise ServoError(f'the servo did not run the iteration after re-configuring: '
                                 f'{data.message}')
        return data.status, data, self.clock() - t0, data.message

    def _configure(self, x):
        self._touched = True
        if self.cfg.task != TASK_LOADED:
            ok, msg = self.servo.set_trajectory(self.cfg.task)
            if not ok:
                raise TuneError(f'the servo refused the task {self.cfg.task!r}: {msg}')
        elif self.history:
            raise ServoError('the servo lost its loaded trajectory (restart?) and task '
                             f'{TASK_LOADED!r} cannot be sent again')
        if self.cfg.mode == 'dob':
            # C of eq 4.9 is the servo's cascade: x_1 sent in pid mode, then dob (C_t = C)
            ok, msg = self.servo.set_mode('pid')
            if not ok:
                raise TuneError(f'the servo refused mode pid (to set C): {msg}')
            ok, msg = self._set(self.x1)
            if not ok:
                raise TuneError(f'the servo refused C = {gains_dict(self.cfg.joints, self.x1)}'
                                f' as its cascade gains: {msg}')
        ok, msg = self.servo.set_mode(self.cfg.mode)
        if not ok:
            raise TuneError(f'the servo refused mode {self.cfg.mode!r}: {msg}')
        ok, msg = self._set(x)
        if not ok:
            raise TuneError(f'the servo refused the gains {gains_dict(self.cfg.joints, x)}: '
                            f'{msg}')

    # -------------------------------------------------------------------- the phases
    def start(self):
        """Step 1 of the module docstring; TuneError / ServoError leave the servo as it was
        (a refused task, mode or gains change nothing on the servo)."""
        cfg = self.cfg
        gains, mode = self.servo.get_gains()
        missing = [j for j in cfg.joints if j not in gains]
        if missing:
            raise TuneError(f'the servo reports no gains for {missing}')
        self.original = {j: tuple(gains[j]) for j in cfg.joints}
        self.original_mode = mode
        if mode == 'dob':
            # get_gains returned C_t; the cascade (the servo's C) is read in pid mode
            self._touched = True
            ok, msg = self.servo.set_mode('pid')
            if not ok:
                raise TuneError(f'the servo is in dob mode and refused mode pid (needed to read '
                                f'its C): {msg}')
            self.original_cascade = {j: tuple(v) for j, v in self.servo.get_gains()[0].items()
                                     if j in cfg.joints}
        else:
            self.original_cascade = dict(self.original)
        try:
            self._check_initial()
        except TuneError:
            if self._touched:
                self._restore_original()
            raise

    def _check_initial(self):
        cfg = self.cfg
        init = dict(self.original_cascade if cfg.mode == 'dob' else self.original)
        if cfg.initial_gains:
            init.update(cfg.initial_gains)
        x1 = gains_vector(cfg.joints, init)
        if np.any(x1 <= 0):
            raise TuneError(f'initial gains must be > 0 (a relative perturbation of 0 is 0): '
                            f'{gains_dict(cfg.joints, x1)}')
        self.x1 = x1
        if cfg.mode == 'dob':
            bar = self._pre_barrier(x1)
            self.dob_margin_x1 = bar.margins(x1)
            self.dob_barrier = 'eq 4.7'
            if not max(self.dob_margin_x1) < 1.0:
                # no guarantee to keep (module docstring): the servo's admission only
                self.dob_barrier = 'admission'
                bar = self._pre = self._dob_barrier(1.0)
            for check in (bar.continuous_ok, bar.sampled_ok):
                ok, why = check(x1)
                if not ok:
                    raise TuneError(f'initial gains outside the DOB barrier region (C_t = C = '
                                    f'x_1 on the nominal model): {why}')
            self._need_signals = True
            self._configure(x1)
            return
        for j, (tm, g) in enumerate(zip(self.models, x1.reshape(-1, 3))):
            worst = float(np.max(closed_loop_poles(tm, g).real))
            if worst >= -cfg.sigma0 or worst >= 0:
                raise TuneError(
                    f'initial gains of {cfg.joints[j]} (Kp {g[0]:g}, Kv {g[1]:g}, Ki {g[2]:g}) '
                    f'are outside the barrier region on the nominal model: closed-loop pole '
                    f'real part {worst:.4g} 1/s is not left of -sigma_0 = {-cfg.sigma0:g}')
        ok, why = self._pre_barrier(x1).sampled_ok(x1)
        if not ok:
            raise TuneError(f'initial gains fail the sampled stability check on the nominal '
                            f'model: {why}')
        self._need_signals = True          # iteration 1 tells whether the weights agree
        self._configure(x1)

    def _restore_original(self):
        """The servo's gains and mode as the run found them.  pid runs on a pid servo: the
        gains.  Otherwise the cascade in pid mode first (a dob run changed it to x_1), then,
        for a servo that was in dob mode, dob again with its C_t."""
        try:
            if self.cfg.mode == 'pid' and self.original_mode == 'pid':
                if self.original:
                    self.servo.set_gains(self.original)
                return
            if self.original_cascade is not None:
                self.servo.set_mode('pid')
                self.servo.set_gains(self.original_cascade)
            if self.original_mode == 'dob':
                self.servo.set_mode('dob')
                if self.original:
                    self.servo.set_gains(self.original)
            elif self.original_mode in MODES and self.original_mode != 'pid':
                self.servo.set_mode(self.original_mode)
        except ServoError:
            pass

    def _finish_setup(self, data: IterationData):
        """After iteration 1: sigma_0 / gamma per joint, the barrier, the seeker."""
        cfg = self.cfg
        shares = []
        for j in cfg.joints:
            shares.append(performance_cost(data, [j], cfg.cost_side, cfg.w1, cfg.w2,
                                           [self.models[cfg.joints.index(j)].N]))
        if cfg.mode == 'dob':
            bar = self._pre_barrier(self.x1)
            gam = (np.full(len(cfg.joints), cfg.gamma) if cfg.gamma else
                   bar.choose_gamma(self.x1, np.maximum(shares, 1e-12), cfg.barrier_ratio))
            self.sigma0, self.gamma = None, np.asarray(gam, dtype=float)
            self.barrier = self._dob_barrier(self.gamma)
            self._make_seeker()
            return
        s0, gam = [], []
        for tm, g, share in zip(self.models, self.x1.reshape(-1, 3), shares):
            s, c = choose_barrier_parameters(
                tm, g, max(share, 1e-12), ratio=cfg.barrier_ratio,
                sigma0=cfg.sigma0 or None, gamma=cfg.gamma or None)
            s0.append(s)
            gam.append(c)
        self.sigma0, self.gamma = np.array(s0), np.array(gam)
        self.barrier = Barrier(self.models, self.sigma0, self.gamma, self.dt,
                               self.barrier_points)
        self._make_seeker()

    def _make_seeker(self):
        cfg = self.cfg
        # perturbation_margin, pid only: the step keeps the perturbation's box inside the
        # barrier's domain (stepsize module docstring); dob: not (eq 4.7's margin per corner
        # would cost 16 more H-inf evaluations per candidate)
        margin = (self.x1 * cfg.amplitudes if self.perturbation_margin and cfg.mode == 'pid'
                  else None)
        rule = StepSizeRule(self.barrier, n_max=self.n_max,
                            max_relative_step=self.max_relative_step, margin=margin)
        self.seeker = ExtremumSeeker(self.x1, amplitudes=cfg.amplitudes,
                                     frequencies=cfg.frequencies, b=cfg.b, window=cfg.window,
                                     alpha0=cfg.alpha0, alpha_r=cfg.alpha_r,
                                     barrier=self.barrier, step_rule=rule,
                                     scaling=self.scaling)

    def step(self) -> IterationReport:
        """Run the pending iteration; returns its report (also appended to ``history``)."""
        if self.done:
            raise TuneError('the run is over')
        t_start = self.clock()
        cfg = self.cfg
        k = self.index
        if k == 1:
            kind, x, centre = 'initial', self.x1.copy(), self.x1.copy()
        elif k == cfg.iterations:
            kind, x = 'final', self.seeker.x.copy()
            centre = x.copy()
        else:
            kind, x, centre = 'esc', self.seeker.next_parameters(), self.seeker.x.copy()
        note = ''
        status, data, t_servo = REFUSED, None, 0.0
        bar = self.barrier if self.barrier is not None else self._pre_barrier(x)
        ok, why = bar.continuous_ok(x)
        if ok:
            ok, why = bar.sampled_ok(x)
        if not ok:
            note = f'not run, outside the barrier region: {why}'
        else:
            status, data, t_servo, note = self._run(x, kind, centre)
        perf = load_perf = math.nan
        b_val = math.nan
        alpha = 0.0
        exponent, cuts = -1, ()
        scale = math.nan
        small_gain = (max(bar.margins(x)) if isinstance(bar, DobBarrier) and ok
                      else math.nan)
        if status == OK and kind != 'initial' and self.seeker is not None:
            p = performance_cost(data, cfg.joints, cfg.cost_side, cfg.w1, cfg.w2, self._gear())
            if p > self.outlier_ratio * self.seeker.J1:
                status = OUTLIER
                note = (f'performance cost {p:.6g} > {self.outlier_ratio:g} J(x_1) = '
                        f'{self.outlier_ratio * self.seeker.J1:.6g}: treated as not ok '
                        '(kept out of the gradient)')
        if status == OK:
            perf = performance_cost(data, cfg.joints, cfg.cost_side, cfg.w1, cfg.w2,
                                    self._gear())
            if cfg.cost_side == 'motor' and len(data.load_joint_cost) == len(data.joint_names):
                idx = [list(data.joint_names).index(j) for j in cfg.joints]
                load_perf = float(sum(data.load_joint_cost[i] for i in idx))
            if kind == 'initial':
                self._need_signals = not (
                    math.isclose(data.w1, cfg.w1, rel_tol=1e-9, abs_tol=1e-12)
                    and math.isclose(data.w2, cfg.w2, rel_tol=1e-9, abs_tol=1e-12))
                if not perf > 0:
                    raise TuneError(f'the initial iteration\'s cost is {perf}: nothing to tune')
                self._finish_setup(data)
            b_val = self.barrier.value(x)
            self.last_ok = x.copy()
            if perf + b_val < self.best_cost:
                self.best, self.best_cost = x.copy(), perf + b_val
            if kind == 'final':
                self.final_ok = True
            else:
                rec = self.seeker.tell(perf)
                if rec.updated or rec.step_size is not None:
                    alpha = float(rec.step_size or 0.0)
                    if rec.step_exponent is not None:
                        self.refused += int(rec.step_exponent) + (0 if rec.updated else 1)
                        exponent = int(rec.step_exponent) + (0 if rec.updated else 1)
                        cuts = tuple(rec.step_cuts)
                if rec.scale is not None:
                    scale = float(rec.scale)
                if rec.note:
                    note = rec.note
        else:
            if status != REFUSED:
                self.non_ok += 1
            else:
                self.refused += 1
            if kind == 'initial':
                raise TuneError(f'the initial gains came back {status} from the servo: {note}')
            if kind == 'esc':
                rec = self.seeker.tell_unstable(status)
                note = f'{note}; {rec.note}' if note else rec.note
            if status != REFUSED and self.last_ok is not None:
                ok, msg = self._set(self.last_ok)      # never sit on gains that failed
                if not ok:
                    raise ServoError(f'could not restore the last good gains: {msg}')
            if status != REFUSED and cfg.on_unstable == 'stop':
                self.stopped = f'iteration {k} came back {status} (on_unstable stop)'
        rep = IterationReport(k, kind, x, centre, status, perf, b_val,
                              perf + b_val if status == OK else math.nan, alpha, self.refused,
                              note, load_perf, t_servo, step_exponent=exponent,
                              step_cuts=cuts, small_gain=small_gain, scale=scale)
        rep.tuner_time = self.clock() - t_start - t_servo
        self.history.append(rep)
        return rep

    def finish(self, cancelled=False, error: str = '') -> TuneSummary:
        """Leave the servo as the module docstring says and summarise."""
        cfg = self.cfg
        initial = self.x1 if self.x1 is not None else np.full(3 * len(cfg.joints), math.nan)
        final = (self.seeker.x.copy() if self.seeker is not None else initial.copy())
        left = ''
        restore_error = ''
        try:
            if self.best is None:                    # nothing ran ok: the original state
                self._restore_original()
                left = 'the servo\'s original gains (nothing ran ok)'
            elif cancelled or error or self.stopped or not self.final_ok:
                ok, msg = self._set(self.best)
                left = 'the best gains that ran ok' if ok else f'unknown ({msg})'
            elif cfg.apply_final:
                left = 'the final gains (their iteration ran ok)'
            else:
                self._restore_original()
                left = 'the servo\'s original gains and mode (apply_final false)'
        except ServoError as exc:
            restore_error = f'; could not restore gains: {exc}'
            left = 'unknown (the servo did not answer)'
        perf = [r.performance for r in self.history if r.status == OK]
        if error:
            msg, success = f'tuning failed at iteration {len(self.history) + 1}: {error}', False
        elif cancelled:
            msg, success = f'cancelled after {len(self.history)} iterations', False
        elif self.stopped:
            msg, success = f'stopped: {self.stopped}', True
        else:
            msg, success = f'{len(self.history)} iterations done', True
        if perf:
            msg += (f'; performance cost {perf[0]:.6g} -> {perf[-1]:.6g} '
                    f'({100.0 * (perf[-1] - perf[0]) / perf[0]:+.1f} %), best cost '
                    f'{self.best_cost:.6g}')
        if cfg.mode == 'dob' and self.dob_margin_x1 is not None:
            m1 = ', '.join(f'{m:.3g}' for m in self.dob_margin_x1)
            msg += (f'; dob barrier: eq 4.7 small-gain margin (m at x_1: {m1})'
                    if self.dob_barrier == 'eq 4.7' else
                    f'; dob barrier: none, the servo\'s admission only (eq 4.7 fails at C_t = '
                    f'C: m = {m1})')
        msg += f'; non-ok iterations {self.non_ok}, refused steps {self.refused}; servo holds '
        msg += left + restore_error
        return TuneSummary(success, msg, cfg.joints, initial, final,
                           self.best if self.best is not None else initial, self.best_cost,
                           list(self.history), self.refused, self.non_ok, left,
                           self.sigma0, self.gamma)


def iterations_to_fraction(perf, fraction=0.9) -> Optional[int]:
    """First iteration (1-based) whose running-best performance cost reached ``fraction`` of
    the final improvement (perf[0] - min over the run); None if nothing improved."""
    p = np.array([v for v in perf], dtype=float)
    p = np.where(np.isfinite(p), p, np.inf)
    if p.size == 0 or not np.isfinite(p[0]):
        return None
    best = np.minimum.accumulate(p)
    gain = p[0] - best[-1]
    if gain <= 0:
        return None
    k = np.flatnonzero(p[0] - best >= fraction * gain)
    return int(k[0]) + 1
