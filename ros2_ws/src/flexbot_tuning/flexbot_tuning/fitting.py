"""Model fits to a measured open-loop FRF u -> dtheta_m (continuous time: see
frf.sampled_to_continuous and closed_loop.open_loop for how the record becomes one).

* :func:`fit_two_mass`: the two-mass model of eq 2.7 for J1-J3,
      dtheta_m/u = (J_l s^2 + d_j s + k_j) / (J_m J_l s^3 + J_d s^2 + J_k s + k_j d_m),
  J_d, J_k of eqs 2.5-2.6, returning the physical parameters (J_m, J_l, k_j, d_j, d_m; the gear
  ratio N is known from the nominal model) and the reduced inertia J_m + J_l / N^2 (eq 3.17).
  Default band 1-40 Hz: it holds the antiresonance/resonance pairs of J1-J3 (about 10 Hz,
  Figs 2.9-2.11; 9-19 Hz in the nominal model) with a decade of the inertia line below them and
  stays under the wrist's reducer modes (above ~27 Hz in the nominal model, Figs 3.6-3.8), which
  J1-J3 see only through the coupling eq 2.7 leaves out.
* :func:`fit_damped_inertia`: the first-order damped inertia 1/(J s + D) of eq 3.17 for J4-J6,
  with the frequency up to which the measurement stays within a stated magnitude/phase
  threshold of it (sec 3.6: "accurate up to about 10 Hz").
* :func:`fit_rational`: a rational transfer function of given order (default fifth order,
  numerator of order four, fitted up to 20 Hz as the DOB's nominal plant of sec 4.4), returned as
  a continuous python-control TransferFunction.
* :func:`modes`: natural frequency [Hz] and damping ratio of the complex zero and pole pairs of a
  fitted transfer function (the antiresonances and resonances).

Weighting (all fits): the residual of a point is log(H_model / H) = ln|H_model/H| + j (phase
difference), the magnitude error in nepers and the phase error in radians (1 Np = 8.69 dB,
1 rad = 57.3 deg) with equal weight at every measured frequency; a measurement spaced
logarithmically thus weights every decade alike, and a 1 % error counts the same on the large
inertia line as in the antiresonance notch.  ``weights`` multiply the residuals, e.g.
|H| / std from the estimators of flexbot_tuning.frf (the inverse relative standard error: the
maximum-likelihood weighting for this residual).  The damped inertia uses the linear form
H (J s + D) - 1 (the relative error to first order), which makes it a linear least-squares
problem.  The residual is reported as RMS and max of the magnitude error [dB] and the phase
error [deg] over the fit band.

Hand-written parts, because no library here does them: the two-mass and rational fits start from
the Sanathanan-Koerner iteration (linearised weighted least squares, numpy.linalg.lstsq) and end
with scipy.optimize.least_squares on the log residual; scipy and python-control have no
frequency-domain transfer-function fit.

No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np
from scipy import optimize

__all__ = ['TwoMassFit', 'DampedInertiaFit', 'RationalFit', 'two_mass_frf',
           'two_mass_transmissibility', 'fit_two_mass', 'T_MIN_POINTS',
           'fit_damped_inertia', 'fit_rational', 'modes', 'TWO_MASS_BAND', 'DAMPED_INERTIA_BAND',
           'RATIONAL_BAND']

TWO_MASS_BAND = (1.0, 40.0)
# The fewest points of a transmissibility T that fit_two_mass fits together with H.  T adds one
# parameter, N_e: J_l, k_j, d_j and D_l are shared with u -> dtheta_m, which fixes them (the
# antiresonance w_a = sqrt(k_j / J_l) at its notch); below w_a, T = N_e^-1 / (1 - (w / w_a)^2),
# so one complex point (two real residuals) would determine N_e.  Four (eight residuals for one
# parameter) keep a single bad point from setting it alone.
T_MIN_POINTS = 4
DAMPED_INERTIA_BAND = (1.0, 8.0)
RATIONAL_BAND = (1.0, 20.0)


# ------------------------------------------------------------------------------------ helpers
def _data(f, H, band, weights, min_points):
    f = np.asarray(f, dtype=float)
    H = np.asarray(H, dtype=complex)
    if f.ndim != 1 or H.shape != f.shape:
        raise ValueError(f'f and H must be 1-D of the same length, got shapes {f.shape} and '
                         f'{H.shape}')
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError('f must be finite and > 0 [Hz]')
    if not np.all(np.isfinite(H)) or np.any(H == 0):
        raise ValueError('H must be finite and non-zero')
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'band must be (f_lo, f_hi) in Hz, got {band!r}') from exc
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
        raise ValueError(f'band must satisfy 0 <= f_lo < f_hi, got {band!r}')
    if weights is None:
        w = np.ones(f.size)
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != f.shape or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError('weights must be finite, >= 0 and one per frequency')
    m = (f >= lo) & (f <= hi) & (w > 0)
    if np.count_nonzero(m) < min_points:
        raise ValueError(f'only {np.count_nonzero(m)} points in the band {lo:g}-{hi:g} Hz; the '
                         f'fit needs at least {min_points}')
    return f[m], H[m], w[m], (lo, hi)


def _errors(H_model, H):
    r = H_model / H
    db = 20.0 * np.log10(np.abs(r))
    deg = np.degrees(np.angle(r))
    return {'rms_db': float(np.sqrt(np.mean(db ** 2))), 'max_db': float(np.max(np.abs(db))),
            'rms_deg': float(np.sqrt(np.mean(deg ** 2))), 'max_deg': float(np.max(np.abs(deg)))}


def _log_residual(H_model, H, w):
    r = np.log(H_model / H) * w
    return np.concatenate([r.real, r.imag])


def modes(tf: control.TransferFunction) -> dict:
    """Complex zero and pole pairs of ``tf``: {'zeros': [(f_n [Hz], zeta), ...], 'poles': ...},
    each sorted by frequency (upper-half-plane member of each pair; f_n = |p| / 2 pi,
    zeta = -Re p / |p|).  The zeros of a u -> dtheta_m fit are its antiresonances, the poles its
    resonances."""
    out = {}
    for name, roots in (('zeros', tf.zeros()), ('poles', tf.poles())):
        r = np.asarray(roots, dtype=complex)
        r = r[r.imag > 1e-9 * np.abs(r)]
        pairs = sorted((float(np.abs(p) / (2 * np.pi)), float(-p.real / np.abs(p))) for p in r)
        out[name] = pairs
    return out


# --------------------------------------------------------------------------- two-mass (eq 2.7)
def two_mass_frf(f, Jm, Jl, N, kj, dj, dm, Dl=0.0, Ne=None) -> np.ndarray:
    """Eq 2.7 at s = j 2 pi f [Hz]: (J_l s^2 + d_j s + k_j) / (J_m J_l s^3 + J_d s^2 + J_k s +
    k_j d_m), J_d = J_m d_j + J_l (d_j / N^2 + d_m) (2.5), J_k = J_m k_j + J_l k_j / N^2 + d_j d_m
    (2.6).  Vectorised over f.

    With ``Dl`` > 0 or ``Ne`` given: the linearisation of eqs 2.9-2.10 that eq 2.7 leaves out,
        dtheta_m/u = 1 / (J_m s + d_m + (1/N)(1/N_e) Z (J_l s + D_l) / (J_l s + D_l + Z)),
    Z = d_j + k_j / s: D_l the load side's viscous friction to ground (eq 2.9, plus the
    describing function of its Coulomb friction), N_e the load side's effective ratio at the
    posture: the reducer's transmission error q~ = A sin(h theta + phi) of eq 2.1 makes the
    deflection theta/N - q - q~ change by (1/N - A h cos(h theta + phi)) = 1/N_e per motor
    radian, while eq 2.10 feeds the reducer torque back to the motor with 1/N.  The motor side
    alone sees only the product k_j / (N N_e); the load side's transmissibility
    (:func:`two_mass_transmissibility`) separates them.  Dl = 0 and Ne = N give eq 2.7 exactly."""
    s = 2j * np.pi * np.asarray(f, dtype=float)
    if Dl == 0.0 and (Ne is None or Ne == N):
        jd = Jm * dj + Jl * (dj / N ** 2 + dm)
        jk = Jm * kj + Jl * kj / N ** 2 + dj * dm
        return (Jl * s ** 2 + dj * s + kj) / (((Jm * Jl * s + jd) * s + jk) * s + kj * dm)
    Ne = N if Ne is None else Ne
    Z = dj + kj / s
    return 1.0 / (Jm * s + dm + Z * (Jl * s + Dl) / ((Jl * s + Dl + Z) * (N * Ne)))


def two_mass_transmissibility(f, Jl, kj, dj, Dl, Ne) -> np.ndarray:
    """theta_l / theta_m of the model of :func:`two_mass_frf` at f [Hz]: the load side's
    equation of eq 2.9 linearised, (d_j s + k_j) / (N_e (J_l s^2 + (d_j + D_l) s + k_j)); with
    D_l = 0 and N_e = N the ratio of eq 2.4 to eq 2.3."""
    s = 2j * np.pi * np.asarray(f, dtype=float)
    return (dj * s + kj) / (Ne * ((Jl * s + dj + Dl) * s + kj))


@dataclass
class TwoMassFit:
    """Physical parameters of eq 2.7 fitted to u -> dtheta_m: J_m, J_l [kg m^2], N, k_j
    [N m/rad], d_j [N m s/rad] (load side), d_m [N m s/rad] (motor side); ``reduced_inertia``
    J_m + J_l / N^2; ``f_antiresonance`` sqrt(k_j/J_l)/2pi and ``f_resonance``
    sqrt(k_j (1/J_l + 1/(N^2 J_m)))/2pi [Hz] (undamped, eq 2.7 with the nominal N); the band
    [Hz], the residual (rms/max dB and deg over the band, u -> dtheta_m), the number of points
    and the optimiser's message.  ``Dl`` the load-side damping to ground and ``Ne`` the load
    side's effective ratio (:func:`two_mass_frf`; 0 and N for plain eq 2.7);
    ``f_resonance_local`` the undamped resonance of the joint as measured at the posture,
    sqrt(k_j (1/J_l + 1/(N N_e J_m)))/2pi; ``sources`` 'motor' or 'motor+load'; ``load_note``
    the caller's account of it (identification.fit_response: the points of T used, or why the
    load side was not)."""
    Jm: float
    Jl: float
    N: float
    kj: float
    dj: float
    dm: float
    band: tuple
    rms_db: float
    max_db: float
    rms_deg: float
    max_deg: float
    n_points: int
    message: str = ''
    Dl: float = 0.0
    Ne: float | None = None
    sources: str = 'motor'
    load_note: str = ''          # which data the fit used and why (fit_response)

    def __post_init__(self):
        if self.Ne is None:
            self.Ne = self.N

    @property
    def reduced_inertia(self) -> float:
        return self.Jm + self.Jl / self.N ** 2

    @property
    def f_antiresonance(self) -> float:
        return float(np.sqrt(self.kj / self.Jl) / (2 * np.pi))

    @property
    def f_resonance(self) -> float:
        return float(np.sqrt(self.kj * (1 / self.Jl + 1 / (self.N ** 2 * self.Jm))) /
                     (2 * np.pi))

    @property
    def f_resonance_local(self) -> float:
        return float(np.sqrt(self.kj * (1 / self.Jl + 1 / (self.N * self.Ne * self.Jm))) /
                     (2 * np.pi))

    def frf(self, f) -> np.ndarray:
        """The fitted model's u -> dtheta_m (with D_l and N_e when fitted)."""
        return two_mass_frf(f, self.Jm, self.Jl, self.N, self.kj, self.dj, self.dm, self.Dl,
                            self.Ne)

    def frf_eq_2_7(self, f) -> np.ndarray:
        """Eq 2.7 of the fitted physical parameters (nominal N, no D_l): what the truth's eq 2.7
        is compared with."""
        return two_mass_frf(f, self.Jm, self.Jl, self.N, self.kj, self.dj, self.dm)

    def transmissibility(self, f) -> np.ndarray:
        return two_mass_transmissibility(f, self.Jl, self.kj, self.dj, self.Dl, self.Ne)

    def tf(self) -> control.TransferFunction:
        """Eq 2.7 as a python-control transfer function."""
        Jm, Jl, N, kj, dj, dm = self.Jm, self.Jl, self.N, self.kj, self.dj, self.dm
        jd = Jm * dj + Jl * (dj / N ** 2 + dm)
        jk = Jm * kj + Jl * kj / N ** 2 + dj * dm
        return control.tf([Jl, dj, kj], [Jm * Jl, jd, jk, kj * dm])

    def two_mass(self):
        """The fit as flexbot_description.linearize.TwoMass (for its transfer functions and
        closed-loop checks)."""
        from flexbot_description.linearize import TwoMass
        return TwoMass(self.Jm, self.Jl, self.N, self.kj, self.dj, self.dm)


