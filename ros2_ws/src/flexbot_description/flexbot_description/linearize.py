"""Linearisation of one joint into the two-mass model of the dissertation.

* :func:`two_mass_parameters`: the two-mass parameters (Fig. 2.1) of joint i at a posture:
  J_m, J_l = M_l(q)_ii (pinocchio crba, payload included), N, k_j, d_j, d_m.
* :func:`two_mass_tf`: python-control transfer functions of eqs. 2.3 (theta_m/u), 2.4
  (theta_l/u), 2.7 (dtheta_m/u), 2.8 (ddtheta_l/u), and the damped inertia of eq. 3.17.
* :func:`antiresonance_resonance`: the undamped antiresonance sqrt(k_j/J_l) and resonance
  sqrt(k_j (1/J_l + 1/(N^2 J_m))) of eq. 2.7, in Hz.
* :func:`motor_state_space` (eq. 2.2), :func:`pid_tf` (eq. 2.12), :func:`discrete_pid_tf` and
  :func:`closed_loop_poles` / :func:`stability_report` / :func:`closed_loop_stable`: the
  closed loop of eq. 2.12 on eq. 2.3, continuous or sampled the way the servo runs it (ZOH
  plant, the trapezoidal integrator of the servo's PPICascade (flexbot_control.cascade), backward-difference
  or measured velocity, optional whole-sample delays).  This is the one implementation of the
  closed-loop check: the parameter tests of flexbot_sim use it for Tables 2.1 and 3.1 on the
  truth and the nominal file, flexbot_control.stability builds the servo's set_gains check on
  it, and the tuners' barrier functions use it (each with the parameters it may know: the
  servo and the tuners the nominal model or what identification measured).

Load-side viscous friction (D_l of eq. 2.9) has no place in eqs. 2.3-2.8 and is left out, as in
the dissertation.  No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import pinocchio as pin

from .joints import JOINT_NAMES, joint_index  # noqa: F401 - re-exported
from .model import build_model
from .params import RobotParams

TF_KINDS = ('theta_m/u', 'theta_l/u', 'dtheta_m/u', 'ddtheta_l/u', 'damped_inertia')


@dataclass(frozen=True)
class TwoMass:
    """Two-mass parameters of one joint (Fig. 2.1): motor inertia Jm [kg m^2], load inertia
    Jl [kg m^2] (load side), gear ratio N, reducer stiffness kj [N m/rad] and damping
    dj [N m s/rad] (load side), motor damping dm [N m s/rad]."""
    Jm: float
    Jl: float
    N: float
    kj: float
    dj: float
    dm: float

    def __post_init__(self):
        for name in ('Jm', 'Jl', 'N', 'kj', 'dj', 'dm'):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError) as exc:
                raise ValueError(f'two-mass parameter {name} must be a number, got {v!r}') from exc
            if not np.isfinite(v):
                raise ValueError(f'two-mass parameter {name} must be finite, got {v!r}')
            if v < 0.0 or (v == 0.0 and name in ('Jm', 'Jl', 'N', 'kj')):
                raise ValueError(f'two-mass parameter {name} must be '
                                 f'{">= 0" if name in ("dj", "dm") else "> 0"}, got {v!r}')
            object.__setattr__(self, name, v)

    @property
    def reduced_inertia(self) -> float:
        """J = J_m + J_l / N^2 of eq. 3.17 [kg m^2], motor side."""
        return self.Jm + self.Jl / self.N ** 2


def _posture(params: RobotParams, q) -> np.ndarray:
    if q is None:
        return params.posture('identification')
    if isinstance(q, str):
        return params.posture(q)
    arr = np.asarray(q, dtype=float)
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'posture must be 6 finite joint angles [rad], got {q!r}')
    return arr


def two_mass_parameters(params: RobotParams, joint_index_or_name, q=None,
                        payload_mass: float | None = None, payload_com=None,
                        model: pin.Model | None = None) -> TwoMass:
    """Two-mass parameters of a joint at posture ``q`` (array, posture name, or None for the
    identification posture) with the given payload (default: the file's).  J_l = M_l(q)_ii from
    pinocchio's crba; pass ``model`` to reuse a built model (its payload is then used)."""
    i = joint_index(joint_index_or_name)
    qq = _posture(params, q)
    if model is None:
        model = build_model(params, payload_mass, payload_com)
    data = model.createData()
    M = pin.crba(model, data, qq)
    return TwoMass(Jm=float(params.motor_inertia[i]), Jl=float(M[i, i]),
                   N=float(params.gear_ratio[i]), kj=float(params.joint_stiffness[i]),
                   dj=float(params.joint_damping[i]), dm=float(params.motor_damping[i]))


def _den(tm: TwoMass):
    jd = tm.Jm * tm.dj + tm.Jl * (tm.dj / tm.N ** 2 + tm.dm)          # eq. 2.5
    jk = tm.Jm * tm.kj + tm.Jl * tm.kj / tm.N ** 2 + tm.dj * tm.dm      # eq. 2.6
    return [tm.Jm * tm.Jl, jd, jk, tm.kj * tm.dm]


def two_mass_tf(tm: TwoMass, kind: str = 'dtheta_m/u') -> control.TransferFunction:
    """Transfer function of the two-mass joint: 'theta_m/u' (eq. 2.3), 'theta_l/u' (eq. 2.4),
    'dtheta_m/u' (eq. 2.7), 'ddtheta_l/u' (eq. 2.8) or 'damped_inertia' (eq. 3.17,
    1/(J s + D) with J = J_m + J_l/N^2, D = d_m)."""
    den3 = _den(tm)
    if kind == 'theta_m/u':
        return control.tf([tm.Jl, tm.dj, tm.kj], den3 + [0.0])
    if kind == 'theta_l/u':
        return control.tf([tm.dj, tm.kj], [tm.N * c for c in den3] + [0.0])
    if kind == 'dtheta_m/u':
        return control.tf([tm.Jl, tm.dj, tm.kj], den3)
    if kind == 'ddtheta_l/u':
        return control.tf([tm.dj, tm.kj, 0.0], [tm.N * c for c in den3])
    if kind == 'damped_inertia':
        return control.tf([1.0], [tm.reduced_inertia, tm.dm])
    raise ValueError(f'unknown transfer function kind {kind!r}; known: {list(TF_KINDS)}')


def antiresonance_resonance(tm: TwoMass) -> tuple[float, float]:
    """Undamped antiresonance and resonance of eq. 2.7 in Hz:
    sqrt(k_j/J_l)/(2 pi) and sqrt(k_j (1/J_l + 1/(N^2 J_m)))/(2 pi)."""
    f_ar = np.sqrt(tm.kj / tm.Jl) / (2 * np.pi)
    f_r = np.sqrt(tm.kj * (1.0 / tm.Jl + 1.0 / (tm.N ** 2 * tm.Jm))) / (2 * np.pi)
    return float(f_ar), float(f_r)


def response_extrema(tf: control.TransferFunction, f_lo: float, f_hi: float,
                     points: int = 20000) -> tuple[float, float]:
    """Frequencies [Hz] of the minimum (notch) and maximum (peak) of |tf(j 2 pi f)| on a log grid
    in [f_lo, f_hi] (the damped antiresonance and resonance of eq. 2.7)."""
    f = np.geomspace(f_lo, f_hi, points)
    mag = np.abs(tf(2j * np.pi * f))
    return float(f[np.argmin(mag)]), float(f[np.argmax(mag)])


# ---- the closed loop of eq. 2.12 on eq. 2.3 (the one implementation; flexbot_control.stability
# ---- builds the servo's gain checks on it) ------------------------------------------------------
VELOCITY_MODELS = ('difference', 'measured')


def _check_gains(Kp, Kv, Ki):
    g = np.array([Kp, Kv, Ki], dtype=float)
    if not np.all(np.isfinite(g)):
        raise ValueError(f'gains must be finite, got Kp={Kp}, Kv={Kv}, Ki={Ki}')
    if np.any(g < 0):
        raise ValueError(f'gains must be >= 0, got Kp={Kp}, Kv={Kv}, Ki={Ki}')
    return (float(x) for x in g)


def _check_velocity(velocity):
    if velocity not in VELOCITY_MODELS:
        raise ValueError(f'velocity must be one of {list(VELOCITY_MODELS)}, got {velocity!r}')


def motor_state_space(tm: TwoMass) -> control.StateSpace:
    """Eq. 2.2 (no friction, no transmission error) in state space, u -> (theta_m, dtheta_m),
    states x = (theta_m, dtheta_m, theta_l, dtheta_l).  Its theta_m/u is eq. 2.3."""
    Jm, Jl, N, kj, dj, dm = tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm
    a = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-kj / (N * N * Jm), -(dm + dj / (N * N)) / Jm, kj / (N * Jm), dj / (N * Jm)],
        [0.0, 0.0, 0.0, 1.0],
        [kj / (N * Jl), dj / (N * Jl), -kj / Jl, -dj / Jl],
    ])
    b = np.array([[0.0], [1.0 / Jm], [0.0], [0.0]])
    c = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return control.ss(a, b, c, np.zeros((2, 1)))


