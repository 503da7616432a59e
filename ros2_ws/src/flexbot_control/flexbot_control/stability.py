"""Closed-loop stability of the joints under the servo's gains (eqs 2.3, 2.7, 2.12, 3.10).

This is what ``servo/set_gains`` uses to refuse gains that would destabilise a joint, and what the
ESC barrier functions of sec 3.4 use (eq 3.10: Re{c_jn} < 0 for every closed-loop pole c_jn of
joint j).

The two-mass model and its closed loop under eq 2.12 have ONE implementation, in
:mod:`flexbot_description.linearize` (model side: :class:`~flexbot_description.linearize.TwoMass`,
the transfer functions of eqs 2.3-2.8; loop side:
:func:`~flexbot_description.linearize.closed_loop_poles`, continuous or sampled the way
:class:`~flexbot_control.cascade.PPICascade` runs: ZOH plant, trapezoidal integrator,
backward-difference or measured motor velocity, optional torque delay).  It lives in the
description package because the servo, the tuners and the simulator's parameter tests all use
it, each with the parameters it may know: the servo the NOMINAL model (DESIGN.md section 7).  This module adds the controller-facing pieces: :func:`is_stable`
(a verdict and a sentence for a service reply) and :func:`check_gains_stable` (all joints, all
postures of a task, the loop model of the lockstep simulation).

Speed (``servo/set_gains`` runs :func:`check_gains_stable` once per ESC iteration, issue 12
item 7): the sampled loop of :func:`check_gains_stable` is assembled here with numpy
(:func:`sampled_loop_matrix`: the same ZOH plant, delay, trapezoidal PI and differenced or
measured velocity as ``linearize.closed_loop_poles``, a state-space realisation of the same
order written out by hand instead of python-control's tf -> ss -> feedback), its eigenvalues
taken of that 5-7 state matrix, and three things cached (pure functions of their keys, so the
verdicts cannot change): the ZOH discretisation per two-mass joint and dt (an expm, the bulk
of the old cost), the diagonal of M_l(q) per posture (one crba for all six joints), and the
verdict per joint, gains and loop model (a tuner changes one joint's gains: the other five
come from the cache).  ``test_stability.py`` checks the verdicts against
``linearize.stability_report`` on random gains, near the boundary included.
"""

from __future__ import annotations

import functools
import threading
from collections import OrderedDict

import numpy as np
import pinocchio as pin
import scipy.linalg
from flexbot_description.linearize import (VELOCITY_MODELS, TwoMass, closed_loop_poles,
                                   motor_state_space, pid_tf, stability_report,
                                   two_mass_tf)

from .cascade import validate_dt, validate_gains

__all__ = ['TwoMass', 'TwoMassJoint', 'check_gains_stable', 'closed_loop_poles', 'is_stable',
           'motor_state_space', 'pid_tf', 'sampled_loop_matrix', 'sampled_report',
           'two_mass_tf']

# The joint model of the servo's checks: positional fields (Jm, Jl, N, kj, dj, dm), as before.
TwoMassJoint = TwoMass


def is_stable(kp, kv, ki, joint: TwoMass, dt=None, delay_samples: int = 0,
              velocity: str = 'difference', margin: float = 1e-9):
    """Is the joint's closed loop (eqs 2.3 + 2.12) asymptotically stable?

    Returns (stable, worst, reason) of :func:`flexbot_description.linearize.stability_report`: ``worst``
    is the largest real part of the closed-loop poles [1/s] for dt=None, the largest pole
    modulus for a sampled loop; stable means Re(s) < -margin (sampled: ln|z|/dt).  Bad input
    (non-finite or negative gains, a bad dt, delay or velocity model) gives (False, nan, the
    error message): a verdict for a service reply, never an exception.
    """
    if not isinstance(joint, TwoMass):
        return False, float('nan'), (f'joint must be a flexbot_description.linearize.TwoMass, got '
                                     f'{type(joint).__name__}')
    try:
        return stability_report(joint, kp, kv, ki, dt=dt, delay_samples=delay_samples,
                                velocity=velocity, margin=margin)
    except (TypeError, ValueError) as exc:
        return False, float('nan'), str(exc)