def _sk_fit(s, H, w, n_num, n_den, iterations):
    """Sanathanan-Koerner: repeated linear least squares of N(s) - H D(s) = 0 with D monic of
    degree n_den, each pass weighted by w / |H D_prev(s)| (so the equation error approximates the
    relative error of the model).  s is already scaled to order 1.  Returns (num, den) highest
    power first."""
    wk = w / np.abs(H)
    den = None
    for _ in range(iterations):
        cols = [-H * s ** k for k in range(n_den - 1, -1, -1)] + \
               [s ** k for k in range(n_num, -1, -1)]
        A = np.stack(cols, axis=1) * wk[:, None]
        b = H * s ** n_den * wk
        x, *_ = np.linalg.lstsq(np.vstack([A.real, A.imag]), np.concatenate([b.real, b.imag]),
                                rcond=None)
        new_den = np.concatenate([[1.0], x[:n_den]])
        num = x[n_den:]
        if den is not None and np.allclose(new_den, den, rtol=1e-12, atol=1e-14):
            den = new_den
            break
        den = new_den
        wk = w / np.abs(H * np.polyval(den, s))
    return num, den


def _initial_two_mass(f, H, N, w):
    """Physical starting values from a linear eq 2.7-structured fit, num and den normalised so
    that num = s^2 + b1 s + b0 (b1 = d_j/J_l, b0 = k_j/J_l) and den = a3 s^3 + ... with
    a3 = J_m, a2 = J_m b1 + d_j/N^2 + d_m, a1 = J_m b0 + k_j/N^2 + b1 d_m, a0 = d_m b0."""
    w0 = 2 * np.pi * np.sqrt(f.min() * f.max())
    s = 2j * np.pi * f / w0
    num, den = _sk_fit(s, H, w, 2, 3, 30)
    # back to unscaled s: coefficient of s^k divided by w0^k
    num = num / w0 ** np.arange(2, -1, -1)
    den = den / w0 ** np.arange(3, -1, -1)
    num, den = num / num[0], den / num[0]
    b1, b0 = num[1], num[2]
    a3, a2, a1, a0 = den
    Jm = a3
    dm = a0 / b0
    Jl = N ** 2 * (a1 - Jm * b0 - b1 * dm) / b0
    kj, dj = b0 * Jl, b1 * Jl
    x = np.array([Jm, Jl, kj, dj, dm])
    if not np.all(np.isfinite(x)) or Jm <= 0 or Jl <= 0 or kj <= 0:
        # the free fit broke the physical structure (noise, a mode outside eq 2.7): start from
        # the inertia line instead: J from the lowest points, J_m from the highest, and the
        # antiresonance at the magnitude minimum
        wv = 2 * np.pi * f
        k = max(1, f.size // 10)
        J = np.median(1 / (np.abs(H[:k]) * wv[:k]))
        Jm = min(np.median(1 / (np.abs(H[-k:]) * wv[-k:])), 0.9 * J)
        Jl = N ** 2 * (J - Jm)
        wa = wv[np.argmin(np.abs(H) * wv)]
        kj = Jl * wa ** 2
        x = np.array([Jm, Jl, kj, 0.05 * 2 * np.sqrt(kj * Jl), 0.01 * J * wv[0]])
    return np.maximum(x, 1e-12 * np.abs(x).max())


def fit_two_mass(f, H, N: float, band=TWO_MASS_BAND, weights=None, x0=None,
                 load_damping: bool = False, T=None, T_weights=None) -> TwoMassFit:
    """Fit eq 2.7 to the open-loop u -> dtheta_m response H at f [Hz] within ``band`` [Hz].

    N: the gear ratio (known, from the nominal model).  The five parameters (J_m, J_l, k_j,
    d_j, d_m) are fitted in logarithmic form (positive by construction) by
    scipy.optimize.least_squares on the log residual (module docstring), started from ``x0``
    (a sequence of the five, e.g. the nominal model's) or from a linear Sanathanan-Koerner fit
    of the eq 2.7 structure mapped to physical values.  Returns a :class:`TwoMassFit`.

    ``load_damping``: also fit D_l, the load side's damping to ground (eq 2.9: its viscous and
    Coulomb friction, which eq 2.7 leaves out; :func:`two_mass_frf`).  ``T``: the measured
    transmissibility theta_l / theta_m at the same f (the load side measured: ground truth or
    the IMU), fitted together with H (its log residual weighted by ``T_weights``, default
    ``weights``); then the load side's effective ratio N_e is fitted too (eq 2.1's
    transmission error, :func:`two_mass_frf`), which the motor side alone cannot tell from k_j
    (it sees k_j / (N N_e)).  Without T, N_e = N."""
    try:
        N = float(N)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'N must be a number, got {N!r}') from exc
    if not np.isfinite(N) or N <= 0:
        raise ValueError(f'N must be finite and > 0, got {N!r}')
    f_in = np.asarray(f, dtype=float)
    if T is not None:
        T = np.asarray(T, dtype=complex)
        if T.shape != f_in.shape:
            raise ValueError(f'T must have one value per frequency, got shape {T.shape}')
        tw = weights if T_weights is None else T_weights
        tw = np.ones(f_in.size) if tw is None else np.asarray(tw, dtype=float)
        if tw.shape != f_in.shape or not np.all(np.isfinite(tw)) or np.any(tw < 0):
            raise ValueError('T_weights must be finite, >= 0 and one per frequency')
        tw = np.where(np.isfinite(T) & (T != 0), tw, 0.0)
        T = np.where(tw > 0, T, 1.0)
        fT, Tb, twb, _ = _data(f_in, T, band, tw, T_MIN_POINTS)
    f, H, w, band = _data(f, H, band, weights, 8)
    if x0 is None:
        p0 = _initial_two_mass(f, H, N, w)
    else:
        p0 = np.asarray(x0, dtype=float)
        if p0.shape != (5,) or not np.all(np.isfinite(p0)) or np.any(p0 <= 0):
            raise ValueError('x0 must be five positive numbers (Jm, Jl, kj, dj, dm)')
    n_extra = int(bool(load_damping)) + int(T is not None)
    if n_extra:
        extra = ([p0[3]] if load_damping else []) + ([N] if T is not None else [])
        p0 = np.concatenate([p0, extra])

    def unpack(q):
        p = p0 * np.exp(q)
        Dl = p[5] if load_damping else 0.0
        Ne = p[-1] if T is not None else N
        return p[:5], Dl, Ne

    def resid(q):
        (Jm, Jl, kj, dj, dm), Dl, Ne = unpack(q)
        r = _log_residual(two_mass_frf(f, Jm, Jl, N, kj, dj, dm, Dl, Ne), H, w)
        if T is None:
            return r
        return np.concatenate([r, _log_residual(
            two_mass_transmissibility(fT, Jl, kj, dj, Dl, Ne), Tb, twb)])

    sol = optimize.least_squares(resid, np.zeros(p0.size), method='trf', x_scale=1.0,
                                 bounds=(-40.0, 40.0), xtol=1e-14, ftol=1e-14, gtol=1e-14,
                                 max_nfev=2000)
    (Jm, Jl, kj, dj, dm), Dl, Ne = unpack(sol.x)
    err = _errors(two_mass_frf(f, Jm, Jl, N, kj, dj, dm, Dl, Ne), H)
    return TwoMassFit(float(Jm), float(Jl), N, float(kj), float(dj), float(dm), band,
                      n_points=int(f.size), message=str(sol.message), Dl=float(Dl),
                      Ne=float(Ne), sources='motor+load' if T is not None else 'motor', **err)