def pid_tf(Kp: float, Kv: float, Ki: float) -> control.TransferFunction:
    """C(s) of eq. 2.12, motor position error -> feedback torque, in minimal form:
    (Kv s + Ki)(s + Kp)/s = (Kv s^2 + (Kp Kv + Ki) s + Kp Ki)/s, with the integrator cancelled
    exactly when Ki = 0 or Kp = 0 (then the numerator has the root s = 0).  Improper: use it only
    in a loop with eq. 2.3."""
    Kp, Kv, Ki = _check_gains(Kp, Kv, Ki)
    if Ki == 0.0:
        return control.tf(np.polymul([Kv], [1.0, Kp]), [1.0])
    if Kp == 0.0:
        return control.tf([Kv, Ki], [1.0])
    return control.tf([Kv, Kp * Kv + Ki, Kp * Ki], [1.0, 0.0])


def _static_gain(d, dt):
    """A memoryless discrete system y = d u."""
    rows, cols = d.shape
    return control.ss(np.zeros((0, 0)), np.zeros((0, cols)), np.zeros((rows, 0)), d, dt)


def _tustin_pi(Kv, Ki, dt):
    """Kv + Ki * dt/2 (z + 1)/(z - 1): the PI of the servo's PPICascade (flexbot_control.cascade)."""
    if Ki == 0.0:       # no integrator: no cancelled pole/zero pair at z = 1
        return control.tf([Kv], [1.0], dt)
    return control.tf([Kv + 0.5 * Ki * dt, -Kv + 0.5 * Ki * dt], [1.0, -1.0], dt)


