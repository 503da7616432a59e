"""The barrier of ESC inside the DOB framework (sec 6.2's future work: ch. 3's tuner on C_t).

Why not eq 3.13.  In pid mode the tuned PID alone closes the loop on the two-mass joint, so its
stability is the closed-loop poles of eq 3.10 and the barrier of eq 3.13 watches them.  In the
DOB framework of Fig 4.3 the loop is closed by C_ue* of eq 4.3,

    C_ue* = C C_t / (C_t + Q (C - C_t)),

with C fixed (the stabilising PID of eq 4.9) and only C_t of eq 4.10 tuned.  Its stability
rests on sec 4.3's small-gain argument, not on C_t's poles with the plant:

* C stabilises the nominal G (u -> dtheta_m, eq 2.7), Q of eq 4.11 stable, and eq 4.6
  ||Q / (1 + G C)||_inf < 1: these do not involve C_t; they are checked once, when the barrier
  is built (ValueError otherwise: the run cannot use the framework);
* limitation 1, C_t^-1 stable and proper (Kv_t > 0, zeros -Kp_t and -Ki_t/Kv_t in the open left
  half plane; sampled: Jury's test on the position-form PID, which holds for those gains);
* eq 4.7, the small-gain condition on the only block that varies:

      m(x) = ||T||_inf < 1,   T = C_t^-1 G_EU = -C_t^-1 C Q / (1 - Q + C G).

  m < 1 guarantees the framework stable whatever the high-frequency modes of G do within Q's
  stop band; it is sufficient, not necessary (the DOB stays stable far outside it in the
  Table 4.1 study, README).  Eq 4.8 reads it as a LOWER bound on C_t: m falls as C_t grows.

The barrier is eq 3.13's construction carried over to that margin: eq 3.13 is gamma over the
squared distance of the return difference 1 + L from 0 on the line Re s = -sigma_0; here the
small-gain loop's return difference 1 - T is at least 1 - m away from 0 at every frequency, so

    B(x) = gamma / (1 - m(x))^2,   +inf when m >= 1 or C_t^-1 is unstable,          (eq 3.13')

evaluated for both the continuous blocks and the sampled blocks the servo runs (m = the larger
of the two: the guarantee needs both).  B >= gamma, grows without bound as the guarantee is
about to be lost, and flattens to gamma as C_t grows (m -> 0): in the DOB the barrier only bites
when the tuner lowers C_t towards eq 4.8's bound.  No sigma_0: the tolerance is the margin itself.
gamma is chosen as in sec 3.7, B(x_1) = J(x_1)/10 (:meth:`DobBarrier.choose_gamma`).

Where eq 4.7 does not even hold at C_t = C (then C_ue* = C, a loop C stabilises, yet m >= 1: the
condition is only sufficient; the nominal J1 at home with Table 3.1's gains has m = 2.32,
sampled 2.45) there is no guarantee to keep, and the barrier cannot start inside its domain.
``guarantee`` False is that case: B = 0 and the domain is the servo's admission alone (C_t^-1
stable and proper, C_ue* stable; eq 4.6 still checked once); the margin is still computed and
reported.

Gradient (sec 3.4: computed apart from the measured cost's): at the maximiser omega* of |T|
the norm is stationary in omega, so (as for eq 3.15) dm/dx = d|T(j omega*)|/dx at fixed omega*:
T = H / C_t with H = -C Q / (1 - Q + C G) independent of C_t, so
dm/dx = -m Re[(dC_t/dx) / C_t] at omega*, and dB/dx = 2 gamma / (1 - m)^3 dm/dx.
Checked against finite differences in the tests.

The servo's own refusal of a C_t (flexbot_control.dob_check + the realisation in dob.py):
C_t^-1 stable and proper, eq 4.6 (fixed here), and C_ue* itself stable: its denominator is
s^2 (Nt Dq + Nq (Nc - Nt)) for PIDs C = Nc/s^2, C_t = Nt/s^2, and the servo refuses a C_t for
which Nt Dq + Nq (Nc - Nt) is not Hurwitz (its Tustin realisation would be unstable).  That
check is part of :meth:`DobBarrier.sampled_ok`, so the step-size tree never proposes a C_t the
servo would refuse.

Blocks.  Continuous: G = beta/alpha of eq 2.7 (flexbot_tuning.barrier.plant_polynomials), C and
C_t on the velocity error (eqs 4.9-4.10), Q of eq 4.11.  Sampled as the servo runs them (the
same as flexbot_tuning.dob_analysis, which is the slow reference these numbers are tested
against): P_d = z^-d ZOH[G/s] (the cached ZOH of flexbot_tuning.barrier), the position-form PIDs
Kv (z - 1)/(dt z) + (Kv Kp + Ki) + Kp Ki dt/2 (z + 1)/(z - 1), Q by Tustin (s = 2/dt (z-1)/(z+1));
eqs 4.6-4.7 are homogeneous, so the position form gives the same norms.  H is computed once per
joint on a log grid (continuous 1e-2 .. 1e6 rad/s, sampled 1e-2 rad/s .. Nyquist); a margin is
then |H / C_t| on the grid plus a bounded scalar refinement (scipy.optimize.minimize_scalar in
log omega) around the largest local maxima: ~1 ms per joint instead of ~150 ms for
dob_analysis.analyze_dob, so the step-size tree can afford it.  No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from flexbot_description.linearize import stability_report
from scipy import optimize

from .barrier import SERVO_DT, _zoh_plant, as_two_mass, plant_polynomials, sampled_pole_modulus
from .barrier import _positive as _pos

Q_BANDWIDTH_HZ = 20.0          # eq 4.11 / sec 4.4: wn = 40 pi (the servo's set_mode default)
W_LO, W_HI = 1e-2, 1e6         # grid [rad/s] (the sampled one stops at Nyquist)


def _three(g, name) -> np.ndarray:
    try:
        a = np.array(g, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be (Kp, Kv, Ki) numbers, got {g!r}') from exc
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be three finite gains (Kp, Kv, Ki), got {g!r}')
    return a


def ct_inverse_reason(gains):
    """None when C_t^-1 of eq 4.10 is stable and proper (limitation 1 of sec 4.3), else why.
    C_t = (Kv s + Ki)(s + Kp)/s^2: zeros -Kp and -Ki/Kv; Kv = 0 makes C_t^-1 improper."""
    kp, kv, ki = gains
    if not kv > 0:
        return f'C_t^-1 is improper with Kv_t = {kv:g} (limitation 1 needs Kv_t > 0)'
    if kp < 0 or ki < 0:
        return (f'C_t has a right-half-plane zero (Kp_t = {kp:g}, Ki_t = {ki:g}): C_t^-1 is '
                'unstable (limitation 1)')
    return None


def cue_denominator(c_gains, ct_gains, omega_n) -> np.ndarray:
    """Nt Dq + Nq (Nc - Nt): C_ue* of eq 4.3 is Nc Nt Dq / (s^2 (that)) for C = Nc/s^2,
    C_t = Nt/s^2, Q = Nq/Dq; the servo refuses a C_t for which it is not Hurwitz."""
    kp, kv, ki = c_gains
    kpt, kvt, kit = ct_gains
    nc = np.array([kv, kv * kp + ki, kp * ki])
    nt = np.array([kvt, kvt * kpt + kit, kpt * kit])
    dq = np.array([1.0, 2.0 * omega_n, omega_n * omega_n])
    return np.polyadd(np.polymul(nt, dq), omega_n * omega_n * (nc - nt))


@dataclass(frozen=True)
class DobMargin:
    """Eq 4.7 for one joint at one C_t: continuous and sampled norms, the frequency [Hz] of the
    governing (larger) one, and dm/d(Kp_t, Kv_t, Ki_t) of the governing one."""
    continuous: float
    sampled: float
    peak_hz: float
    gradient: np.ndarray

    @property
    def norm(self) -> float:
        return max(self.continuous, self.sampled)


@dataclass(frozen=True)
class DobBarrierResult:
    """Eq 3.13' for one joint: value B, the margin of eq 4.7 and dB/d(Kp_t, Kv_t, Ki_t)."""
    value: float
    margin: DobMargin
    gradient: np.ndarray