def _postures(q) -> np.ndarray:
    """One posture (6,) or several (k, 6) as a finite (k, 6) float array."""
    try:
        arr = np.array(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'q must be joint positions [rad], got {q!r}') from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] != 6:
        raise ValueError(f'q must have shape (6,) or (k, 6), got {np.shape(q)}')
    if not np.all(np.isfinite(arr)):
        raise ValueError('q must be finite')
    return arr


# ---------------------------------------------------------------- the fast sampled loop
@functools.lru_cache(maxsize=512)
def _zoh(tm: TwoMass, dt: float):
    """Eq 2.2 (``linearize.motor_state_space``) under a zero-order hold of period ``dt``:
    (A_d, B_d) = the blocks of expm([[A, B], [0, 0]] dt), as scipy's cont2discrete 'zoh' (the
    c2d of ``linearize.closed_loop_poles``) computes them.  Cached: the plant does not depend
    on the gains.  Read-only arrays (shared by every caller)."""
    plant = motor_state_space(tm)
    a, b = np.asarray(plant.A, dtype=float), np.asarray(plant.B, dtype=float)
    em = np.zeros((5, 5))
    em[:4, :4], em[:4, 4:] = a, b
    ms = scipy.linalg.expm(em * dt)
    ad, bd = ms[:4, :4].copy(), ms[:4, 4:].copy()
    ad.flags.writeable = bd.flags.writeable = False
    return ad, bd


def _controller(kp, kv, ki, dt, velocity):
    """The servo's sampled P-PI (eq 2.12 as PPICascade runs it) as (A_c, B_c, C_c, D_c), input
    the measured motor signal y_k, output the feedback torque u_c (u_k = -u_c,k), the same
    transfer function and order as ``linearize._discrete_controller``:

    * 'difference' (y = theta_m, encoder velocity (theta_k - theta_k-1)/dt): state
      p_k = theta_k-1, velocity-loop error e_k = (Kp + 1/dt) theta_k - p_k/dt; with Ki > 0 the
      trapezoidal integrator's state s_k+1 = s_k + Ki dt e_k and u_c = (Kv + Ki dt/2) e_k + s_k
      (= Kv e + Ki dt/2 (z+1)/(z-1) e); Ki = 0: u_c = Kv e_k; Kp = 0 < Ki: the telescoped form
      u_c = Kv (theta_k - p_k)/dt + Ki (theta_k + p_k)/2 (no pole at z = 1).
    * 'measured' (y = (theta_m, dtheta_m)): e_k = Kp theta_k + dtheta_k, the same PI."""
    if velocity == 'difference':
        if kp == 0.0 and ki > 0.0:
            return (np.zeros((1, 1)), np.ones((1, 1)), np.array([[0.5 * ki - kv / dt]]),
                    np.array([[kv / dt + 0.5 * ki]]))
        g = kv + 0.5 * ki * dt
        v = kp + 1.0 / dt
        if ki == 0.0:
            return (np.zeros((1, 1)), np.ones((1, 1)), np.array([[-kv / dt]]),
                    np.array([[kv * v]]))
        return (np.array([[0.0, 0.0], [-ki, 1.0]]), np.array([[1.0], [ki * dt * v]]),
                np.array([[-g / dt, 1.0]]), np.array([[g * v]]))
    k = np.array([[kp, 1.0]])
    if ki == 0.0:
        return np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), kv * k
    return (np.ones((1, 1)), ki * dt * k, np.ones((1, 1)), (kv + 0.5 * ki * dt) * k)