def discrete_pid_tf(Kp: float, Kv: float, Ki: float, dt: float) -> control.TransferFunction:
    """The sampled P-PI cascade of eq. 2.12 as the servo runs it (PPICascade) with the encoder
    velocity of the simulator (backward difference (z - 1)/(dt z) of the position): motor
    position error -> torque,
    C(z) = (Kv + Ki dt/2 (z + 1)/(z - 1)) (Kp + (z - 1)/(dt z)).
    For Kp = 0 the trapezoidal integral of the differenced error telescopes to the mean of the
    last two errors, C(z) = Kv (z - 1)/(dt z) + Ki (z + 1)/(2 z), with no pole at z = 1."""
    Kp, Kv, Ki = _check_gains(Kp, Kv, Ki)
    _check_dt(dt)
    if Kp == 0.0 and Ki > 0.0:
        return control.tf([Kv / dt + 0.5 * Ki, -Kv / dt + 0.5 * Ki], [1.0, 0.0], dt)
    return _tustin_pi(Kv, Ki, dt) * control.tf([Kp * dt + 1.0, -1.0], [dt, 0.0], dt)


def _check_dt(dt):
    if dt is None or not (np.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be finite and > 0, got {dt}')


def _discrete_controller(Kp, Kv, Ki, dt, velocity):
    """The servo's controller as a discrete system (theta_m, dtheta_m) -> -u."""
    if velocity == 'difference':
        return control.ss(discrete_pid_tf(Kp, Kv, Ki, dt)) * _static_gain(np.array([[1.0, 0.0]]),
                                                                          dt)
    # measured velocity: e_v = -(Kp theta_m + dtheta_m) for a zero reference
    return control.ss(_tustin_pi(Kv, Ki, dt)) * _static_gain(np.array([[Kp, 1.0]]), dt)


def closed_loop_poles(tm: TwoMass, Kp: float, Kv: float, Ki: float, dt: float | None = None,
                      delay_samples: int = 0, velocity: str = 'difference') -> np.ndarray:
    """Poles of the loop eq. 2.12 + eq. 2.3 (u = -C theta_m), sorted, as eigenvalues of the
    closed-loop state matrix (robust for the clustered slow poles).

    ``dt=None``: continuous (s-plane).  States eq. 2.2 plus the integral torque z = Ki int(e_v),
    e_v = -(Kp theta_m + dtheta_m), u = Kv e_v + z; with Ki = 0 or Kp = 0 the controller is the
    PD u = -((Kp Kv + Ki) theta_m + Kv dtheta_m) (the minimal form of :func:`pid_tf`, no
    spurious pole at s = 0).  Kp = Ki = 0 leaves the position integrator of eq. 2.3: a pole at
    s = 0.

    ``dt`` given: sampled (z-plane): the plant of eq. 2.2 under a zero-order hold (c2d), then
    ``delay_samples`` whole samples of torque delay, and the discrete cascade of
    the servo's PPICascade (flexbot_control.cascade) (trapezoidal integrator) with the motor velocity
    ``velocity='difference'`` (backward difference of the encoder position, as
    the robot's encoders give it, flexbot_sim.sensors.MotorEncoders in the simulator:
    :func:`discrete_pid_tf`) or ``'measured'``
    (the true dtheta_m sampled)."""
    Kp, Kv, Ki = _check_gains(Kp, Kv, Ki)
    _check_velocity(velocity)
    if int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f'delay_samples must be an integer >= 0, got {delay_samples}')
    plant = motor_state_space(tm)
    if dt is None:
        if delay_samples:
            raise ValueError('a delay needs a sample time dt')
        a, b = plant.A, plant.B
        if Kp > 0.0 and Ki > 0.0:
            # x' = [theta_m, dtheta_m, theta_l, dtheta_l, z]; e_v = -(Kp x0 + x1)
            k = np.array([[Kp, 1.0, 0.0, 0.0]])
            acl = np.block([[a - Kv * b @ k, b], [-Ki * k, np.zeros((1, 1))]])
        else:
            acl = a - b @ np.array([[Kp * Kv + Ki, Kv, 0.0, 0.0]])
        return np.sort_complex(np.linalg.eigvals(acl))
    _check_dt(dt)
    pd = control.c2d(plant, dt, 'zoh')
    if delay_samples:
        pd = pd * control.ss(control.tf([1.0], [1.0] + [0.0] * int(delay_samples), dt))
    loop = control.feedback(pd, _discrete_controller(Kp, Kv, Ki, dt, velocity), sign=-1)
    return np.sort_complex(np.linalg.eigvals(loop.A))


