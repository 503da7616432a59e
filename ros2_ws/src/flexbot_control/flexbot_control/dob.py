"""Disturbance-observer (DOB) framework for stable controller tuning, chapter 4 (eqs 4.3-4.11).

Equivalent controller from the error E* to the torque U (eq 4.3):

    C_ue*(s) = C(s) C_t(s) / (C_t(s) + Q(s) (C(s) - C_t(s)))

with C the fixed stabilising PID, C_t the tuned PID (eqs 4.9, 4.10) and the Q filter of eq 4.11,

    C(s)   = (Kv s^2 + (Kv Kp + Ki) s + Kp Ki) / s^2                     (eq 4.9)
    C_t(s) = (Kvt s^2 + (Kvt Kpt + Kit) s + Kpt Kit) / s^2                (eq 4.10)
    Q(s)   = wn^2 / (s^2 + 2 wn s + wn^2),  wn = 40 pi ("20 Hz bandwidth")  (eq 4.11)

C_ue* behaves like C_t where Q = 1 (low frequencies) and like C where Q = 0.  Eq 4.11 is critically
damped: |Q| = 1/2 at 20 Hz, its -3 dB frequency is 0.644 wn / 2 pi = 12.9 Hz.

Which error: eq 4.9 is eq 2.12 divided by s.  In chapter 4 the plant G is u -> dtheta_m (eq 2.7),
so E* is the motor VELOCITY error e_v = dtheta_ref - dtheta_m, and C(s) e_v = [eq 2.12 / s] (s e_p)
= eq 2.12 applied to the position error e_p = theta_ref - theta_m: the same loop as the P-PI
cascade.  With C_t = C, C_ue* = C for any Q: the DOB mode equals the cascade (see the tests).

Implementation (per joint, lean discrete update like :class:`~flexbot_control.cascade.PPICascade`,
same signature so the servo can swap them).  C_ue* is biproper with a double integrator on e_v; a
realisation that integrates e_v twice would drift from the measured position, so one integration is
replaced by the measured position error (e_p = e_v / s exactly in the continuous model):

    C_ue*(s) e_v = [a s + c/s + F1(s)] e_p,    a = Kv (the high-frequency gain),
    u = a e_v + c * integral(e_p) + F1(s) e_p + u_ff,

where F1 is biproper with the poles of C_ue* other than s = 0 (the partial fractions are computed
exactly from the polynomials).  F1 is discretised with python-control ``c2d(..., 'tustin')``
(bilinear; frequency warping tan(w dt/2)/(w dt/2) - 1 = 0.8 % at 100 Hz, 0.03 % at 20 Hz), the
integrator with the trapezoidal rule (also Tustin), conditional-integration anti-windup and torque
limits as in the cascade.  ``dob_frequency_response`` gives the implemented discrete response; the
tests compare it with python-control's continuous eq 4.3.

Stability (sec 4.3): the small-gain conditions eq 4.6 ||Q/(1 + G C)||_inf < 1 and eq 4.7
||C_t^-1 C Q/(1 - Q + C G)||_inf < 1 for a nominal plant G (u -> dtheta_m), with the H-infinity
norm by frequency gridding and a local refinement (python-control's ``norm`` needs slycot,
which is not installed).
"""

from __future__ import annotations

import control
import numpy as np
from scipy.optimize import minimize_scalar

from .cascade import N_JOINTS, validate_dt, validate_gains, validate_torque_limit

OMEGA_N = 40.0 * np.pi      # eq 4.11


# ---- continuous-time building blocks (python-control) -------------------------------------------
def pid_velocity_form(kp, kv, ki) -> control.TransferFunction:
    """C(s) of eq 4.9 / C_t(s) of eq 4.10, (Kv s^2 + (Kv Kp + Ki) s + Kp Ki)/s^2, on e_v."""
    return control.tf([kv, kv * kp + ki, kp * ki], [1.0, 0.0, 0.0])


def q_filter(omega_n=OMEGA_N) -> control.TransferFunction:
    """Q(s) = wn^2/(s^2 + 2 wn s + wn^2), eq 4.11 (wn = 40 pi: the dissertation's 20 Hz)."""
    w = float(omega_n)
    if not np.isfinite(w) or w <= 0:
        raise ValueError(f'omega_n must be positive and finite, got {omega_n!r}')
    return control.tf([w * w], [1.0, 2.0 * w, w * w])