def sampled_loop_matrix(tm: TwoMass, kp: float, kv: float, ki: float, dt: float,
                        delay_samples: int = 0, velocity: str = 'difference') -> np.ndarray:
    """State matrix of the sampled loop eq 2.12 + eq 2.2 of ``linearize.closed_loop_poles``
    (ZOH plant, ``delay_samples`` whole samples of torque delay, the controller of
    :func:`_controller`, u = -C y), assembled with numpy:
    A_cl = [[A_p - B_p D_c C_p, -B_p C_c], [B_c C_p, A_c]], with (A_p, B_p, C_p) the ZOH plant
    behind the delay line.  Gains, dt, delay and velocity are NOT validated here (see
    :func:`check_gains_stable`)."""
    ad, bd = _zoh(tm, float(dt))
    d = int(delay_samples)
    n = 4 + d
    ap = np.zeros((n, n))
    ap[:4, :4] = ad
    bp = np.zeros((n, 1))
    if d:
        ap[:4, n - 1:n] = bd              # the plant is driven by the oldest torque w_d
        for i in range(1, d):
            ap[4 + i, 4 + i - 1] = 1.0    # w_i+1 <- w_i
        bp[4, 0] = 1.0                    # w_1 <- u
    else:
        bp[:4] = bd
    ny = 1 if velocity == 'difference' else 2
    cp = np.zeros((ny, n))
    cp[0, 0] = 1.0
    if ny == 2:
        cp[1, 1] = 1.0
    ac, bc, cc, dc = _controller(float(kp), float(kv), float(ki), float(dt), velocity)
    m = ac.shape[0]
    acl = np.empty((n + m, n + m))
    acl[:n, :n] = ap - bp @ dc @ cp
    acl[:n, n:] = -bp @ cc
    acl[n:, :n] = bc @ cp
    acl[n:, n:] = ac
    return acl


@functools.lru_cache(maxsize=4096)
def sampled_report(tm: TwoMass, kp: float, kv: float, ki: float, dt: float,
                   delay_samples: int = 0, velocity: str = 'difference',
                   margin: float = 1e-9) -> tuple[bool, float, str]:
    """(stable, worst, reason) of the sampled loop, as ``linearize.stability_report`` with
    ``dt`` gives them (same test: ln(max |z|)/dt < -margin, eq 3.10 in the z-plane; same
    sentence), from the eigenvalues of :func:`sampled_loop_matrix`.  Cached per joint, gains
    and loop model (a pure function of them).  Arguments are NOT validated here."""
    poles = np.linalg.eigvals(sampled_loop_matrix(tm, kp, kv, ki, dt, delay_samples,
                                                  velocity))
    gains = f'Kp={float(kp):g}, Kv={float(kv):g}, Ki={float(ki):g}'
    mags = np.abs(poles)
    k = int(np.argmax(mags))
    worst = float(mags[k])
    re_s = np.log(worst) / float(dt) if worst > 0 else -np.inf
    hz = abs(np.angle(poles[k])) / (2 * np.pi * float(dt))
    if re_s < -margin:
        return True, worst, (f'stable: largest sampled closed-loop pole modulus {worst:.6f} '
                             f'({gains}, dt={dt:g} s)')
    kind = 'marginally stable' if abs(re_s) <= margin else 'unstable'
    return False, worst, (f'{kind}: sampled closed-loop pole |z| = {worst:.6f} ({hz:.3g} Hz) '
                          f'of the two-mass joint for {gains}, dt={dt:g} s')


_DIAG_CACHE: OrderedDict = OrderedDict()
_DIAG_CACHE_SIZE = 256
_DIAG_LOCK = threading.Lock()          # callers may sit on several executor threads


def _load_inertias(model, q: np.ndarray) -> np.ndarray:
    """diag M_l(q) (pinocchio crba, the payload of ``model``): J_l of all six joints at one
    posture, as ``linearize.two_mass_parameters`` takes it.  Cached per (model, posture) in a
    small LRU that holds a reference to the model (so its id is not reused while cached; the
    model is treated as immutable, as the servo uses it)."""
    key = (id(model), q.tobytes())
    with _DIAG_LOCK:
        hit = _DIAG_CACHE.get(key)
        if hit is not None and hit[0] is model:
            _DIAG_CACHE.move_to_end(key)
            return hit[1]
    data = model.createData()
    diag = np.array(np.diag(pin.crba(model, data, q)), dtype=float)
    diag.flags.writeable = False
    with _DIAG_LOCK:
        _DIAG_CACHE[key] = (model, diag)
        while len(_DIAG_CACHE) > _DIAG_CACHE_SIZE:
            _DIAG_CACHE.popitem(last=False)
    return diag


