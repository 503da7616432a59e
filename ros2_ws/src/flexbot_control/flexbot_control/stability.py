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
"""

from __future__ import annotations

import numpy as np
from flexbot_description.linearize import (VELOCITY_MODELS, TwoMass, closed_loop_poles,
                                   motor_state_space, pid_tf, stability_report,
                                   two_mass_parameters, two_mass_tf)

from .cascade import validate_dt, validate_gains

__all__ = ['TwoMass', 'TwoMassJoint', 'check_gains_stable', 'closed_loop_poles', 'is_stable',
           'motor_state_space', 'pid_tf', 'two_mass_tf']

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


def check_gains_stable(params, model, kp, kv, ki, q, dt, delay_samples: int = 0,
                       velocity: str = 'difference', margin: float = 1e-9):
    """Would these P-PI gains (eq 2.12) keep every joint's two-mass loop stable (eq 3.10)?

    Per joint j and per posture in ``q`` ((6,) or (k, 6) load-side positions): the two-mass
    model of Fig 2.1 with J_l = M_l(q)_jj (pinocchio crba via
    :func:`flexbot_description.linearize.two_mass_parameters`, payload of ``model``), closed by the
    sampled cascade of :class:`~flexbot_control.cascade.PPICascade` at period ``dt``; the test
    is :func:`flexbot_description.linearize.stability_report` (all |z| < 1 with ``margin``).  Postures
    giving the same J_l for a joint are checked once (e.g. every sample of a joint-1 arc: M_jj
    depends on the outboard joints only).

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
    :func:`~flexbot_control.cascade.validate_gains`), a bad posture, dt or delay.
    """
    kp, kv, ki = validate_gains(kp, kv, ki)
    dt = validate_dt(dt)
    qs = _postures(q)
    if not isinstance(delay_samples, (int, np.integer)) or delay_samples < 0:
        raise ValueError(f'delay_samples must be a non-negative integer, got {delay_samples!r}')
    if velocity not in VELOCITY_MODELS:
        raise ValueError(f'velocity must be one of {list(VELOCITY_MODELS)}, got {velocity!r}')
    reasons = []
    for j in range(6):
        checked = []
        for qq in qs:
            tm = two_mass_parameters(params, j, qq, model=model)
            if any(abs(tm.Jl - jl) <= 1e-9 * jl for jl in checked):
                continue
            checked.append(tm.Jl)
            ok, _, reason = stability_report(tm, kp[j], kv[j], ki[j], dt=dt,
                                             delay_samples=int(delay_samples),
                                             velocity=velocity, margin=margin)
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