def stability_report(tm: TwoMass, Kp: float, Kv: float, Ki: float, dt: float | None = None,
                     delay_samples: int = 0, velocity: str = 'difference',
                     margin: float = 1e-9) -> tuple[bool, float, str]:
    """(stable, worst, reason) for the loop of :func:`closed_loop_poles`.

    Stable means every pole has Re(s) < -margin (eq. 3.10 asks Re{c_jn} < 0; ``margin`` [1/s]
    > 0 keeps roundoff of a pole at the origin, e.g. zero gains, from passing); a sampled pole
    counts with its equivalent Re(s) = ln|z| / dt.  ``worst`` is the largest real part [1/s]
    (continuous) or the largest modulus (sampled).  ``reason`` is a sentence naming the worst
    pole, 'stable', 'marginally stable' or 'unstable'."""
    margin = float(margin)
    if not np.isfinite(margin) or margin < 0:
        raise ValueError(f'margin must be finite and >= 0, got {margin!r}')
    poles = closed_loop_poles(tm, Kp, Kv, Ki, dt, delay_samples, velocity)
    gains = f'Kp={float(Kp):g}, Kv={float(Kv):g}, Ki={float(Ki):g}'
    if dt is None:
        k = int(np.argmax(poles.real))
        worst = re_s = float(poles[k].real)
        p = poles[k]
        hz = abs(p.imag) / (2 * np.pi)
        where = f'closed-loop pole {p.real:.4g}{p.imag:+.4g}j 1/s ({hz:.3g} Hz)'
        ok_text = f'largest closed-loop pole real part {worst:.4g} 1/s ({gains})'
    else:
        mags = np.abs(poles)
        k = int(np.argmax(mags))
        worst = float(mags[k])
        re_s = np.log(worst) / float(dt) if worst > 0 else -np.inf
        hz = abs(np.angle(poles[k])) / (2 * np.pi * float(dt))
        where = f'sampled closed-loop pole |z| = {worst:.6f} ({hz:.3g} Hz)'
        ok_text = f'largest sampled closed-loop pole modulus {worst:.6f} ({gains}, dt={dt:g} s)'
        gains += f', dt={dt:g} s'
    if re_s < -margin:
        return True, worst, f'stable: {ok_text}'
    kind = 'marginally stable' if abs(re_s) <= margin else 'unstable'
    return False, worst, f'{kind}: {where} of the two-mass joint for {gains}'


