"""Recursive Newton-Euler feedforward (F2 of Fig 2.6) and the motor reference (F1), sec 2.4.

The feedforward is computed once per trajectory, before it runs (the dissertation: "the
feedforward torque calculation requires the desired robot joint trajectory to be entirely known
in advance").

Load side (eq 2.11 with the load-side rigid-body terms of eq 2.9):
    tau_l = M_l(q) ddq + C(q, dq) dq + G(q)            (pinocchio.rnea, per sample)
Motor side, for a rigid transmission theta_m = N q (eq 2.10 with the spring torque = tau_l):
    tau_m = tau_l / N + J_m N ddq + d_m N dq
            [+ F_mc sgn(N dq) + (D_l dq + F_lc sgn(dq)) / N]   (optional nominal friction, off)
F1: theta_m,ref = N q_ref, dtheta_m,ref = N dq_ref (eq 5.7, the dissertation's baseline), or
with deflection compensation theta_m,ref = N (q_ref + tau_l,ref / k_j) (the reducer spring
carries tau_l = k_j (theta_m / N - q) of eq 2.2, so this motor reference puts the LOAD on q_ref
in steady state; k_j from the nominal model), see :func:`deflected_motor_reference`.

Pinocchio has no batched rnea in its Python API, so the load torques come from a loop over the
samples calling ``pinocchio.rnea`` (about 1 us per call for 6 DOF); everything after it (the motor
mapping) is vectorised over time with numpy.  The sign functions of the optional friction terms are
smoothed with tanh(v / v_eps) so the feedforward stays continuous through zero velocity.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def _check_model(model, width: int):
    if not isinstance(model, pin.Model):
        raise ValueError(f'model must be a pinocchio.Model, got {type(model).__name__}')
    if model.nq != model.nv:
        raise ValueError(f'model must have nq == nv (revolute joints), got nq={model.nq}, '
                         f'nv={model.nv}')
    if model.nv != width:
        raise ValueError(f'trajectory has {width} joints but the model has nv={model.nv}')
    if np.any(np.asarray(model.armature) != 0.0):
        raise ValueError('model has a non-zero armature (rotor inertia): rnea would include it '
                         'and the motor inertia would be counted twice; pass the load-side model '
                         '(armature 0)')


def _as_samples(name: str, a, width=None) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a numeric array, got {type(a).__name__}') from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ValueError(f'{name} must have shape (T, n_joints) with T >= 1, got {np.shape(a)}')
    if width is not None and arr.shape[1] != width:
        raise ValueError(f'{name} must have {width} columns, got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f'{name} has a non-finite value at sample {bad[0]}, joint {bad[1] + 1}')
    return np.ascontiguousarray(arr)


def _joint_vector(name: str, v, width: int, *, positive: bool = False) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 0:
        arr = np.full(width, float(arr))
    if arr.shape != (width,):
        raise ValueError(f'{name} must be a scalar or have {width} elements, got shape '
                         f'{arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, got {arr.tolist()}')
    if positive and np.any(arr <= 0):
        raise ValueError(f'{name} must be > 0 per joint, got {arr.tolist()}')
    if not positive and np.any(arr < 0):
        raise ValueError(f'{name} must be >= 0 per joint, got {arr.tolist()}')
    return arr


def load_torques(model, q, dq, ddq, data=None) -> np.ndarray:
    """Load-side joint torques tau_l = rnea(q, dq, ddq) for every sample, (T, nv) -> (T, nv).

    A loop over samples: pinocchio has no batched rnea in Python.
    """
    q = _as_samples('q', q)
    width = q.shape[1]
    dq = _as_samples('dq', dq, width)
    ddq = _as_samples('ddq', ddq, width)
    if not (len(q) == len(dq) == len(ddq)):
        raise ValueError(f'q, dq, ddq must have the same number of samples, got '
                         f'{len(q)}, {len(dq)}, {len(ddq)}')
    _check_model(model, width)
    data = model.createData() if data is None else data
    tau = np.empty_like(q)
    rnea = pin.rnea
    for i in range(len(q)):
        tau[i] = rnea(model, data, q[i], dq[i], ddq[i])
    return tau


def gravity_torques(model, q, data=None) -> np.ndarray:
    """Load-side gravity torques G(q) (pinocchio.computeGeneralizedGravity) per sample, (T, nv)."""
    q = _as_samples('q', q)
    _check_model(model, q.shape[1])
    data = model.createData() if data is None else data
    tau = np.empty_like(q)
    grav = pin.computeGeneralizedGravity
    for i in range(len(q)):
        tau[i] = grav(model, data, q[i])
    return tau


def motor_torque_from_load(tau_l, dq, ddq, gear_ratio, motor_inertia, motor_damping, *,
                           motor_coulomb=None, load_viscous=None, load_coulomb=None,
                           friction_velocity: float = 1e-3) -> np.ndarray:
    """Map load torques to motor torques for a rigid transmission (eqs 2.9-2.10, theta_m = N q):

        tau_m = tau_l / N + J_m N ddq + d_m N dq
                [+ F_mc tanh(N dq / v) + (D_l dq + F_lc tanh(dq / v)) / N]

    Arrays (T, n) over time, per-joint parameters (n,); vectorised.  Friction terms optional.
    """
    tau_l = _as_samples('tau_l', tau_l)
    n = tau_l.shape[1]
    dq = _as_samples('dq', dq, n)
    ddq = _as_samples('ddq', ddq, n)
    gr = _joint_vector('gear_ratio', gear_ratio, n, positive=True)
    jm = _joint_vector('motor_inertia', motor_inertia, n)
    dm = _joint_vector('motor_damping', motor_damping, n)
    tau_m = tau_l / gr + (jm * gr) * ddq + (dm * gr) * dq
    v = float(friction_velocity)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f'friction_velocity must be > 0, got {friction_velocity!r}')
    if motor_coulomb is not None:
        fmc = _joint_vector('motor_coulomb', motor_coulomb, n)
        tau_m += fmc * np.tanh(gr * dq / v)
    if load_viscous is not None:
        tau_m += (_joint_vector('load_viscous', load_viscous, n) / gr) * dq
    if load_coulomb is not None:
        tau_m += (_joint_vector('load_coulomb', load_coulomb, n) / gr) * np.tanh(dq / v)
    return tau_m


def rne_feedforward(model, q, dq, ddq, gear_ratio, motor_inertia, motor_damping,
                    gravity_only: bool = False, *, data=None, motor_coulomb=None,
                    load_viscous=None,
                    load_coulomb=None, friction_velocity: float = 1e-3) -> np.ndarray:
    """Motor feedforward torque u_ff (T, n) for a whole load-side reference q, dq, ddq (T, n).

    RNE (F2 of Fig 2.6): tau_l from pinocchio.rnea per sample, then
    tau_m = tau_l / N + J_m N ddq + d_m N dq (+ optional nominal friction, off by default).
    gravity_only=True gives G(q)/N only (the identification mode of Fig 2.7: feedforward for
    gravity compensation only; dq and ddq are ignored and may be None).
    """
    if gravity_only:
        q = _as_samples('q', q)
        gr = _joint_vector('gear_ratio', gear_ratio, q.shape[1], positive=True)
        return gravity_torques(model, q, data) / gr
    tau_l = load_torques(model, q, dq, ddq, data)
    return motor_torque_from_load(tau_l, dq, ddq, gear_ratio, motor_inertia, motor_damping,
                                  motor_coulomb=motor_coulomb, load_viscous=load_viscous,
                                  load_coulomb=load_coulomb, friction_velocity=friction_velocity)


def gravity_feedforward(model, q, gear_ratio, data=None) -> np.ndarray:
    """Motor torque that holds the load against gravity: G(q)/N (Fig 2.7, identification).

    q of shape (n,) gives (n,); q of shape (T, n) gives (T, n).
    """
    single = np.ndim(q) == 1
    out = rne_feedforward(model, q, None, None, gear_ratio, 0.0, 0.0, gravity_only=True, data=data)
    return out[0] if single else out


def motor_reference(q, dq, gear_ratio):
    """F1 of Fig 2.6: theta_m,ref = N q_ref, dtheta_m,ref = N dq_ref (arrays (T, n) or (n,))."""
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    if q.shape != dq.shape or q.ndim not in (1, 2):
        raise ValueError(f'q and dq must have the same shape (n,) or (T, n), got {q.shape}, '
                         f'{dq.shape}')
    gr = _joint_vector('gear_ratio', gear_ratio, q.shape[-1], positive=True)
    return q * gr, dq * gr


def deflected_motor_reference(q, dq, tau_l, dt, gear_ratio, stiffness):
    """F1 with deflection compensation: theta_m,ref = N (q + tau_l / k_j) and its derivative
    N (dq + d tau_l/dt / k_j) (arrays (T, n); d tau_l/dt by second-order central differences,
    np.gradient, at the sample time dt). With a rigid-body reference tau_l of
    :func:`load_torques`, the spring of eq 2.2 then holds the load on q in steady state instead of
    letting it sag by tau_l / k_j (gravity: tau_g / k_j)."""
    q = _as_samples('q', q)
    n = q.shape[1]
    dq = _as_samples('dq', dq, n)
    tau_l = _as_samples('tau_l', tau_l, n)
    if not (len(q) == len(dq) == len(tau_l)):
        raise ValueError('q, dq and tau_l must have the same number of samples')
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f'dt must be finite and > 0, got {dt!r}')
    gr = _joint_vector('gear_ratio', gear_ratio, n, positive=True)
    k = _joint_vector('stiffness', stiffness, n, positive=True)
    dtau = np.gradient(tau_l, dt, axis=0) if len(tau_l) > 1 else np.zeros_like(tau_l)
    return gr * (q + tau_l / k), gr * (dq + dtau / k)
