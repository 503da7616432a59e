"""The servo drive and the motor-side drive train of the plant's truth (no rclpy).

What limits the real arm's gains (sec. 3.7: "J4 and J6 were found to be extremely sensitive to
their velocity gain Kv ... increasing it beyond a certain value would abruptly cause the joint
to chatter significantly"; Table 4.1: J4's plain PID stable for Kv < 0.25) is absent from the
two-mass joint of eqs. 2.9-2.10 with collocated motor feedback: that loop is stable for any
positive P-PI gains in continuous time.  Two elements of a real drive bring the limit back
(the ``drive`` section of config/m16ib20_truth.yaml, every number with its source there):

* **The torque (current) loop and the transport delay** of the amplifier path (sec. 2.3,
  Fig. 2.5: the target computer's torque command reaches the robot controller through the
  digital-to-analog servo adaptor, which converts it to current; the encoders come back over the
  HSSB serial bus).  The motor torque follows the command u_k (held over the sample, applied
  ``transport_delay`` seconds after the sample instant) through a first-order current loop of
  bandwidth w_c = 2 pi ``current_loop_bandwidth_hz``:

      d tau_m / dt = w_c (u(t - tau_d) - tau_m)                                    (D.1)

  This phase lag (w tau_d + atan(w / w_c), on top of the half sample of the ZOH and the half
  sample of the backward-difference velocity) puts a finite upper limit on Kv of every joint:
  the velocity loop crosses over at about Kv / J_m above the reducer mode.
* **A motor-side drive-train mode** (J5, J6): the wrist motors sit at the rear of the forearm
  and drive their reducers through long hollow shafts and bevel gears; the reducer's input
  (the harmonic drive's wave generator with the bevel gear) is a large share of the motor-side
  inertia J_m.  The rotor J_r = (1 - f) J_m (with the encoder) and the reducer input
  J_in = f J_m are coupled by a shaft of stiffness k_s and damping d_s:

      J_r  ddtheta    = tau_m - d_m dtheta - F_mc sgn - k_s (theta - theta_in) - d_s (..)'
      J_in ddtheta_in = k_s (theta - theta_in) + d_s (..)' - N^-1 [k_j (..) + d_j (..)]   (D.2)

  with k_s = w_s^2 J_r J_in / J_m (w_s = 2 pi ``shaft_frequency_hz``, the shaft's own mode) and
  d_s = 2 zeta_s sqrt(k_s J_r J_in / J_m).  Below the shaft mode J_r + J_in = J_m moves as one
  (eq. 2.7 unchanged); above it the velocity loop sees the small rotor alone and the lightly
  damped resonance peak, which the phase lag of (D.1) turns into the abrupt high-frequency
  chatter of sec. 3.7 at a Kv a few times the tuned one.  ``shaft_frequency_hz = 0``: rigid.

:class:`DriveParams` reads the section; :func:`window_means` gives the exact mean torque of
(D.1) over sub-intervals of a sample (what the integrator of flexbot_sim.dynamics applies);
:func:`joint_state_space`, :func:`frequency_response` and :func:`sampled_loop_poles` are the
linear single-joint model with the drive (the two-mass joint of eq. 2.3 + (D.1) + (D.2)) and its
sampled closed loop under the servo's P-PI cascade of eq. 2.12, the analytic reference of the
tests and of scripts/stable_ranges.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

N_J = 6
_KEYS = ('current_loop_bandwidth_hz', 'transport_delay', 'shaft_inertia_fraction',
         'shaft_frequency_hz', 'shaft_damping_ratio')


@dataclass(frozen=True)
class DriveParams:
    """Per-joint drive parameters (arrays of shape (6,)), see the module docstring.

    current_loop_bandwidth_hz: w_c / 2 pi of (D.1) [Hz] (inf: torque = command)
    transport_delay: tau_d [s] from the sample instant to the command taking effect (< dt)
    shaft_inertia_fraction: f = J_in / J_m of (D.2) (0 with a rigid shaft)
    shaft_frequency_hz: the shaft's mode w_s / 2 pi [Hz] (0 = rigid, no mode)
    shaft_damping_ratio: zeta_s of the shaft mode
    """
    current_loop_bandwidth_hz: np.ndarray
    transport_delay: np.ndarray
    shaft_inertia_fraction: np.ndarray
    shaft_frequency_hz: np.ndarray
    shaft_damping_ratio: np.ndarray

    @property
    def has_shaft(self) -> np.ndarray:
        """bool (6,): joints with a drive-train mode."""
        return (self.shaft_frequency_hz > 0) & (self.shaft_inertia_fraction > 0)

    @classmethod
    def ideal(cls) -> 'DriveParams':
        """No drive dynamics: torque = command at the sample instant, rigid shafts (the plant
        of eqs. 2.9-2.10 alone)."""
        z = np.zeros(N_J)
        return cls(np.full(N_J, np.inf), z.copy(), z.copy(), z.copy(), z.copy())

    @classmethod
    def from_raw(cls, raw: dict | None) -> 'DriveParams':
        """From the ``drive`` mapping of a parameter file (kept by flexbot_description.params in
        RobotParams.raw); a file without one gives :meth:`ideal`.  ValueError names a bad key."""
        if raw is None:
            return cls.ideal()
        if not isinstance(raw, dict):
            raise ValueError("parameter 'drive': must be a mapping")
        vals = {}
        for key in _KEYS:
            if key not in raw:
                raise ValueError(f"parameter file: missing key 'drive.{key}'")
            try:
                arr = np.array(raw[key], dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"parameter 'drive.{key}': must be 6 numbers") from None
            if arr.shape != (N_J,) or np.isnan(arr).any() or (arr < 0).any():
                raise ValueError(f"parameter 'drive.{key}': must be 6 numbers >= 0, got "
                                 f'{raw[key]!r}')
            if key != 'current_loop_bandwidth_hz' and not np.isfinite(arr).all():
                raise ValueError(f"parameter 'drive.{key}': must be finite")
            vals[key] = arr
        if (vals['current_loop_bandwidth_hz'] == 0).any():
            raise ValueError("parameter 'drive.current_loop_bandwidth_hz': must be > 0 "
                             '(inf = ideal torque)')
        if (vals['shaft_inertia_fraction'] >= 1).any():
            raise ValueError("parameter 'drive.shaft_inertia_fraction': must be < 1")
        return cls(**vals)

    @classmethod
    def of(cls, params) -> 'DriveParams':
        """The drive of a RobotParams (its ``raw['drive']``)."""
        return cls.from_raw((getattr(params, 'raw', None) or {}).get('drive'))

    def shaft_coefficients(self, motor_inertia) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                         np.ndarray]:
        """(J_r, J_in, k_s, d_s) per joint of (D.2) for motor inertias J_m (6,); rigid joints
        get J_r = J_m and J_in = k_s = d_s = 0."""
        jm = np.asarray(motor_inertia, dtype=float)
        f = np.where(self.has_shaft, self.shaft_inertia_fraction, 0.0)
        jin = f * jm
        jr = jm - jin
        jred = np.where(self.has_shaft, jr * jin / jm, 0.0)
        ws = 2 * np.pi * self.shaft_frequency_hz
        ks = ws ** 2 * jred
        ds = 2 * self.shaft_damping_ratio * np.sqrt(ks * jred)
        return jr, jin, ks, ds


def window_means(bandwidth_hz, delay, dt: float, windows) -> np.ndarray:
    """Exact mean torque of (D.1) over windows [a, b] (seconds from the sample instant,
    0 <= a < b <= dt) as coefficients of (tau_m(0), u_old, u_new): returns C of shape
    (len(windows) + 1, 3, 6) with mean_n = C[n, 0] tau0 + C[n, 1] u_old + C[n, 2] u_new per
    joint, and the last row the torque at the end of the sample, tau_m(dt).

    Solution of (D.1) with u = u_old before tau_d, u_new after it (T = 1 / w_c):
      t <= tau_d: tau_m = e^(-t/T) tau0 + (1 - e^(-t/T)) u_old
      t >  tau_d: tau_m = e^(-t/T) tau0 + (1 - e^(-tau_d/T)) e^(-(t-tau_d)/T) u_old
                          + (1 - e^(-(t-tau_d)/T)) u_new
    integrated in closed form; T = 0 (infinite bandwidth) is the limit tau_m = u(t - tau_d)."""
    bw = np.asarray(bandwidth_hz, dtype=float)
    td = np.asarray(delay, dtype=float)
    if np.any(td < 0) or np.any(td > dt):
        raise ValueError(f'transport delay must be in [0, dt = {dt:g}] s, got {td.tolist()}')
    T = np.where(np.isfinite(bw), 1.0 / (2 * np.pi * np.where(np.isfinite(bw), bw, 1.0)), 0.0)
    fast = T == 0
    Ts = np.where(fast, 1.0, T)

    def e(t):                       # exp(-t/T), 0 for T = 0 and t > 0
        return np.where(fast, (np.asarray(t) <= 0).astype(float), np.exp(-np.maximum(t, 0) / Ts))

    def int_e(a, b):                # integral of exp(-t/T) over [a, b], t >= 0
        return np.where(fast, 0.0, Ts * (np.exp(-a / Ts) - np.exp(-b / Ts)))

    rows = []
    for a, b in windows:
        a = np.full(N_J, float(a))
        b = np.full(N_J, float(b))
        w = b - a
        c0 = int_e(a, b) / w
        a1, b1 = a, np.minimum(b, td)              # before the switch
        pre = np.maximum(b1 - a1, 0.0)
        c1 = np.where(pre > 0, pre - int_e(a1, np.maximum(b1, a1)), 0.0)
        a2, b2 = np.maximum(a, td), b              # after the switch
        post = np.maximum(b2 - a2, 0.0)
        ipost = np.where(post > 0, int_e(a2 - td, np.maximum(b2, a2) - td), 0.0)
        c1 = c1 + (1.0 - e(td)) * ipost
        c2 = post - ipost
        rows.append(np.stack([c0, c1 / w, c2 / w]))
    end_after = dt - td
    rows.append(np.stack([e(np.full(N_J, dt)), (1.0 - e(td)) * e(end_after) * (dt > td)
                          + (1.0 - e(np.full(N_J, dt))) * (td >= dt),
                          (1.0 - e(end_after)) * (dt > td)]))
    return np.array(rows)


# ---------------------------------------------------------------- linear single-joint model
def joint_state_space(tm, drive: DriveParams, joint: int, actuator: bool = True,
                      load_damping: float = 0.0):
    """(A, B, C) of one joint: the two-mass model of eq. 2.2 (``tm``: a
    flexbot_description.linearize.TwoMass) with the shaft of (D.2) and, with ``actuator``, the
    current loop of (D.1) (without its transport delay, which :func:`sampled_loop_poles` and
    :func:`frequency_response` add).  States [theta, theta_in, q, dtheta, dtheta_in, dq, tau_m]
    (theta_in and dtheta_in left out for a rigid shaft, tau_m without the actuator); input the
    torque command; output C picks the rotor velocity dtheta (C @ x).  ``load_damping``: the
    load-side viscous friction D_l of eq. 2.9 (which eqs. 2.3-2.8 leave out)."""
    Jm, Jl, N, kj, dj, dm = tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm
    jr, jin, ks, ds = (v[joint] for v in drive.shaft_coefficients(np.full(N_J, Jm)))
    shaft = bool(drive.has_shaft[joint])
    bw = drive.current_loop_bandwidth_hz[joint]
    act = actuator and np.isfinite(bw)
    nd = 3 if shaft else 2                          # degrees of freedom
    n = 2 * nd + (1 if act else 0)
    M = np.diag([jr, jin, Jl] if shaft else [Jm, Jl])
    K = np.zeros((nd, nd))
    D = np.zeros((nd, nd))
    g = 1 if shaft else 0                           # the reducer-input coordinate
    lq = nd - 1
    # reducer between theta_g / N and q
    for mat, c in ((K, kj), (D, dj)):
        mat[g, g] += c / N ** 2
        mat[g, lq] -= c / N
        mat[lq, g] -= c / N
        mat[lq, lq] += c
    D[0, 0] += dm
    D[lq, lq] += load_damping
    if shaft:
        for mat, c in ((K, ks), (D, ds)):
            mat[0, 0] += c
            mat[0, 1] -= c
            mat[1, 0] -= c
            mat[1, 1] += c
    Minv = np.linalg.inv(M)
    A = np.zeros((n, n))
    A[:nd, nd:2 * nd] = np.eye(nd)
    A[nd:2 * nd, :nd] = -Minv @ K
    A[nd:2 * nd, nd:2 * nd] = -Minv @ D
    B = np.zeros((n, 1))
    if act:
        wc = 2 * np.pi * bw
        A[nd, 2 * nd] = 1.0 / M[0, 0]
        A[2 * nd, 2 * nd] = -wc
        B[2 * nd, 0] = wc
    else:
        B[nd, 0] = 1.0 / M[0, 0]
    C = np.zeros(n)
    C[nd] = 1.0
    return A, B, C


def frequency_response(tm, drive: DriveParams, joint: int, f_hz, actuator: bool = True,
                       load_damping: float = 0.0):
    """u -> dtheta (rotor velocity) of :func:`joint_state_space`, continuous, with the
    transport delay exp(-j w tau_d) when ``actuator`` [rad/s per N m]."""
    A, B, C = joint_state_space(tm, drive, joint, actuator, load_damping)
    w = 2 * np.pi * np.asarray(f_hz, dtype=float)
    n = A.shape[0]
    H = np.array([C @ np.linalg.solve(1j * wk * np.eye(n) - A, B[:, 0]) for wk in w])
    if actuator:
        H = H * np.exp(-1j * w * drive.transport_delay[joint])
    return H


def _zoh_with_delay(A, B, dt, td):
    """x+ = Phi x + G0 u_k + G1 u_{k-1}: ZOH input switching from u_{k-1} to u_k at td."""
    n = A.shape[0]

    def expm_pair(T):
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = A * T
        M[:n, n:] = B * T
        E = scipy.linalg.expm(M)
        return E[:n, :n], E[:n, n:]
    Phi, _ = expm_pair(dt)
    P2, G0 = expm_pair(dt - td)
    _, Gd = expm_pair(td)
    return Phi, G0[:, 0], (P2 @ Gd)[:, 0]


def sampled_loop_poles(tm, drive: DriveParams, joint: int, Kp: float, Kv: float, Ki: float,
                       dt: float = 5e-4, actuator: bool = True) -> np.ndarray:
    """Closed-loop poles (z-plane) of one joint with the drive under the servo's sampled P-PI
    cascade (flexbot_control.cascade.PPICascade, eq. 2.12): encoder velocity the backward
    difference of the rotor position, trapezoidal integrator, command held from the sample
    instant plus the transport delay (ZOH), zero reference.  State [x, u_{k-1}, theta_{k-1},
    I_{k-1}, e_v,k-1]; u_k = Kv e_v + Ki I_k, e_v = -(Kp theta_k + (theta_k - theta_{k-1})/dt).
    """
    A, B, C = joint_state_space(tm, drive, joint, actuator)
    td = float(drive.transport_delay[joint]) if actuator else 0.0
    Phi, G0, G1 = _zoh_with_delay(A, B, dt, td)
    n = A.shape[0]
    m = n + 4
    eye = np.eye(m)
    th = np.zeros(m)
    th[:n] = np.zeros(n)
    # position of the rotor: the first state
    th[0] = 1.0
    v = (th - eye[n + 1]) / dt
    ev = -(Kp * th + v)
    integ = eye[n + 2] + 0.5 * dt * (ev + eye[n + 3])
    u = Kv * ev + Ki * integ
    Mcl = np.zeros((m, m))
    Mcl[:n, :] = Phi @ eye[:n] + np.outer(G0, u) + np.outer(G1, eye[n])
    Mcl[n] = u
    Mcl[n + 1] = th
    if Ki != 0.0:            # without Ki the integrator state is dead (a pole at 0, not 1)
        Mcl[n + 2] = integ
        Mcl[n + 3] = ev
    return np.linalg.eigvals(Mcl)


def kv_limit(tm, drive: DriveParams, joint: int, Kp: float, Ki: float, kv_start: float,
             dt: float = 5e-4, actuator: bool = True, rel_tol: float = 0.01):
    """Smallest Kv >= ``kv_start`` at which the loop of :func:`sampled_loop_poles` loses
    stability (largest |z| >= 1), by bisection on a geometric bracket, with the frequency of
    the unstable pole [Hz]; (inf, nan) when none below 1e4 kv_start; (kv_start, f) when
    kv_start itself is unstable."""
    def worst(kv):
        p = sampled_loop_poles(tm, drive, joint, Kp, kv, Ki, dt, actuator)
        k = int(np.argmax(np.abs(p)))
        return abs(p[k]), abs(np.angle(p[k])) / (2 * math.pi * dt)
    r, f = worst(kv_start)
    if r >= 1:
        return kv_start, f
    lo = kv_start
    hi = lo * 1.5
    while worst(hi)[0] < 1:
        lo, hi = hi, hi * 1.5
        if hi > 1e4 * kv_start:
            return math.inf, math.nan
    while hi / lo > 1 + rel_tol:
        mid = math.sqrt(lo * hi)
        if worst(mid)[0] < 1:
            lo = mid
        else:
            hi = mid
    return hi, worst(hi)[1]


def sampled_frequency_response(tm, drive: DriveParams, joint: int, f_hz, dt: float = 5e-4,
                               actuator: bool = True, load_damping: float = 0.0):
    """The sampled u_k -> dtheta response as :func:`flexbot_sim.dynamics.measure_joint_frf`
    measures it: the command u_k held over [t_k, t_k+1] (switching after the transport delay),
    the rotor velocity sampled at t_k+1, times that function's half-sample correction
    exp(-j w dt / 2).  Exact for the linear joint of :func:`joint_state_space`:
    H(z) = z C (z I - Phi)^-1 (G0 + G1 / z) exp(-j w dt / 2), z = exp(j w dt)."""
    A, B, C = joint_state_space(tm, drive, joint, actuator, load_damping)
    td = float(drive.transport_delay[joint]) if actuator else 0.0
    Phi, G0, G1 = _zoh_with_delay(A, B, dt, td)
    n = A.shape[0]
    w = 2 * np.pi * np.asarray(f_hz, dtype=float)
    out = []
    for wk in w:
        z = np.exp(1j * wk * dt)
        out.append(z * (C @ np.linalg.solve(z * np.eye(n) - Phi, G0 + G1 / z))
                   * np.exp(-0.5j * wk * dt))
    return np.array(out)
