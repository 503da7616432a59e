"""Why J4's position gain Kp cannot be bounded near 20-40 by any passive mechanics (issue 10).

Table 4.1's second row ("typical values", simulation) gives the plain PID of J4 as stable for
Kp 10-20; issue 10 asked the truth to make some Kp <= 40 unstable. This script shows, on the
linear sampled loop of J4 as the truth has it (two-mass joint at the `home` posture, the
drive's first-order current loop and transport delay of flexbot_sim.drive, the 2 kHz ZOH and
the servo's P-PI of flexbot_control.cascade on the backward-difference velocity), that:

1. today's limits are Kp ~1400, Kv ~0.40, Ki ~56 (the others at Table 3.1's initial gains),
   the same as flexbot_sim.drive.sampled_loop_poles gives;
2. a phase bound: the motor torque and the motor encoder are conjugate (collocated), so for
   any passive structure dtheta_m/u is positive real (phase in [-90, 90] deg); the loop can
   then only cross -180 deg where the controller's lag atan(Kp/w) + atan(Ki/(Kv w)) plus the
   drive's lag reach 90 deg, which at Kp 40 happens only below ~2 Hz (rigid body: stable for
   every Kp by Routh) or above ~290 Hz (where Kp adds ~1 deg);
3. a search over second modes (a serial chain motor-k_j-J_l1-k_2-J_l2 and a compliant
   housing) from 3 to 80 Hz over mass ratios and damping finds none unstable at Kp 40.

Non-collocated (non-passive) modes that do meet the numbers exist only as knife-edge cases with
a plant phase no mechanics between a motor and its own encoder can give (docs/j4_kp_limit.md).

Usage: python scripts/j4_kp_limit.py [--no-search]   (the search takes about a minute)
"""
import argparse
import itertools
import math
import sys

import control
import numpy as np

from flexbot_control.cascade import TABLE_3_1_INITIAL
from flexbot_description import linearize as lin
from flexbot_sim.drive import DriveParams, _zoh_with_delay
from flexbot_sim.truth import load_truth_params

DT = 5e-4
J = 3                                     # joint_4
P = load_truth_params()
DRV = DriveParams.of(P)
TM = lin.two_mass_parameters(P, J, 'home')
WC = 2 * math.pi * DRV.current_loop_bandwidth_hz[J]
TD = float(DRV.transport_delay[J])
KP0, KV0, KI0 = (float(TABLE_3_1_INITIAL[k][J]) for k in ('kp', 'kv', 'ki'))


def mechanics(tm, mode=None):
    """Continuous (A, B, C) from the current-loop command to the motor encoder angle.

    mode None: the truth's two-mass joint (eq 2.9-2.10 linearised). mode dict(kind, f, mu,
    zeta): 'chain' splits the load J_l into J_l1 = (1-mu) J_l and J_l2 = mu J_l joined by a
    spring of uncoupled frequency f; 'base' puts the stator on a housing J_b = J_l/mu on a
    spring of frequency f to ground, the torque acting between rotor and housing and the
    encoder reading the rotor relative to the housing."""
    Jm, Jl, N, kj, dj, dm = tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm
    kind = None if mode is None else mode['kind']
    M = {None: np.diag([Jm, Jl]),
         'chain': np.diag([Jm, (1 - (mode or {}).get('mu', 0)) * Jl, (mode or {}).get('mu', 1) * Jl]),
         'base': np.diag([Jm, Jl, Jl / (mode or {}).get('mu', 1)])}[kind]
    nd = M.shape[0]
    K = np.zeros((nd, nd))
    D = np.zeros((nd, nd))
    if kind == 'base':
        v = np.array([-1.0 / N, 1.0, -(1 - 1.0 / N)])      # reducer twist with a moving housing
        K += kj * np.outer(v, v)
        D += dj * np.outer(v, v)
        r = np.array([1.0, 0.0, -1.0])                     # rotor relative to housing
        D += dm * np.outer(r, r)
        Jb = M[2, 2]
        kb = (2 * math.pi * mode['f']) ** 2 * Jb
        K[2, 2] += kb
        D[2, 2] += 2 * mode['zeta'] * math.sqrt(kb * Jb)
        bf = cp = r
    else:
        v = np.zeros(nd)
        v[0], v[1] = 1.0 / N, -1.0
        K += kj * np.outer(v, v)
        D += dj * np.outer(v, v)
        D[0, 0] += dm
        if kind == 'chain':
            Jl2 = M[2, 2]
            k2 = (2 * math.pi * mode['f']) ** 2 * Jl2
            w = np.array([0.0, 1.0, -1.0])
            K += k2 * np.outer(w, w)
            D += 2 * mode['zeta'] * math.sqrt(k2 * Jl2) * np.outer(w, w)
        bf = np.zeros(nd)
        bf[0] = 1.0
        cp = bf
    n = 2 * nd + 1                                          # + the current loop's state
    Mi = np.linalg.inv(M)
    A = np.zeros((n, n))
    A[:nd, nd:2 * nd] = np.eye(nd)
    A[nd:2 * nd, :nd] = -Mi @ K
    A[nd:2 * nd, nd:2 * nd] = -Mi @ D
    A[nd:2 * nd, 2 * nd] = Mi @ bf
    A[2 * nd, 2 * nd] = -WC
    B = np.zeros((n, 1))
    B[2 * nd, 0] = WC
    C = np.zeros(n)
    C[:nd] = cp
    return A, B, C