def _polys(sys):
    num, den = control.tfdata(sys)
    return np.atleast_1d(np.squeeze(num[0][0])), np.atleast_1d(np.squeeze(den[0][0]))


def dob_equivalent_controller(c, ct, q, minimal: bool = True) -> control.TransferFunction:
    """C_ue*(s) = C C_t / (C_t + Q (C - C_t)), eq 4.3, for SISO transfer functions C, C_t, Q.

    Computed on the polynomials, C = Nc/Dc, C_t = Nt/Dt, Q = Nq/Dq:
    C_ue* = Nc Nt Dq / (Nt Dc Dq + Nq (Nc Dt - Nt Dc)); ``minimal`` cancels common roots (minreal).
    """
    nc, dc = _polys(c)
    nt, dt_ = _polys(ct)
    nq, dq = _polys(q)
    num = np.polymul(np.polymul(nc, nt), dq)
    den = np.polyadd(np.polymul(np.polymul(nt, dc), dq),
                     np.polymul(nq, np.polysub(np.polymul(nc, dt_), np.polymul(nt, dc))))
    den = np.trim_zeros(den, 'f')
    if den.size == 0:
        raise ValueError('C_t + Q (C - C_t) is identically zero: eq 4.3 is undefined')
    sys = control.tf(num, den)
    return control.minreal(sys, verbose=False) if minimal else sys


def dob_controller_tf(c_gains, ct_gains, omega_n=OMEGA_N) -> control.TransferFunction:
    """Continuous C_ue*(s) of eq 4.3 with the PIDs of eqs 4.9-4.10 and Q of eq 4.11 (e_v -> u)."""
    return dob_equivalent_controller(pid_velocity_form(*c_gains), pid_velocity_form(*ct_gains),
                                     q_filter(omega_n))


def _decompose(c_gains, ct_gains, omega_n):
    """Exact split C_ue*(s) e_v = (a s + c/s + F1(s)) e_p for the PIDs of eqs 4.9-4.10.

    Returns a, c, (num F1, den F1).  Needs Kp Ki > 0 for C (then C_ue* has exactly a double
    pole at s = 0).
    """
    kp, kv, ki = c_gains
    kpt, kvt, kit = ct_gains
    w2 = omega_n * omega_n
    nc = np.array([kv, kv * kp + ki, kp * ki])
    nt = np.array([kvt, kvt * kpt + kit, kpt * kit])
    dq = np.array([1.0, 2.0 * omega_n, w2])
    p = np.polyadd(np.polymul(nt, dq), w2 * np.polysub(nc, nt))     # C_ue* = Nc Nt Dq / (s^2 P)
    num = np.polymul(np.polymul(nc, nt), dq)                          # degree 6
    a = num[0] / p[0]                                                 # = Kv
    # the s^6 terms cancel exactly (a is their ratio): drop them, leaving degree <= 5
    num0 = np.polysub(num, a * np.polymul(p, [1.0, 0.0, 0.0]))[1:]
    c = np.polyval(num0, 0.0) / np.polyval(p, 0.0)                    # residue of num0/(s P) at 0
    r = np.polysub(num0, c * p)
    # r(0) = 0 by construction: divide by s exactly (drop the constant term)
    q1 = r[:-1]
    return float(a), float(c), (q1, p)


def _check_c_gains(kp, kv, ki, n):
    kp, kv, ki = validate_gains(kp, kv, ki, n)
    if np.any(kp * ki <= 0) or np.any(kv <= 0):
        raise ValueError('the fixed controller C (eq 4.9) needs Kp, Kv, Ki > 0 per joint '
                         '(a minimum-phase stabilising PID), got '
                         f' kp={kp.tolist()}, kv={kv.tolist()}, '
                         f'ki={ki.tolist()}')
    return kp, kv, ki


def _check_ct_gains(kp, kv, ki, n):
    kp, kv, ki = validate_gains(kp, kv, ki, n)
    if np.any(kv <= 0):
        raise ValueError('the tuned controller C_t (eq 4.10) needs Kv > 0 per joint so C_t^-1 is '
                         f'proper and stable (sec 4.3, limitation 1), got kv={kv.tolist()}')
    return kp, kv, ki