# -------------------------------------------------------------------- damped inertia (eq 3.17)
@dataclass
class DampedInertiaFit:
    """1/(J s + D) of eq 3.17 fitted to u -> dtheta_m: J [kg m^2] (= J_m + J_l/N^2), D
    [N m s/rad] (= d_m); the fit band and residual; ``valid_up_to_hz``: the highest measured
    frequency up to which every point from the band's lower edge on stays within
    ``threshold_db`` and ``threshold_deg`` of the model (NaN if the first does not);
    ``departs_at_hz``: the first point beyond it (NaN if none); ``valid_from_hz`` the lower
    edge the scan started from (the band's, or ``valid_from`` when given)."""
    J: float
    D: float
    band: tuple
    rms_db: float
    max_db: float
    rms_deg: float
    max_deg: float
    n_points: int
    threshold_db: float
    threshold_deg: float
    valid_up_to_hz: float
    departs_at_hz: float
    valid_from_hz: float = float('nan')

    def frf(self, f) -> np.ndarray:
        return 1.0 / (2j * np.pi * np.asarray(f, dtype=float) * self.J + self.D)

    def tf(self) -> control.TransferFunction:
        return control.tf([1.0], [self.J, self.D])


def fit_damped_inertia(f, H, band=DAMPED_INERTIA_BAND, threshold_db: float = 1.0,
                       threshold_deg: float = 10.0, weights=None,
                       valid_from=None) -> DampedInertiaFit:
    """Fit eq 3.17, 1/(J s + D), to u -> dtheta_m within ``band`` [Hz] (default 1-8 Hz, below
    the "about 10 Hz" of sec 3.6) by linear least squares on w (H (J s + D) - 1), real J and D;
    then find where the measurement departs from it by more than ``threshold_db`` [dB] in
    magnitude or ``threshold_deg`` [deg] in phase, over all of f from the band's lower edge up
    (defaults 1 dB and 10 deg), or from ``valid_from`` [Hz] when given (e.g. the first point
    whose excitation is clear of the joint's Coulomb friction: below it no linear model holds,
    identification.fit_response)."""
    for name, v in (('threshold_db', threshold_db), ('threshold_deg', threshold_deg)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f'{name} must be finite and > 0, got {v!r}')
    f_all = np.asarray(f, dtype=float)
    H_all = np.asarray(H, dtype=complex)
    fb, Hb, w, band = _data(f, H, band, weights, 2)
    s = 2j * np.pi * fb
    A = np.stack([Hb * s, Hb], axis=1) * w[:, None]
    b = w.astype(complex)
    (J, D), *_ = np.linalg.lstsq(np.vstack([A.real, A.imag]), np.concatenate([b.real, b.imag]),
                                 rcond=None)
    if not J > 0:
        raise ValueError(f'the fitted inertia J = {J:g} is not positive: the data in '
                         f'{band[0]:g}-{band[1]:g} Hz are not an inertia line')
    model = 1.0 / (s * J + D)
    err = _errors(model, Hb)
    order = np.argsort(f_all)
    fa, Ha = f_all[order], H_all[order]
    lo = band[0] if valid_from is None else max(band[0], float(valid_from))
    above = fa >= lo
    fa, Ha = fa[above], Ha[above]
    r = Ha * (2j * np.pi * fa * J + D)                  # measured / model
    bad = (np.abs(20 * np.log10(np.abs(r))) > threshold_db) | \
          (np.abs(np.degrees(np.angle(r))) > threshold_deg)
    if not np.any(bad):
        valid, departs = float(fa[-1]), float('nan')
    else:
        k = int(np.argmax(bad))
        valid = float(fa[k - 1]) if k > 0 else float('nan')
        departs = float(fa[k])
    return DampedInertiaFit(float(J), float(D), band, n_points=int(fb.size),
                            threshold_db=float(threshold_db),
                            threshold_deg=float(threshold_deg), valid_up_to_hz=valid,
                            departs_at_hz=departs, valid_from_hz=float(lo), **err)


