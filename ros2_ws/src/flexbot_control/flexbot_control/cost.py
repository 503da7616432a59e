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


def _sum_sq(name, x):
    """The per-column sums of x * x in eq 3.27 (np.einsum, as iteration_cost); a non-finite
    x gives a non-finite sum (every term >= 0), so x is checked only then (iteration_cost's
    error for it; a finite x whose squares overflow passes, as there)."""
    s = np.einsum('tj,tj->j', x, x)
    if not np.all(np.isfinite(s)):
        _series(name, x)
    return s


def _sub(a, b, buf):
    """a - b, written into buf when a and b are C-ordered (a - b is C-ordered then too; in
    another order it is a new array, as a - b lays it out)."""
    if a.flags.c_contiguous and b.flags.c_contiguous and buf.flags.c_contiguous:
        return np.subtract(a, b, out=buf)
    return a - b


def _norms(x, scratch):
    """RMS and max |x| per column of a (T, n) series, the bits of np.sqrt(np.mean(x * x,
    axis=0)) and np.max(np.abs(x), axis=0), with scratch (or a new array laid out like x, then
    returned) holding the squares and then |x|.  The sum runs over the same array layout as
    np.mean's, so in the same order; a maximum is exact in any order (_column_max)."""
    if scratch is None or scratch.strides != x.strides:
        scratch = np.empty_like(x)
    np.multiply(x, x, out=scratch)
    rms = np.sqrt(np.add.reduce(scratch, axis=0) / x.shape[0])
    np.abs(x, out=scratch)
    return rms, _column_max(scratch), scratch


def _column_max(a):
    """np.max(a, axis=0) of a (T, m) array of finite values by halving, in place (a is
    overwritten): the maximum is exact whatever the order, and this takes ~log2(T) numpy calls
    where np.max over axis 0 of a C-ordered array runs its inner loop once per sample."""
    m = a.shape[0]
    while m > 1:
        h = m // 2
        np.maximum(a[:h], a[m - h:m], out=a[:h])
        m -= h
    return a[0].copy()


def _gradient(f, dt, buf):
    """np.gradient(f, dt, axis=0) of a (T >= 2, n) series (central differences inside, one-sided
    at the ends), the same operations on the same slices, into buf when it is laid out like f
    (np.gradient's result is)."""
    out = buf if buf.strides == f.strides else np.empty_like(f)
    np.subtract(f[2:], f[:-2], out=out[1:-1])
    np.divide(out[1:-1], 2. * dt, out=out[1:-1])
    out[0] = (f[1] - f[0]) / dt
    out[-1] = (f[-1] - f[-2]) / dt
    return out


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

    Called after every iteration, so written for speed (one scratch series for all the norms,
    see _norms): the values are the bits of the plain numpy of each definition (np.mean,
    np.max, np.gradient, np.count_nonzero; test_cost_reference compares them).
    """
    theta_ref = _series('theta_ref', theta_ref)
    shape = theta_ref.shape
    T, n = shape
    theta = _series('theta', theta, shape)
    dtheta_ref = _series('dtheta_ref', dtheta_ref, shape)
    dtheta = _series('dtheta', dtheta, shape)
    w1a, w2a = _weights('w1', w1, n), _weights('w2', w2, n)
    # eq 3.27 on e and de, then their norms; de takes e's memory and el de's once used: fresh
    # pages cost more here than the arithmetic (a page fault per 4 kB, ~60 per series)
    e = theta_ref - theta
    sum_e = _sum_sq('e_m', e)
    rms_e, max_e, scratch = _norms(e, None)
    de = _sub(dtheta_ref, dtheta, e)
    sum_de = _sum_sq('de_m', de)
    per_joint = w1a * sum_e + w2a * sum_de
    cost = float(per_joint.sum())
    rms_de, max_de, scratch = _norms(de, scratch)
    if (q_ref is None) != (q is None):
        raise ValueError('give both q_ref and q (load side) or neither')
    load_cost, load_cost_per_joint = float('nan'), np.full(n, np.nan)
    if q_ref is not None:
        el = _sub(_series('q_ref', q_ref, shape), _series('q', q, shape), de)
        rms_el, max_el, scratch = _norms(el, scratch)
        if gear_ratio is not None and dt is not None:
            gr = np.asarray(gear_ratio, dtype=float)
            if gr.shape != (n,) or not np.all(np.isfinite(gr)) or np.any(gr <= 0):
                raise ValueError(f'gear_ratio must be {n} finite values > 0, got '
                                 f'{gear_ratio!r}')
            dt = float(dt)
            if not np.isfinite(dt) or dt <= 0:
                raise ValueError(f'dt must be finite and > 0, got {dt!r}')
            # el * gr keeps el's C order, so in place it is the same array
            em = np.multiply(el, gr, out=el) if el.flags.c_contiguous else el * gr
            dem = _gradient(em, dt, scratch) if T > 1 else np.zeros_like(em)
            sum_em = _sum_sq('e_m', em)
            sum_dem = _sum_sq('de_m', dem)
            load_cost_per_joint = w1a * sum_em + w2a * sum_dem
            load_cost = float(load_cost_per_joint.sum())
    else:
        rms_el, max_el = np.full(n, np.nan), np.full(n, np.nan)
    lim = _limits(torque_limit, n)
    if tau is not None:
        tau = _series('tau', tau, shape)
        a = np.abs(tau, out=scratch)          # the order of the maximum and counts is free
        # a sample counts as saturated when it sits at the limit (relative tolerance for roundoff)
        at_limit = np.ascontiguousarray((a >= lim * (1.0 - 1e-9)).T)
        saturation_count = np.count_nonzero(at_limit, axis=1)
        peak_torque = _column_max(a)
    else:
        peak_torque = np.full(n, np.nan)
        saturation_count = np.zeros(n, dtype=int)
    return {
        'cost': cost,
        'cost_per_joint': per_joint,
        'w1': w1a,
        'w2': w2a,
        'samples': T,
        'motor_rms': rms_e,
        'motor_max': max_e,
        'motor_vel_rms': rms_de,
        'motor_vel_max': max_de,
        'load_rms': rms_el,
        'load_max': max_el,
        'load_cost': load_cost,
        'load_cost_per_joint': load_cost_per_joint,
        'peak_torque': peak_torque,
        'saturation_count': saturation_count,
    }