class DOBController:
    """Per-joint discrete DOB-framework controller of eq 4.3 (see the module docstring).

    c_gains = (kp, kv, ki) of the fixed C (eq 4.9), ct_gains of the tuned C_t (eq 4.10), scalars or
    per joint; omega_n of Q (eq 4.11); dt the servo period; torque_limit per joint.  ``set_gains``
    changes C_t (the tuned controller), ``set_base_gains`` changes C.  Same ``update`` as
    PPICascade.
    """

    def __init__(self, c_gains, ct_gains, dt, torque_limit, omega_n=OMEGA_N, n_joints=N_JOINTS):
        self.n = int(n_joints)
        self.dt = validate_dt(dt)
        self.torque_limit = validate_torque_limit(torque_limit, self.n)
        self._neg_limit = -self.torque_limit
        w = float(omega_n)
        if not np.isfinite(w) or w <= 0 or w >= np.pi / self.dt:
            raise ValueError(f'omega_n must be in (0, pi/dt) rad/s, got {omega_n!r}')
        self.omega_n = w
        self.c_gains = _check_c_gains(*c_gains, self.n)
        self.ct_gains = _check_ct_gains(*ct_gains, self.n)
        n = self.n
        self._ep_prev = np.zeros(n)
        self._ev = np.zeros(n)
        self._zc = np.zeros(n)
        self._u = np.zeros(n)
        self._tmp = np.zeros(n)
        self._tmp2 = np.zeros(n)
        self._out = np.zeros(n)
        self._hold = np.zeros(n, dtype=bool)
        self._btmp = np.zeros(n, dtype=bool)
        self.integral = np.zeros(n)
        self._build()

    # ---- configuration --------------------------------------------------------------------------
    def _realise(self, c_gains, ct_gains):
        """Discrete per-joint realisations for the given gains (changes no state)."""
        n, dt = self.n, self.dt
        a = np.empty(n)
        c = np.empty(n)
        blocks = []
        for j in range(n):
            aj, cj, (q1, p) = _decompose(tuple(g[j] for g in c_gains),
                                         tuple(g[j] for g in ct_gains),
                                         self.omega_n)
            a[j], c[j] = aj, cj
            sys = control.c2d(control.ss(control.tf(q1, p)), dt, method='tustin')
            blocks.append(sys)
        # one matrix for all joints: [x+; y] = [[A, B], [C, D]] [x; e_p] with block-diagonal A, B,
        # C, D (F1 has order 4 per joint): one matrix-vector product per sample for all joints
        nx = [b.nstates for b in blocks]
        tot = int(sum(nx))
        big = np.zeros((tot + n, tot + n))
        k = 0
        for j, b in enumerate(blocks):
            m = nx[j]
            if m and np.max(np.abs(np.linalg.eigvals(b.A))) >= 1.0:
                raise ValueError(f'the DOB controller C_ue* (eq 4.3) of joint {j + 1} has '
                                 'unstable poles '
                                 'for these gains (C_t + Q (C - C_t) is not Hurwitz); refused')
            big[k:k + m, k:k + m] = b.A
            big[k:k + m, tot + j] = b.B[:, 0]
            big[tot + j, k:k + m] = b.C[0]
            big[tot + j, tot + j] = b.D[0, 0]
            k += m
        return a, c, big, tot

    def _install(self, real):
        self._a, self._c, self._big, self._nx = real
        self._c_half_dt = self._c * (0.5 * self.dt)
        nx = self._nx
        self._v = np.zeros(nx + self.n)            # [x; e_p]
        self._r = np.zeros(nx + self.n)            # [x+; y]
        self._vx, self._rx = self._v[:nx], self._r[:nx]
        self._ep = self._v[nx:]                    # e_p is written straight into the product
        self._y = self._r[nx:]

    def _build(self):
        self._install(self._realise(self.c_gains, self.ct_gains))

    def reset(self) -> None:
        """Zero every state (start of an iteration)."""
        self._v.fill(0.0)
        self.integral.fill(0.0)
        self._ep_prev.fill(0.0)
        self._u.fill(0.0)

    def set_gains(self, kp, kv, ki) -> None:
        """Set the tuned C_t (eq 4.10); validated, nothing changes on a ValueError. Resets."""
        ct = _check_ct_gains(kp, kv, ki, self.n)
        real = self._realise(self.c_gains, ct)
        self.ct_gains = ct
        self._install(real)
        self.reset()

    def set_base_gains(self, kp, kv, ki) -> None:
        """Set the fixed stabilising controller C (eq 4.9); validated first. Resets."""
        cg = _check_c_gains(kp, kv, ki, self.n)
        real = self._realise(cg, self.ct_gains)
        self.c_gains = cg
        self._install(real)
        self.reset()

    @property
    def gains(self) -> dict:
        kp, kv, ki = self.ct_gains
        return {'kp': kp.copy(), 'kv': kv.copy(), 'ki': ki.copy()}

    @property
    def saturated(self) -> np.ndarray:
        return np.abs(self._u) > self.torque_limit

    # ---- hot path -------------------------------------------------------------------------------
    def update(self, theta_ref, dtheta_ref, theta, dtheta, u_ff, out=None):
        """One servo sample (same contract as PPICascade.update): motor torque [N m]."""
        ep, ev, y, tmp, tmp2 = self._ep, self._ev, self._y, self._tmp, self._tmp2
        np.subtract(theta_ref, theta, out=ep)
        np.subtract(dtheta_ref, dtheta, out=ev)
        # F1(z) e_p for all joints: [x+; y] = [[A, B], [C, D]] [x; e_p]
        np.dot(self._big, self._v, out=self._r)
        np.copyto(self._vx, self._rx)
        # candidate integral c * integral(e_p) (trapezoidal)
        zc = self._zc
        np.add(ep, self._ep_prev, out=zc)
        np.multiply(zc, self._c_half_dt, out=zc)
        np.add(zc, self.integral, out=zc)
        # u = a e_v + F1 e_p + u_ff + integral
        u = self._u
        np.multiply(self._a, ev, out=u)
        np.add(u, y, out=u)
        np.add(u, u_ff, out=u)
        np.add(u, zc, out=tmp)
        # conditional integration (as PPICascade): hold where saturated and e_p pushes further out
        hold, btmp = self._hold, self._btmp
        np.multiply(tmp, ep, out=tmp2)
        np.greater(tmp2, 0.0, out=hold)
        np.abs(tmp, out=tmp2)
        np.greater(tmp2, self.torque_limit, out=btmp)
        np.logical_and(hold, btmp, out=hold)
        np.logical_not(hold, out=btmp)
        np.copyto(self.integral, zc, where=btmp)
        # no clip of this state at the torque limit (unlike the cascade's integral): c/s and F1
        # are partial fractions of C_ue* that nearly cancel when C_t's Kp*Ki is large (F1 then
        # has a slow pole next to s = 0), so the state is not a torque; clipping it at the limit
        # broke the cancellation and destabilised J4 from Kp_t*Ki_t ~ 9e3 (Kp_t 4.7e4 or Ki_t
        # 410 with C's other gains) although the linear loop is stable (dob_range, Table 4.1).
        # The conditional integration above is the anti-windup.
        np.copyto(self._ep_prev, ep)
        np.add(u, self.integral, out=u)
        if out is None:
            out = self._out
        np.clip(u, self._neg_limit, self.torque_limit, out=out)
        return out

    def frequency_response(self, freqs_hz) -> np.ndarray:
        """Implemented discrete e_v -> u response per joint, (len(freqs), n), e_p = e_v/(j w)."""
        return dob_frequency_response(self, freqs_hz)