def check_gains_stable(params, model, kp, kv, ki, q, dt, delay_samples: int = 0,
                       velocity: str = 'difference', margin: float = 1e-9):
    """Would these P-PI gains (eq 2.12) keep every joint's two-mass loop stable (eq 3.10)?

    Per joint j and per posture in ``q`` ((6,) or (k, 6) load-side positions): the two-mass
    model of Fig 2.1 with J_l = M_l(q)_jj (pinocchio crba, payload of ``model``, as
    :func:`flexbot_description.linearize.two_mass_parameters` takes it), closed by the
    sampled cascade of :class:`~flexbot_control.cascade.PPICascade` at period ``dt``; the test
    is that of :func:`flexbot_description.linearize.stability_report` (all |z| < 1 with
    ``margin``), computed by :func:`sampled_report` (numpy, cached; see the module docstring).
    Postures giving the same J_l for a joint are checked once (e.g. every sample of a joint-1
    arc: M_jj depends on the outboard joints only).

    The loop model that matches the lockstep simulation: the simulator publishes the encoders of
    sample k, the servo answers with u_k and the simulator applies u_k over [t_k, t_k+1]: a
    zero-order hold with NO extra delay, hence ``delay_samples=0`` (use 1 for a loop that applies
    the torque one sample late, e.g. a real-time loop whose answer misses the sample).  The
    encoder velocity is the backward difference of the quantised position
    (flexbot_sim.sensors.MotorEncoders), hence ``velocity='difference'``.

    Kp = Kv = Ki = 0 on a joint, and Kp = Ki = 0 (the joint under test in Table 2.1), leave the
    motor position uncontrolled: a closed-loop pole at z = 1, reported as marginally stable and
    refused (the identification gains are applied by the servo itself, not through here).

    Returns (ok, reasons): ``reasons`` has one sentence per failing joint (empty when ok).
    Raises ValueError for gains that are not finite, negative or not one per joint (see
    :func:`~flexbot_control.cascade.validate_gains`), a bad posture, dt, delay or margin.
    """
    kp, kv, ki = validate_gains(kp, kv, ki)
    dt = validate_dt(dt)
    qs = _postures(q)
    if not isinstance(delay_samples, (int, np.integer)) or delay_samples < 0:
        raise ValueError(f'delay_samples must be a non-negative integer, got {delay_samples!r}')
    if velocity not in VELOCITY_MODELS:
        raise ValueError(f'velocity must be one of {list(VELOCITY_MODELS)}, got {velocity!r}')
    margin = float(margin)
    if not np.isfinite(margin) or margin < 0:
        raise ValueError(f'margin must be finite and >= 0, got {margin!r}')
    diags = [_load_inertias(model, qq) for qq in qs]
    reasons = []
    for j in range(6):
        checked = []
        for qq, diag in zip(qs, diags):
            jl = float(diag[j])
            if any(abs(jl - c) <= 1e-9 * c for c in checked):
                continue
            checked.append(jl)
            tm = TwoMass(Jm=float(params.motor_inertia[j]), Jl=jl,
                         N=float(params.gear_ratio[j]), kj=float(params.joint_stiffness[j]),
                         dj=float(params.joint_damping[j]), dm=float(params.motor_damping[j]))
            ok, _, reason = sampled_report(tm, float(kp[j]), float(kv[j]), float(ki[j]),
                                           float(dt), int(delay_samples), velocity, margin)
            if not ok:
                if kp[j] == 0.0 and ki[j] == 0.0:
                    reason += (' (Kp = Ki = 0 leaves the motor position uncontrolled; the '
                               'Table 2.1 identification gains are applied by the servo itself '
                               'in identification mode)')
                where = np.array2string(qq, precision=3, separator=', ')
                reasons.append(f'joint_{j + 1} (J_l = {tm.Jl:.4g} kg m^2 at q = {where}): '
                               f'{reason}')
                break
    return not reasons, reasons
