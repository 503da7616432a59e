"""Discrete per-joint P-PI cascade of the FANUC servo (dissertation sec 2.4, Fig 2.6, eq 2.12).

Per joint, on the motor side:

    outer position loop (P):   v_cmd = Kp (theta_ref - theta) + dtheta_ref
    inner velocity loop (PI):  e_v   = v_cmd - dtheta
                               u     = Kv e_v + Ki * integral(e_v) + u_ff

With dtheta = s theta and dtheta_ref = s theta_ref the velocity error is e_v = (s + Kp) e with
e = theta_ref - theta, so the feedback torque is

    u_fb / e = (Kv + Ki/s)(s + Kp) = (Kv s^2 + (Kp Kv + Ki) s + Kp Ki) / s      (eq 2.12).

Discretisation: the measured motor velocity is used directly (no numerical differentiation),
so only the integrator is discretised.  It uses the trapezoidal rule (Tustin),

    I_k = I_{k-1} + dt/2 (e_v,k + e_v,k-1),

whose frequency response dt/2 (z+1)/(z-1) at z = exp(j w dt) equals 1/(j w) times the real factor
(w dt/2)/tan(w dt/2): no phase error, and a gain error below 0.83 % at 100 Hz for dt = 0.5 ms
(forward or backward Euler would add a phase error of w dt/2 = 9 degrees there).  With the exact
velocity error the discrete e -> u response therefore matches eq 2.12 within 1 % up to 100 Hz
(:func:`cascade_frequency_response`; checked against python-control in the tests).

Torque limits and anti-windup: the output is clipped to +-torque_limit per joint.  Anti-windup is
*conditional integration* (clamping): the integrator is not advanced on a sample where the
unclipped output is beyond the limit and the velocity error would drive it further out; it keeps
integrating when the error pulls the output back inside.  The integrator is stored as the integral
torque z = Ki * integral(e_v) and is additionally clamped to +-torque_limit, since an integral
torque beyond what the motor can give is never useful.  Storing the torque (not the bare integral)
also makes a change of Ki between iterations bumpless.

The class never imports rclpy; ``update`` is the 2 kHz hot path: it allocates nothing (all buffers
are preallocated) and does not validate its arguments (the servo validates what comes in from ROS).
"""

from __future__ import annotations

import numpy as np

N_JOINTS = 6

# Gains of the dissertation (units: Kp [1/s], Kv [N m s/rad], Ki [N m/rad], motor side).
# Table 3.1 (sec 3.7): initial and final (iteration 65) ESC-tuned gains, per joint J1..J6.
TABLE_3_1_INITIAL = {
    'kp': np.array([10.0, 10.0, 10.0, 20.0, 15.0, 20.0]),
    'kv': np.array([0.2300, 0.2000, 0.0507, 0.0560, 0.0020, 0.0040]),
    'ki': np.array([0.1000, 0.1000, 0.0100, 0.2000, 0.0020, 0.0040]),
}
TABLE_3_1_FINAL = {
    'kp': np.array([10.293, 10.030, 9.991, 19.998, 15.000, 19.999]),
    'kv': np.array([0.3493, 0.2250, 0.1010, 0.0622, 0.0025, 0.0069]),
    'ki': np.array([0.1257, 0.1310, 0.0954, 0.2010, 0.0024, 0.0035]),
}
# Table 2.1 (sec 2.5): feedback gains during the identification of joint i (row i); Ki = 0 always.
# The joint under test gets its own low gains (the diagonal), the others the same holding gains.
_T21_KP = np.array([
    [0.0, 10.0, 10.0, 20.0, 20.0, 20.0],
    [10.0, 5.0, 10.0, 20.0, 20.0, 20.0],
    [10.0, 10.0, 2.0, 20.0, 20.0, 20.0],
    [10.0, 10.0, 10.0, 0.0, 20.0, 20.0],
    [10.0, 10.0, 10.0, 20.0, 0.0, 20.0],
    [10.0, 10.0, 10.0, 20.0, 20.0, 0.0],
])
_T21_KV = np.array([
    [0.0, 0.2280, 0.05072, 0.08592, 0.0046, 0.003986],
    [0.1533, 0.1, 0.05072, 0.08592, 0.0046, 0.003986],
    [0.1533, 0.2280, 0.01, 0.08592, 0.0046, 0.003986],
    [0.1533, 0.2280, 0.05072, 0.0, 0.0046, 0.003986],
    [0.1533, 0.2280, 0.05072, 0.08592, 0.0, 0.003986],
    [0.1533, 0.2280, 0.05072, 0.08592, 0.0046, 0.0],
])


def identification_gains(joint_index: int) -> dict:
    """Gains of Table 2.1 (sec 2.5) while joint ``joint_index`` (0-based) is identified.

    Returns a dict of arrays kp, kv, ki (ki is zero for every joint, as in the dissertation).
    """
    if not isinstance(joint_index, (int, np.integer)) or not 0 <= joint_index < N_JOINTS:
        raise ValueError(f'joint_index must be an integer in 0..{N_JOINTS - 1}, got '
                         f'{joint_index!r}')
    return {'kp': _T21_KP[joint_index].copy(), 'kv': _T21_KV[joint_index].copy(),
            'ki': np.zeros(N_JOINTS)}


