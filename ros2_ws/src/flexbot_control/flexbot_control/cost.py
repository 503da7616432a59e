"""Iteration cost and metrics (sec 3.7, eq 3.27), vectorised over time.

    J = sum_{t=0}^{T} e_m(t)^T W1 e_m(t) + de_m(t)^T W2 de_m(t)            (eq 3.27)

with the motor-side position error e_m = theta_m,ref - theta_m and velocity error
de_m = dtheta_m,ref - dtheta_m.  W1 and W2 are diagonal (scalars or one weight per joint; the
dissertation's single-joint tuning used W1 = 1, W2 = 0.3).  As in eq 3.27 the sum runs over
samples, not time, so J scales with the servo rate.

The load-side cost (the dissertation's future work, sec 3.7: tune on what the tool does, not the
motor) is the same sum on the load-side error e_l = q_ref - q from the ground truth, expressed
in motor units so that it compares with J: J_l = sum W1 (N e_l)^2 + W2 (N de_l)^2, with de_l the
central difference of e_l (np.gradient) at the sample time.  Besides J: the per-joint cost (J = its sum),
RMS and max motor-side errors (position and velocity), RMS and max load-side errors (when the load
side is given), peak torque and the number of samples at the torque limit, per joint.
"""

from __future__ import annotations

import numpy as np

W1_DEFAULT = 1.0
W2_DEFAULT = 0.3


def _series(name, a, shape=None):
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a numeric array') from exc
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ValueError(f'{name} must have shape (T, n_joints) with T >= 1, got {arr.shape}')
    if shape is not None and arr.shape != shape:
        raise ValueError(f'{name} must have shape {shape} like theta_ref, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        i, j = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f'{name} has a non-finite value at sample {i}, joint {j + 1}')
    return arr


def _weights(name, w, n):
    arr = np.asarray(w, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f'{name} must be a non-negative scalar or {n} per-joint weights, got '
                         f'{w!r}')
    return arr


def _limits(torque_limit, n):
    lim = np.asarray(torque_limit, dtype=float)
    if lim.ndim == 0:
        lim = np.full(n, float(lim))
    if lim.shape != (n,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
        raise ValueError(f'torque_limit must be > 0 (scalar or {n} per joint), got '
                         f'{torque_limit!r}')
    return lim


def iteration_cost(e_m, de_m, w1=W1_DEFAULT, w2=W2_DEFAULT):
    """(J, per-joint J) of eq 3.27 from error series e_m, de_m of shape (T, n)."""
    e_m = _series('e_m', e_m)
    de_m = _series('de_m', de_m, e_m.shape)
    n = e_m.shape[1]
    per_joint = _weights('w1', w1, n) * np.einsum('tj,tj->j', e_m, e_m) + \
        _weights('w2', w2, n) * np.einsum('tj,tj->j', de_m, de_m)
    return float(per_joint.sum()), per_joint


def iteration_metrics(theta_ref, dtheta_ref, theta, dtheta, q_ref=None, q=None, tau=None,
                      torque_limit=np.inf, w1=W1_DEFAULT, w2=W2_DEFAULT, gear_ratio=None,
                      dt=None) -> dict:
    """Everything an iteration result reports, from the recorded series (all (T, n), SI units).

    theta_ref/dtheta_ref/theta/dtheta: motor side [rad, rad/s]; q_ref/q: load side [rad] (optional,
    the ground truth, for evaluation); tau: applied motor torque [N m] (optional); torque_limit per
    joint.  Returns a dict of floats and (n,) arrays:
    cost, cost_per_joint (eq 3.27, weights w1, w2), w1, w2, motor_rms, motor_max, motor_vel_rms,
    motor_vel_max, load_rms, load_max (NaN when no load side), load_cost and
    load_cost_per_joint (the load-side cost of the module docstring; NaN without the load side or
    without gear_ratio and dt), peak_torque, saturation_count (samples with |tau| >= limit; zeros
    when no tau), samples.
    """
    theta_ref = _series('theta_ref', theta_ref)
    shape = theta_ref.shape
    n = shape[1]
    e = theta_ref - _series('theta', theta, shape)
    de = _series('dtheta_ref', dtheta_ref, shape) - _series('dtheta', dtheta, shape)
    w1a, w2a = _weights('w1', w1, n), _weights('w2', w2, n)
    cost, per_joint = iteration_cost(e, de, w1a, w2a)
    out = {
        'cost': cost,
        'cost_per_joint': per_joint,
        'w1': w1a,
        'w2': w2a,
        'samples': shape[0],
        'motor_rms': np.sqrt(np.mean(e * e, axis=0)),
        'motor_max': np.max(np.abs(e), axis=0),
        'motor_vel_rms': np.sqrt(np.mean(de * de, axis=0)),
        'motor_vel_max': np.max(np.abs(de), axis=0),
    }
    if (q_ref is None) != (q is None):
        raise ValueError('give both q_ref and q (load side) or neither')
    if q_ref is not None:
        el = _series('q_ref', q_ref, shape) - _series('q', q, shape)
        out['load_rms'] = np.sqrt(np.mean(el * el, axis=0))
        out['load_max'] = np.max(np.abs(el), axis=0)
    else:
        out['load_rms'] = np.full(n, np.nan)
        out['load_max'] = np.full(n, np.nan)
    out['load_cost'] = float('nan')
    out['load_cost_per_joint'] = np.full(n, np.nan)
    if q_ref is not None and gear_ratio is not None and dt is not None:
        gr = np.asarray(gear_ratio, dtype=float)
        if gr.shape != (n,) or not np.all(np.isfinite(gr)) or np.any(gr <= 0):
            raise ValueError(f'gear_ratio must be {n} finite values > 0, got {gear_ratio!r}')
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f'dt must be finite and > 0, got {dt!r}')
        em = el * gr
        dem = np.gradient(em, dt, axis=0) if shape[0] > 1 else np.zeros_like(em)
        out['load_cost'], out['load_cost_per_joint'] = iteration_cost(em, dem, w1a, w2a)
    lim = _limits(torque_limit, n)
    if tau is not None:
        tau = _series('tau', tau, shape)
        a = np.abs(tau)
        out['peak_torque'] = np.max(a, axis=0)
        # a sample counts as saturated when it sits at the limit (relative tolerance for roundoff)
        out['saturation_count'] = np.count_nonzero(a >= lim * (1.0 - 1e-9), axis=0)
    else:
        out['peak_torque'] = np.full(n, np.nan)
        out['saturation_count'] = np.zeros(n, dtype=int)
    return out