def sampled_plant(A, B, C):
    """Torque command -> encoder, ZOH switching `TD` into the sample (the sim's drive)."""
    Phi, G0, G1 = _zoh_with_delay(A, B, DT, TD)
    n = A.shape[0]
    Ad = np.zeros((n + 1, n + 1))
    Ad[:n, :n] = Phi
    Ad[:n, n] = G1
    Bd = np.zeros((n + 1, 1))
    Bd[:n, 0] = G0
    Bd[n, 0] = 1.0
    Cd = np.zeros((1, n + 1))
    Cd[0, :n] = C
    return control.ss(Ad, Bd, Cd, 0, DT)


def servo_pid(kp, kv, ki):
    """The servo's P-PI (cascade.py) on the position error e: e_v = Kp e + (e - e_-1)/dt,
    u = Kv e_v + Ki * trapezoid(e_v); states [e_-1, I_-1, e_v,-1]."""
    a, b = kp + 1 / DT, -1 / DT
    h = 0.5 * DT
    Ac = np.array([[0, 0, 0], [h * b, 1, h], [b, 0, 0]], float)
    Bc = np.array([[1.0], [h * a], [a]])
    Cc = np.array([[kv * b + ki * h * b, ki, ki * h]])
    Dc = np.array([[kv * a + ki * h * a]])
    return control.ss(Ac, Bc, Cc, Dc, DT)


def spectral_radius(plant, kp, kv, ki):
    loop = control.feedback(plant, servo_pid(kp, kv, ki))
    ev = np.linalg.eigvals(loop.A)
    k = int(np.argmax(np.abs(ev)))
    return float(abs(ev[k])), float(abs(np.angle(ev[k])) / (2 * math.pi * DT))


def first_unstable(plant, which, lo, hi):
    """Bisection (geometric) of the gain `which` between a stable lo and an unstable hi."""
    def rad(g):
        gains = {'kp': KP0, 'kv': KV0, 'ki': KI0}
        gains[which] = g
        return spectral_radius(plant, gains['kp'], gains['kv'], gains['ki'])
    if rad(hi)[0] < 1:
        return None, None
    for _ in range(40):
        m = math.sqrt(lo * hi)
        lo, hi = (m, hi) if rad(m)[0] < 1 else (lo, m)
    return hi, rad(hi)[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--no-search', action='store_true', help='skip the second-mode search')
    args = ap.parse_args(argv)
    plant = sampled_plant(*mechanics(TM))
    print(f'J4 at home: J_m {TM.Jm:.3g}, J_l {TM.Jl:.3g} kg m^2, N {TM.N:g}, k_j {TM.kj:.4g} '
          f'N m/rad; current loop {WC / 2 / math.pi:g} Hz, delay {TD * 1e3:g} ms; Table 3.1 '
          f'initial Kp {KP0:g} Kv {KV0:g} Ki {KI0:g}')
    print('\n1. linear stability limits, one gain at a time (the others at Table 3.1 initial)')
    for which, lo, hi in (('kp', KP0, 5000.0), ('kv', KV0, 2.0), ('ki', KI0, 1e4)):
        g, f = first_unstable(plant, which, lo, hi)
        print(f'   {which}: unstable from {g:.4g} (pole at {f:.0f} Hz)')
    print('\n2. phase bound: controller lag + drive lag [deg] (a passive plant needs >= 90 to '
          'reach -180)')
    f = np.geomspace(0.1, 1000, 200001)
    w = 2 * np.pi * f
    drive = np.degrees(w * (TD + DT) + np.arctan(w / WC))   # delay, ZOH dt/2, difference dt/2
    for kp in (10.0, 20.0, 40.0):
        tot = np.degrees(np.arctan(kp / w) + np.arctan(KI0 / (KV0 * w))) + drive
        ok = tot < 90
        lo, hi = f[np.argmax(ok)], f[len(f) - 1 - np.argmax(ok[::-1])]
        band = (f > lo) & (f < hi)
        print(f'   Kp {kp:g}: below 90 deg over {lo:.2f}-{hi:.0f} Hz (minimum '
              f'{tot[band].min():.1f} deg at {f[band][np.argmin(tot[band])]:.1f} Hz)')
    if args.no_search:
        return 0
    print('\n3. second modes 3-80 Hz: cases unstable at Kp 40 (Kv, Ki at Table 3.1 initial)')
    for kind, mus in (('chain', (0.05, 0.1, 0.2, 0.35, 0.5, 0.7, 0.9)),
                      ('base', (0.01, 0.03, 0.1, 0.3, 1.0, 3.0))):
        n = bad = 0
        worst_phase = 0.0
        for fm, mu, z in itertools.product(np.geomspace(3, 80, 18), mus,
                                           (0.002, 0.005, 0.01, 0.02, 0.05, 0.1)):
            A, B, C = mechanics(TM, dict(kind=kind, f=fm, mu=mu, zeta=z))
            n += 1
            bad += spectral_radius(sampled_plant(A, B, C), 40.0, KV0, KI0)[0] >= 1
            fw = np.geomspace(0.5, 300, 400)
            pv = np.array([1j * 2 * np.pi * x * (C @ np.linalg.solve(
                1j * 2 * np.pi * x * np.eye(A.shape[0]) - A, B[:, 0])) for x in fw])
            worst_phase = min(worst_phase, float(np.degrees(np.angle(pv)).min()))
        print(f'   {kind}: {bad} of {n} unstable at Kp 40; lowest phase of dtheta_m/u below '
              f'300 Hz {worst_phase:.1f} deg (the current loop\'s lag included)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