def dob_frequency_response(ctrl: DOBController, freqs_hz) -> np.ndarray:
    """Discrete response u/e_v of a DOBController: a + (c dt/2 (z+1)/(z-1) + F1_d(z)) / (j w)."""
    f = np.asarray(freqs_hz, dtype=float)
    if f.ndim != 1 or f.size == 0 or np.any(f <= 0) or np.any(f >= 0.5 / ctrl.dt):
        raise ValueError('freqs_hz must be positive frequencies below Nyquist')
    w = 2 * np.pi * f
    z = np.exp(1j * w * ctrl.dt)
    integ = (0.5 * ctrl.dt) * (z + 1) / (z - 1)
    out = np.empty((f.size, ctrl.n), dtype=complex)
    nx = ctrl._nx
    a_, b_ = ctrl._big[:nx, :nx], ctrl._big[:nx, nx:]
    c_, d_ = ctrl._big[nx:, :nx], ctrl._big[nx:, nx:]
    eye = np.eye(nx)
    for k, zk in enumerate(z):
        f1 = np.diag(c_ @ np.linalg.solve(zk * eye - a_, b_) + d_)
        out[k] = ctrl._a + (ctrl._c * integ[k] + f1) / (1j * w[k])
    return out


# ---- small-gain stability conditions (sec 4.3) --------------------------------------------------
def hinf_norm_grid(freq_fn, w_min=1e-2, w_max=1e5, n=4000):
    """sup_w |H(j w)| of a scalar frequency function: log grid plus a bounded local refinement.

    Returns (norm, w_peak [rad/s]).  Hand-written because python-control's ``norm(.., 'inf')``
    needs slycot; the grid plus refinement resolves peaks much narrower than the grid spacing.
    """
    w = np.logspace(np.log10(w_min), np.log10(w_max), n)
    mag = np.abs(freq_fn(w))
    if not np.all(np.isfinite(mag)):
        return float('inf'), float(w[np.argmax(~np.isfinite(mag))])
    k = int(np.argmax(mag))
    lo, hi = np.log10(w[max(k - 1, 0)]), np.log10(w[min(k + 1, n - 1)])
    res = minimize_scalar(lambda lw: -abs(freq_fn(np.array([10 ** lw]))[0]), bounds=(lo, hi),
                          method='bounded', options={'xatol': 1e-10})
    if -res.fun > mag[k]:
        return float(-res.fun), float(10 ** res.x)
    return float(mag[k]), float(w[k])