class _Joint:
    """C, Q and G of one joint: eq 4.7's H = -C Q / (1 - Q + C G) on the grids, continuous and
    sampled, and the checks that do not involve C_t."""

    def __init__(self, tm, c_gains, f_q, dt, points, delay):
        self.tm = as_two_mass(tm)
        self.c = _three(c_gains, 'C')
        if np.any(self.c <= 0):
            raise ValueError(f'the fixed controller C (eq 4.9) needs Kp, Kv, Ki > 0 (sec 4.4), '
                             f'got {self.c.tolist()}')
        self.dt, self.d = dt, delay
        self.wn = 2.0 * np.pi * f_q
        self.beta, self.alpha = plant_polynomials(self.tm)
        ad, bd = _zoh_plant(self.tm, dt)
        self.ad, self.bd = ad, bd[:, 0]
        self.wc = np.geomspace(W_LO, W_HI, points)
        self.wd = np.geomspace(W_LO, np.pi / dt, points)
        self.hc = self.h_cont(self.wc)
        self.hd = self.h_samp(self.wd)

    # ---- blocks at s = j w (continuous) and z = exp(j w dt) (sampled)
    def g_s(self, s):
        return np.polyval(self.beta, s) / np.polyval(self.alpha, s)

    @staticmethod
    def pid_s(g, s):
        kp, kv, ki = g
        return (kv * s * s + (kv * kp + ki) * s + kp * ki) / (s * s)

    def q_s(self, s):
        w = self.wn
        return w * w / (s * s + 2.0 * w * s + w * w)

    def pd_z(self, z):
        z = np.atleast_1d(z)
        m = z[:, None, None] * np.eye(4) - self.ad
        x = np.linalg.solve(m, np.broadcast_to(self.bd[:, None], (z.size, 4, 1)))[:, :, 0]
        return x[:, 0] * z ** (-self.d)

    def pid_z(self, g, z):
        kp, kv, ki = g
        return (kv * (z - 1.0) / (self.dt * z) + (kv * kp + ki)
                + kp * ki * 0.5 * self.dt * (z + 1.0) / (z - 1.0))

    def z_of(self, w):
        return np.exp(1j * np.asarray(w, dtype=float) * self.dt)

    def s_of_z(self, z):
        return 2.0 / self.dt * (z - 1.0) / (z + 1.0)

    def h_cont(self, w):
        s = 1j * np.asarray(w, dtype=float)
        c, q = self.pid_s(self.c, s), self.q_s(s)
        return -c * q / (1.0 - q + c * self.g_s(s))

    def h_samp(self, w):
        z = self.z_of(w)
        c, q = self.pid_z(self.c, z), self.q_s(self.s_of_z(z))
        return -c * q / (1.0 - q + c * self.pd_z(z))

    def s_cont(self, w):          # eq 4.6's Q / (1 + G C)
        s = 1j * np.asarray(w, dtype=float)
        return self.q_s(s) / (1.0 + self.pid_s(self.c, s) * self.g_s(s))

    def s_samp(self, w):
        z = self.z_of(w)
        return self.q_s(self.s_of_z(z)) / (1.0 + self.pid_z(self.c, z) * self.pd_z(z))

    # ---- d C_t / d(Kp, Kv, Ki)
    @staticmethod
    def dpid_s(g, s):
        kp, kv, ki = g
        return np.array([(kv * s + ki) / (s * s), (s * s + kp * s) / (s * s), (s + kp) / (s * s)])

    def dpid_z(self, g, z):
        kp, kv, ki = g
        integ = 0.5 * self.dt * (z + 1.0) / (z - 1.0)
        return np.array([kv + ki * integ, (z - 1.0) / (self.dt * z) + kp, 1.0 + kp * integ])