def closed_loop_stable(tm: TwoMass, Kp: float, Kv: float, Ki: float, dt: float | None = None,
                       delay_samples: int = 0, margin: float = 1e-9,
                       velocity: str = 'difference') -> bool:
    """True when every closed-loop pole of :func:`closed_loop_poles` is strictly stable
    (see :func:`stability_report`)."""
    return stability_report(tm, Kp, Kv, Ki, dt, delay_samples, velocity, margin)[0]


def fit_dtheta_m_u(f_hz, H, iterations: int = 6) -> control.TransferFunction:
    """Fit the structure of eq. 2.7, (b2 s^2 + b1 s + b0) / (s^3 + a2 s^2 + a1 s + a0), to a
    measured frequency response ``H`` at ``f_hz`` (Levy's linearised least squares, refined by
    Sanathanan-Koerner reweighting; frequencies scaled for conditioning).  Returns the fitted
    transfer function; its zeros give the antiresonance and its complex poles the resonance."""
    f = np.asarray(f_hz, dtype=float)
    H = np.asarray(H, dtype=complex)
    if f.ndim != 1 or f.shape != H.shape or f.size < 8:
        raise ValueError('fit needs matching 1-D f and H with at least 8 points')
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(H)) and np.all(f > 0)):
        raise ValueError('fit needs finite f > 0 and finite H')
    w0 = 2 * np.pi * np.sqrt(f.min() * f.max())
    s = 2j * np.pi * f / w0
    weight = np.ones_like(f)
    for _ in range(iterations):
        # unknowns x = [a2, a1, a0, b2, b1, b0]:  H (a2 s^2 + a1 s + a0) - N(s) = -H s^3
        cols = np.stack([H * s ** 2, H * s, H, -s ** 2, -s, -np.ones_like(s)], axis=1)
        rhs = -H * s ** 3
        A = cols * weight[:, None]
        b = rhs * weight
        x, *_ = np.linalg.lstsq(np.vstack([A.real, A.imag]), np.concatenate([b.real, b.imag]),
                                rcond=None)
        den = s ** 3 + x[0] * s ** 2 + x[1] * s + x[2]
        weight = 1.0 / np.abs(den)
    a2, a1, a0, b2, b1, b0 = x
    # undo the frequency scaling s' = s / w0
    num = [b2 / w0 ** 2, b1 / w0, b0]
    den = [1.0 / w0 ** 3, a2 / w0 ** 2, a1 / w0, a0]
    return control.tf(num, den)


def tf_antiresonance_resonance(tf: control.TransferFunction) -> tuple[float, float]:
    """(|zero|, |complex pole|) / 2 pi in Hz of a transfer function of the eq. 2.7 structure:
    the natural frequencies of its complex zero pair and of its complex pole pair."""
    z = tf.zeros()
    p = tf.poles()
    zc = z[np.abs(z.imag) > 1e-9 * np.abs(z)]
    pc = p[np.abs(p.imag) > 1e-9 * np.abs(p)]
    if zc.size == 0 or pc.size == 0:
        raise ValueError('transfer function has no complex zero/pole pair')
    return float(np.abs(zc[0]) / (2 * np.pi)), float(np.abs(pc[0]) / (2 * np.pi))