def _freq(sys):
    return lambda w: np.asarray(sys(1j * np.asarray(w)), dtype=complex)


def small_gain_q_condition(g, c, q=None, **grid):
    """Eq 4.6: C must stabilise the nominal G, and ||Q / (1 + G C)||_inf < 1.

    g: nominal plant u -> dtheta_m (eq 2.7 or a fitted model), c: eq 4.9, q: eq 4.11 (default
    20 Hz). Returns (ok, norm, w_peak, reason).
    """
    q = q_filter() if q is None else q
    loop = control.feedback(c * g, 1)
    if np.any(np.real(loop.poles()) >= 0):
        return False, float('nan'), float('nan'), 'C does not stabilise the nominal plant G'
    gf, cf, qf = _freq(g), _freq(c), _freq(q)
    norm, wp = hinf_norm_grid(lambda w: qf(w) / (1 + gf(w) * cf(w)), **grid)
    ok = norm < 1.0
    return ok, norm, wp, (f'eq 4.6: ||Q/(1+GC)||_inf = {norm:.4g} at {wp / (2 * np.pi):.3g} Hz'
                          f' {"<" if ok else ">="} 1')


def small_gain_ct_condition(g, c, ct, q=None, **grid):
    """Eq 4.7: C_t^-1 stable and ||C_t^-1 C Q / (1 - Q + C G)||_inf < 1 (with eq 4.6's nominal G).

    Returns (ok, norm, w_peak, reason).
    """
    q = q_filter() if q is None else q
    nt, _ = _polys(ct)
    if nt.size > 1 and np.any(np.real(np.roots(nt)) > 0):
        return (False, float('nan'), float('nan'),
                'C_t has a right-half-plane zero: C_t^-1 is unstable')
    gf, cf, ctf, qf = _freq(g), _freq(c), _freq(ct), _freq(q)
    norm, wp = hinf_norm_grid(lambda w: cf(w) * qf(w) / (ctf(w) * (1 - qf(w) + cf(w) * gf(w))),
                              **grid)
    ok = norm < 1.0
    return ok, norm, wp, (f'eq 4.7: ||C_t^-1 C Q/(1-Q+CG)||_inf = {norm:.4g} at '
                          f'{wp / (2 * np.pi):.3g} Hz {"<" if ok else ">="} 1')