def _as_joint_array(name: str, value, n: int, *, allow_inf: bool = False) -> np.ndarray:
    """A float array of shape (n,) from a scalar or a length-n sequence, finite (or +inf)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric, got {value!r}') from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f'{name} must be a scalar or have {n} elements, got shape {arr.shape}')
    bad = np.isnan(arr) | (np.isinf(arr) if not allow_inf else np.isneginf(arr))
    if np.any(bad):
        raise ValueError(f'{name} must be finite, got {arr.tolist()} (bad at joints '
                         f'{(np.flatnonzero(bad) + 1).tolist()})')
    return arr


def validate_gains(kp, kv, ki, n: int = N_JOINTS):
    """Check P-PI gains (eq 2.12): finite, non-negative, scalar or one per joint.

    Returns (kp, kv, ki) as float arrays of shape (n,).  Raises ValueError naming the gain and
    joint. Stability against the plant is checked elsewhere (``flexbot_control.stability``).
    """
    out = []
    for name, val in (('kp', kp), ('kv', kv), ('ki', ki)):
        arr = _as_joint_array(name, val, n)
        neg = arr < 0.0
        if np.any(neg):
            raise ValueError(f'{name} must be >= 0 (motor-side gains of eq 2.12), got '
                             f'{arr.tolist()} '
                             f'(negative at joints {(np.flatnonzero(neg) + 1).tolist()})')
        out.append(arr)
    return tuple(out)


def validate_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'dt must be a positive number of seconds, got {dt!r}') from exc
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f'dt must be a positive finite number of seconds, got {dt!r}')
    return dt


def validate_torque_limit(torque_limit, n: int = N_JOINTS) -> np.ndarray:
    lim = _as_joint_array('torque_limit', torque_limit, n, allow_inf=True)
    if np.any(lim <= 0.0):
        raise ValueError(f'torque_limit must be > 0 per joint (inf for none), got {lim.tolist()}')
    return lim


class PPICascade:
    """Vectorised discrete P-PI cascade of eq 2.12 with torque limits and conditional-integration
    anti-windup (see the module docstring for the discretisation).

    Parameters: kp [1/s], kv [N m s/rad], ki [N m/rad] (scalars or one per joint), dt [s] (servo
    period), torque_limit [N m] (scalar or per joint, +inf for none).  All motor side.
    """

    def __init__(self, kp, kv, ki, dt, torque_limit, n_joints: int = N_JOINTS):
        self.n = int(n_joints)
        self.dt = validate_dt(dt)
        self.torque_limit = validate_torque_limit(torque_limit, self.n)
        self._neg_limit = -self.torque_limit
        self.kp, self.kv, self.ki = validate_gains(kp, kv, ki, self.n)
        self._ki_half_dt = self.ki * (0.5 * self.dt)
        n = self.n
        # state
        self.integral = np.zeros(n)      # z = Ki * integral(e_v)  [N m]
        self._ev_prev = np.zeros(n)
        # per-sample buffers (no allocation in update)
        self._ev = np.zeros(n)
        # [unclipped output, candidate integral] side by side: one test of both against the
        # limit (the usual sample has neither beyond it)
        self._tz = np.zeros(2 * n)
        self._tmp = self._tz[:n]
        self._zc = self._tz[n:]
        self._tz_abs = np.zeros(2 * n)
        self._tz_beyond = np.zeros(2 * n, dtype=bool)
        self._lim2 = np.zeros(2 * n)
        self._lim2[:n] = self._lim2[n:] = self.torque_limit
        self._u = np.zeros(n)
        self._hold = np.zeros(n, dtype=bool)
        self._btmp = np.zeros(n, dtype=bool)
        self._tmp2 = np.zeros(n)
        self._out = np.zeros(n)

    # ---- configuration (not hot path) -------------------------------------------------------
    def reset(self) -> None:
        """Zero the integrator and the stored velocity error (start of an iteration)."""
        self.integral.fill(0.0)
        self._ev_prev.fill(0.0)
        self._u.fill(0.0)

    def set_gains(self, kp, kv, ki) -> None:
        """Replace the gains (validated first; on a ValueError nothing changes).

        The integral torque is kept (bumpless in Ki); call ``reset`` for a fresh start.
        """
        kp, kv, ki = validate_gains(kp, kv, ki, self.n)
        self.kp[:] = kp
        self.kv[:] = kv
        self.ki[:] = ki
        np.multiply(self.ki, 0.5 * self.dt, out=self._ki_half_dt)

    def set_torque_limit(self, torque_limit) -> None:
        lim = validate_torque_limit(torque_limit, self.n)
        self.torque_limit[:] = lim
        np.negative(self.torque_limit, out=self._neg_limit)
        self._lim2[:self.n] = self._lim2[self.n:] = lim

    @property
    def saturated(self) -> np.ndarray:
        """Per joint: True where the last ``update`` clipped the torque to the limit."""
        return np.abs(self._u) > self.torque_limit

    @property
    def gains(self) -> dict:
        return {'kp': self.kp.copy(), 'kv': self.kv.copy(), 'ki': self.ki.copy()}

    # ---- hot path ------------------------------------------------------------------------------
    def update(self, theta_ref, dtheta_ref, theta, dtheta, u_ff, out=None):
        """One servo sample: motor torque u [N m] from motor-side reference and measurement.

        theta_ref, dtheta_ref: reference motor position/velocity (F1 = N * theta_l,ref);
        theta, dtheta: measured motor position/velocity; u_ff: feedforward torque (RNE, F2, and any
        injected excitation).  Arrays of shape (n,).  Returns ``out`` (or an internal buffer that
        is overwritten on the next call).  ``saturated`` tells which joints were clipped.
        """
        ev = self._ev
        tmp = self._tmp
        subtract, add, multiply = np.subtract, np.add, np.multiply
        # velocity command and velocity error: e_v = Kp (theta_ref - theta) + dtheta_ref - dtheta
        subtract(theta_ref, theta, out=ev)
        multiply(ev, self.kp, out=ev)
        add(ev, dtheta_ref, out=ev)
        subtract(ev, dtheta, out=ev)
        # candidate integral torque (trapezoidal rule)
        zc = self._zc
        integral = self.integral
        add(ev, self._ev_prev, out=zc)
        multiply(zc, self._ki_half_dt, out=zc)
        add(zc, integral, out=zc)
        # unclipped output with the candidate integral
        u = self._u
        multiply(self.kv, ev, out=u)
        add(u, u_ff, out=u)
        add(u, zc, out=tmp)
        lim, neg = self.torque_limit, self._neg_limit
        # the usual sample: neither the unclipped output nor the candidate integral beyond the
        # limit; then the clips below change nothing and the output is tmp, bit for bit
        np.abs(self._tz, out=self._tz_abs)
        np.greater(self._tz_abs, self._lim2, out=self._tz_beyond)
        if True not in self._tz_beyond.tolist():
            integral[:] = zc
            self._ev, self._ev_prev = self._ev_prev, ev
            u[:] = tmp                       # u + integral, as below
            if out is None:
                out = self._out
            out[:] = tmp
            return out
        # conditional integration: hold where |u| > limit and e_v pushes further out
        # (tmp * e_v > 0 means e_v drives the unclipped output further out, on either side)
        btmp = self._btmp
        tmp2 = self._tmp2
        np.abs(tmp, out=tmp2)
        np.greater(tmp2, lim, out=btmp)
        if True in btmp.tolist():            # some joint beyond its limit: hold selectively
            hold = self._hold
            multiply(tmp, ev, out=tmp2)
            np.greater(tmp2, 0.0, out=hold)
            np.logical_and(hold, btmp, out=hold)
            np.logical_not(hold, out=btmp)
            np.copyto(integral, zc, where=btmp)
        else:                                # the usual case: accept the candidate
            integral[:] = zc
        # clipping as two ufuncs: np.clip's Python wrappers cost more than the work here
        np.maximum(integral, neg, out=integral)
        np.minimum(integral, lim, out=integral)
        # this sample's e_v becomes the stored one (swap buffers instead of copying)
        self._ev, self._ev_prev = self._ev_prev, ev
        # final output with the accepted integral, clipped
        add(u, integral, out=u)
        if out is None:
            out = self._out
        np.maximum(u, neg, out=out)
        np.minimum(out, lim, out=out)
        return out


def cascade_frequency_response(kp, kv, ki, dt, freqs_hz) -> np.ndarray:
    """Frequency response e -> u_fb of the discrete cascade implemented by :class:`PPICascade`.

    With the exact velocity error e_v = (j w + Kp) e (measured velocity, no differentiation) and
    the trapezoidal integrator:  C_d(w) = (j w + Kp) (Kv + Ki dt/2 (z+1)/(z-1)),  z = exp(j w dt).
    Compare with eq 2.12, C(s) = (Kv s^2 + (Kp Kv + Ki) s + Kp Ki)/s.
    Gains may be scalars or arrays; the result broadcasts to shape (len(freqs), *gain shape).
    """
    dt = validate_dt(dt)
    f = np.asarray(freqs_hz, dtype=float)
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError('freqs_hz must be a non-empty 1-D array of positive finite frequencies')
    if np.any(f >= 0.5 / dt):
        raise ValueError(f'freqs_hz must stay below the Nyquist frequency {0.5 / dt:g} Hz')
    kp, kv, ki = (np.asarray(x, dtype=float) for x in (kp, kv, ki))
    w = 2.0 * np.pi * f
    z = np.exp(1j * w * dt)
    integ = (0.5 * dt) * (z + 1.0) / (z - 1.0)
    shape = (-1,) + (1,) * np.broadcast(kp, kv, ki).ndim
    w = w.reshape(shape)
    integ = integ.reshape(shape)
    return (1j * w + kp) * (kv + ki * integ)