# ---------------------------------------------------------------------- rational (sec 4.4)
@dataclass
class RationalFit:
    """A continuous rational model fitted to an FRF: ``tf`` (python-control, monic
    denominator), the band [Hz], the residual, ``stable`` (every pole in the open left half
    plane) and the resonances/antiresonances (:func:`modes`)."""
    tf: control.TransferFunction
    band: tuple
    rms_db: float
    max_db: float
    rms_deg: float
    max_deg: float
    n_points: int
    stable: bool
    modes: dict = field(default_factory=dict)


def _reflect(den):
    """The monic polynomial with every right-half-plane root mirrored to the left."""
    r = np.roots(den)
    r = np.where(r.real > 0, -r.real + 1j * r.imag, r)
    return np.real(np.poly(r))


def fit_rational(f, H, order: int = 5, num_order: int | None = None, band=RATIONAL_BAND,
                 weights=None, iterations: int = 50, stable: bool = True,
                 minimum_phase: bool = False) -> RationalFit:
    """Fit num(s)/den(s), den monic of degree ``order`` (default 5: the DOB's nominal plant of
    sec 4.4), num of degree ``num_order`` (default order - 1: relative degree one, as u ->
    dtheta_m), to H at f [Hz] within ``band`` (default 1-20 Hz).

    Frequencies are scaled by w0 = 2 pi sqrt(f_lo f_hi) for conditioning; a Sanathanan-Koerner
    iteration (right-half-plane poles mirrored after it, so the start is stable) is refined by
    scipy.optimize.least_squares on the log residual.  The refinement is unconstrained and can
    leave poles (e.g. from poorly excited low frequencies) in the right half plane: with
    ``stable`` (default) they are mirrored to the left (p -> -conj(p)); with
    ``minimum_phase`` right-half-plane zeros are mirrored too (the DOB of ch. 4 needs a stable,
    minimum-phase nominal plant).  Mirroring keeps |H| and changes the phase only, so
    the residual reported shows what it cost.  Returns a :class:`RationalFit`."""
    for name, v in (('order', order), ('num_order', num_order)):
        if v is None and name == 'num_order':
            continue
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f'{name} must be an integer >= 0, got {v!r}')
    if order < 1:
        raise ValueError(f'order must be >= 1, got {order}')
    n_num = order - 1 if num_order is None else int(num_order)
    if n_num > order:
        raise ValueError(f'num_order {n_num} above order {order}: an improper model')
    n_par = order + n_num + 1
    f, H, w, band = _data(f, H, band, weights, (n_par + 2) // 2 + 1)
    w0 = 2 * np.pi * np.sqrt(max(band[0], f.min()) * min(band[1], f.max()))
    s = 2j * np.pi * f / w0
    num, den = _sk_fit(s, H, w, n_num, order, iterations)
    den = _reflect(den)
    # the numerator for the mirrored denominator: one linear least-squares pass
    A = np.stack([s ** k for k in range(n_num, -1, -1)], axis=1) / \
        (np.polyval(den, s) * H)[:, None] * w[:, None]
    num, *_ = np.linalg.lstsq(np.vstack([A.real, A.imag]),
                              np.concatenate([w, np.zeros_like(w)]), rcond=None)

    def resid(x):
        return _log_residual(np.polyval(x[order:], s) /
                             np.polyval(np.concatenate([[1.0], x[:order]]), s), H, w)

    sol = optimize.least_squares(resid, np.concatenate([den[1:], num]), method='lm',
                                 xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200 * n_par)
    den_s = np.concatenate([[1.0], sol.x[:order]])
    num_s = sol.x[order:]
    if stable and np.any(np.roots(den_s).real > 0):
        den_s = _reflect(den_s)
    if minimum_phase and n_num > 0 and np.any(np.roots(num_s).real > 0):
        num_s = num_s[0] * _reflect(num_s / num_s[0])
    # unscale: a coefficient of s'^k = (s / w0)^k is divided by w0^k
    den_u = den_s / w0 ** np.arange(order, -1, -1)
    num_u = num_s / w0 ** np.arange(n_num, -1, -1)
    num_u, den_u = num_u / den_u[0], den_u / den_u[0]
    tf = control.tf(num_u, den_u)
    model = np.polyval(num_u, 2j * np.pi * f) / np.polyval(den_u, 2j * np.pi * f)
    err = _errors(model, H)
    stable = bool(np.all(np.roots(den_u).real < 0))
    return RationalFit(tf, band, n_points=int(f.size), stable=stable, modes=modes(tf), **err)