def _sup(fn, w, vals, refine=3):
    """(sup |fn|, omega*) from grid values ``vals`` = |fn(w)|, with the largest ``refine`` local
    maxima (those within 20 % of the largest) refined by a bounded scalar search in log
    omega (the grid's spacing is 1.3 % in omega, so a peak 20 % below cannot overtake)."""
    k_all = np.flatnonzero(np.r_[vals[0] >= vals[1], (vals[1:-1] >= vals[:-2])
                                 & (vals[1:-1] >= vals[2:]), vals[-1] >= vals[-2]])
    k_all = k_all[np.argsort(-vals[k_all])][:refine]
    k_all = k_all[vals[k_all] >= 0.8 * vals[k_all[0]]]   # a grid peak 20 % lower stays lower
    best, w_best = float(vals[k_all[0]]), float(w[k_all[0]])
    for k in k_all:
        lo, hi = np.log(w[max(k - 1, 0)]), np.log(w[min(k + 1, w.size - 1)])
        if hi <= lo:
            continue
        res = optimize.minimize_scalar(lambda u: -float(np.abs(fn(np.exp([u])))[0]),
                                       bounds=(lo, hi), method='bounded',
                                       options={'xatol': 1e-10})
        if -res.fun > best:
            best, w_best = float(-res.fun), float(np.exp(res.x))
    return best, w_best


class DobBarrier:
    """Eq 3.13' summed over the tuned joints, with the interface of
    :class:`flexbot_tuning.barrier.Barrier` that the seeker and the step-size tree use:
    ``value(x)``, ``gradient(x)``, ``continuous_ok(x)``, ``sampled_ok(x)``, ``results(x)``.

    ``models``: the controller's (nominal or identified) two-mass joints; ``c_gains``: the fixed
    C per joint, flat [Kp_1, Kv_1, Ki_1, ...] (the run's x_1); ``gamma`` per joint (scalar
    broadcast); ``q_bandwidth_hz``: f_Q of eq 4.11 (wn = 2 pi f_Q); ``dt``, ``delay_samples``:
    the sampled loop (the servo's 0.5 ms, no extra delay in lockstep); ``guarantee``: eq 4.7
    as barrier and domain (True) or the servo's admission only, B = 0 (False; module
    docstring).  ValueError when C does not stabilise a joint or eq 4.6 fails (the framework
    does not apply)."""

    def __init__(self, models: Sequence, c_gains, gamma=1.0, dt: float = SERVO_DT,
                 q_bandwidth_hz: float = Q_BANDWIDTH_HZ, points: int = 1500,
                 delay_samples: int = 0, guarantee: bool = True):
        self.guarantee = bool(guarantee)
        self.dt = _pos(dt, 'dt')
        f_q = _pos(q_bandwidth_hz, 'q_bandwidth_hz')
        if f_q > 0.25 / self.dt:
            raise ValueError(f'q_bandwidth_hz must be at most a quarter of the sample rate '
                             f'({0.25 / self.dt:g} Hz), got {f_q:g}')
        if int(points) != points or points < 50:
            raise ValueError(f'points must be an integer >= 50, got {points!r}')
        if isinstance(delay_samples, bool) or int(delay_samples) != delay_samples \
                or delay_samples < 0:
            raise ValueError(f'delay_samples must be an integer >= 0, got {delay_samples!r}')
        models = list(models)
        if not models:
            raise ValueError('DobBarrier needs at least one joint model')
        c = np.asarray(c_gains, dtype=float).ravel()
        if c.size != 3 * len(models):
            raise ValueError(f'c_gains: expected {3 * len(models)} gains (Kp, Kv, Ki per joint), '
                             f'got {c.size}')
        self.q_bandwidth_hz = f_q
        self.joints = [_Joint(m, c[3 * j:3 * j + 3], f_q, self.dt, int(points),
                              int(delay_samples)) for j, m in enumerate(models)]
        self.c_gains = c.copy()
        J = len(models)
        self.gamma = np.broadcast_to(np.asarray(gamma, float), (J,)).copy()
        if not np.all(np.isfinite(self.gamma)) or np.any(self.gamma <= 0):
            raise ValueError(f'gamma must be finite and > 0 per joint, got {self.gamma}')
        self.eq_4_6 = []
        for j, jt in enumerate(self.joints):
            cont_ok = bool(np.all(np.roots(np.polyadd(np.polymul(jt.alpha, [1.0, 0.0, 0.0]),
                                                      np.polymul(jt.beta, [jt.c[1],
                                                                 jt.c[1] * jt.c[0] + jt.c[2],
                                                                 jt.c[0] * jt.c[2]]))).real < 0))
            if jt.d == 0:
                samp_ok = sampled_pole_modulus(jt.tm, jt.c, self.dt) < 1.0
            else:
                samp_ok = stability_report(jt.tm, *jt.c, dt=self.dt, delay_samples=jt.d,
                                           velocity='difference')[0]
            if not (cont_ok and samp_ok):
                raise ValueError(f'joint {j}: C = {jt.c.tolist()} does not stabilise the nominal '
                                 f'joint ({"sampled" if cont_ok else "continuous"} loop): the DOB '
                                 'framework needs a stabilising C (sec 4.3)')
            n_c, w_c = _sup(jt.s_cont, jt.wc, np.abs(jt.s_cont(jt.wc)))
            n_d, w_d = _sup(jt.s_samp, jt.wd, np.abs(jt.s_samp(jt.wd)))
            self.eq_4_6.append((n_c, n_d))
            if not (n_c < 1.0 and n_d < 1.0):
                raise ValueError(f'joint {j}: eq 4.6 ||Q/(1+GC)||_inf = {n_c:.4g} continuous, '
                                 f'{n_d:.4g} sampled (must be < 1) with C = {jt.c.tolist()} and '
                                 f'Q of {f_q:g} Hz: the DOB framework does not apply')
        self._key = None
        self._cache = None

    # ---- eq 4.7
    def margin(self, j: int, ct) -> DobMargin:
        """Eq 4.7 for joint ``j`` (index) at C_t = ``ct`` (Kp_t, Kv_t, Ki_t), C_t^-1 assumed
        stable (see :func:`ct_inverse_reason`)."""
        jt = self.joints[j]
        ct = _three(ct, 'C_t')

        def t_c(w):
            return jt.h_cont(w) / jt.pid_s(ct, 1j * np.asarray(w, dtype=float))

        def t_d(w):
            return jt.h_samp(w) / jt.pid_z(ct, jt.z_of(w))

        with np.errstate(divide='ignore', invalid='ignore'):
            vc = np.abs(jt.hc / jt.pid_s(ct, 1j * jt.wc))
            vd = np.abs(jt.hd / jt.pid_z(ct, jt.z_of(jt.wd)))
        vc, vd = np.nan_to_num(vc, nan=np.inf), np.nan_to_num(vd, nan=np.inf)
        n_c, w_c = _sup(t_c, jt.wc, vc)
        n_d, w_d = _sup(t_d, jt.wd, vd)
        if n_d >= n_c:
            z = jt.z_of(w_d)
            rel = jt.dpid_z(ct, z) / jt.pid_z(ct, z)
            m, w = n_d, w_d
        else:
            s = 1j * w_c
            rel = jt.dpid_s(ct, s) / jt.pid_s(ct, s)
            m, w = n_c, w_c
        grad = -m * np.real(np.asarray(rel, dtype=complex).ravel())
        return DobMargin(float(n_c), float(n_d), float(w / (2 * np.pi)), grad)

    def _split(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float).ravel()
        if x.size != 3 * len(self.joints):
            raise ValueError(f'expected {3 * len(self.joints)} gains (Kp, Kv, Ki per joint), '
                             f'got {x.size}')
        return x.reshape(-1, 3)

    def results(self, x) -> list:
        """Eq 3.13' per joint at x (the last x cached); value +inf and gradient nan outside the
        domain (C_t^-1 unstable, or m >= 1)."""
        g = self._split(x)
        key = g.tobytes()
        if key != self._key:
            out = []
            for j, (gj, gam) in enumerate(zip(g, self.gamma)):
                if not np.all(np.isfinite(gj)) or ct_inverse_reason(gj):
                    nan = np.full(3, np.nan)
                    out.append(DobBarrierResult(np.inf, DobMargin(np.inf, np.inf, np.nan, nan),
                                                nan))
                    continue
                m = self.margin(j, gj)
                if not self.guarantee:
                    out.append(DobBarrierResult(0.0, m, np.zeros(3)))
                    continue
                if not m.norm < 1.0:
                    out.append(DobBarrierResult(np.inf, m, np.full(3, np.nan)))
                    continue
                r = 1.0 - m.norm
                out.append(DobBarrierResult(float(gam / r ** 2), m,
                                            2.0 * gam / r ** 3 * m.gradient))
            self._key, self._cache = key, out
        return list(self._cache)

    def value(self, x) -> float:
        """Sum of eq 3.13' over the joints (+inf outside the domain)."""
        return float(sum(r.value for r in self.results(x)))

    def gradient(self, x) -> np.ndarray:
        return np.concatenate([r.gradient for r in self.results(x)])

    def margins(self, x) -> list:
        """Eq 4.7's m per joint at x (inf where C_t^-1 is unstable)."""
        return [r.margin.norm for r in self.results(x)]

    def continuous_ok(self, x) -> tuple[bool, str]:
        """Check [3] of the step-size tree in the DOB: C_t^-1 stable and eq 4.7 on the
        continuous blocks (m_c < 1)."""
        try:
            g = self._split(x)
            for j, (gj, r) in enumerate(zip(g, self.results(x))):
                why = ct_inverse_reason(gj) if np.all(np.isfinite(gj)) else 'non-finite gain'
                if why:
                    return False, f'joint {j}: {why}'
                if self.guarantee and not r.margin.continuous < 1.0:
                    return False, (f'joint {j}: eq 4.7 ||C_t^-1 C Q/(1-Q+CG)||_inf = '
                                   f'{r.margin.continuous:.4g} >= 1 (continuous)')
        except ValueError as exc:
            return False, str(exc)
        return True, ('eq 4.7 holds (continuous)' if self.guarantee else 'C_t^-1 stable')

    def sampled_ok(self, x) -> tuple[bool, str]:
        """Check [4] in the DOB: eq 4.7 on the sampled blocks (m_d < 1) and the servo's own
        refusal rule (C_t^-1 stable and proper, C_ue* of eq 4.3 stable)."""
        try:
            g = self._split(x)
            for j, (gj, r, jt) in enumerate(zip(g, self.results(x), self.joints)):
                why = ct_inverse_reason(gj) if np.all(np.isfinite(gj)) else 'non-finite gain'
                if why:
                    return False, f'joint {j}: {why}'
                if self.guarantee and not r.margin.sampled < 1.0:
                    return False, (f'joint {j}: eq 4.7 ||C_t^-1 C Q/(1-Q+CG)||_inf = '
                                   f'{r.margin.sampled:.4g} >= 1 (sampled)')
                roots = np.roots(cue_denominator(jt.c, gj, jt.wn))
                if roots.size and np.max(roots.real) >= 0:
                    return False, (f'joint {j}: C_ue* of eq 4.3 has a pole at '
                                   f'{roots[np.argmax(roots.real)]:.4g} (the servo refuses it)')
        except ValueError as exc:
            return False, str(exc)
        return True, ('eq 4.7 holds (sampled), C_ue* stable' if self.guarantee else
                      'C_t^-1 stable, C_ue* stable')

    def choose_gamma(self, x1, costs, ratio: float = 0.1) -> np.ndarray:
        """gamma per joint such that B_j(x_1) = ``ratio`` * J_j(x_1) (sec 3.7: "an order of
        magnitude less"); ``costs`` the joints' shares of J(x_1).  ValueError when x_1 is
        outside the domain.  Without the guarantee B = 0 whatever gamma: returns ones."""
        ratio = _pos(ratio, 'ratio')
        costs = np.broadcast_to(np.asarray(costs, float), (len(self.joints),))
        out = []
        for j, (gj, cj) in enumerate(zip(self._split(x1), costs)):
            why = ct_inverse_reason(gj)
            if why:
                raise ValueError(f'joint {j}: {why}')
            if not self.guarantee:
                out.append(1.0)
                continue
            m = self.margin(j, gj).norm
            if not m < 1.0:
                raise ValueError(f'joint {j}: eq 4.7 fails at the initial C_t (m = {m:.4g})')
            out.append(ratio * _pos(cj, 'cost') * (1.0 - m) ** 2)
        return np.array(out)
