#!/usr/bin/env python3
"""Identification speed (issue 11 item 7): prints the figures (not a timed test).

1. The FRF estimate of 360,000 samples (the paper's 1-100 Hz sweep over 180 s at 2 kHz): the
   H1 estimate of one 180 s record (flexbot_tuning.frf.h1_frf) and the identifier's estimate +
   CL->OL + eq 2.7 fit of the same sweep in 12 blocks (flexbot_tuning.identification.identify),
   on a synthetic record (the chirp through eq 2.7 of the nominal J1 in the Table 2.1 loop).
2. The J1 180 s sweep end to end on the composed stack through the action (scripts/
   identification_table.IdentificationStack: sim, servo, recorder and identifier in one
   process), with the servo's share, the signals' size and conversion and the estimate.

    source scripts/env.sh
    python scripts/bench_identification.py [--duration 180] [--skip-stack]
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def synthetic_blocks(duration=180.0, dt=0.5e-3, block=15.0):
    """Records of a blocked sweep through the sampled closed loop of the nominal J1."""
    import control
    from flexbot_control.cascade import identification_gains
    from flexbot_control.excitation import sine_sweep
    from flexbot_description.linearize import discrete_pid_tf, two_mass_parameters, two_mass_tf
    from flexbot_description.params import load_robot_params
    from flexbot_tuning import identification as idf
    from scipy import signal as sps
    params = load_robot_params()
    tm = two_mass_parameters(params, 0)
    g = identification_gains(0)
    g = {'kp': g['kp'].copy(), 'kv': g['kv'].copy(), 'ki': g['ki']}
    g['kp'][0], g['kv'][0] = 1.0, 0.05         # a stable loop for the synthetic record
    P = control.c2d(two_mass_tf(tm, 'theta_m/u'), dt, 'zoh')
    C = discrete_pid_tf(g['kp'][0], g['kv'][0], 0.0, dt)
    cl = control.feedback(P, C)
    num, den = np.asarray(cl.num[0][0]), np.asarray(cl.den[0][0])
    # descending powers of z; lfilter reads powers of z^-1: align the degrees (the delay)
    num = np.concatenate([np.zeros(den.size - num.size), num])
    spec = idf.make_spec({'joint': 'joint_1', 'method': 'sweep', 'duration': duration},
                         params, dt, block)
    recs = []
    for b in idf.plan_blocks(spec, dt):
        ex = b.excitation
        e = sine_sweep(ex['f_start'], ex['f_end'], ex['amplitude'], ex['duration'], dt,
                       'logarithmic', fade=ex['fade'])
        u = np.concatenate([e.u, np.zeros(int(0.5 / dt))])
        th = sps.lfilter(num, den, u)
        v = np.concatenate([[0.0], np.diff(th)]) / dt
        n = u.size
        z = np.zeros((n, 6))
        sig = {'time': np.arange(n) * dt}
        for k, col in (('excitation', u), ('motor_position', th), ('motor_velocity', v)):
            a = z.copy()
            a[:, 0] = col
            sig[k] = a
        sig['load_position'] = z.copy()
        sig['load_position_ref'] = z.copy()
        recs.append(idf.Record('identification:joint_1', 'ok', dt, g, sig))
    return recs, tm


def bench_estimate(duration):
    from flexbot_control.excitation import sine_sweep
    from flexbot_tuning import frf
    from flexbot_tuning import identification as idf
    dt = 0.5e-3
    e = sine_sweep(1.0, 100.0, 4.0, duration, dt, 'logarithmic')
    y = np.cumsum(e.u) * dt / 0.006                      # an inertia line, timing only
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        frf.h1_frf(e.u, y, dt, resolution_hz=0.2, band=(1.0, 100.0))
        best = min(best, time.perf_counter() - t)
    print(f'h1_frf of one {duration:g} s record ({e.u.size:,} samples, 0.2 Hz bins): '
          f'{best:.3f} s (best of 3)')
    recs, tm = synthetic_blocks(duration, dt)
    n = sum(r.signals['time'].size for r in recs)
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        res = idf.identify(recs, 'joint_1', 'sweep', tm.N)
        best = min(best, time.perf_counter() - t)
    print(f'identify() of the same sweep in {len(recs)} blocks ({n:,} samples): estimate + '
          f'CL->OL + eq 2.7 fit {best:.3f} s (best of 3); {res.frequencies.size} points; '
          f'k_j {res.k_j:.4g} vs {tm.kj:.4g} (the synthetic record of the nominal J1)')


def bench_stack(duration, block):
    from flexbot_description.linearize import two_mass_parameters
    from flexbot_description.params import load_robot_params
    from flexbot_tuning import identification as idf
    from identification_table import IdentificationStack
    params = load_robot_params()
    spec = idf.make_spec({'joint': 'joint_1', 'duration': duration}, params, 0.5e-3, block)
    tm = two_mass_parameters(params, 0, spec.posture)
    blocks = idf.plan_blocks(spec, 0.5e-3, tm.reduced_inertia, tm.N)
    samples = sum(b.duration for b in blocks)
    st = IdentificationStack(0, recorder=False, block=block)
    try:
        r, wall = st.identify(joint='joint_1', method='sweep', duration=duration)
    finally:
        st.close()
    print(f'J1 {duration:g} s sweep end to end through the action: {wall:.1f} s wall '
          f'(real-time factor {duration / wall:.2f}); {len(blocks)} blocks of {block:g} s '
          f'sweep = {samples:.1f} s of samples (fades and margins), {samples / wall:.2f} x '
          f'real time over the whole run')
    print('  ' + r.message)
    if r.success:
        from flexbot_sim.truth import load_truth_params
        truth = two_mass_parameters(load_truth_params(), 0, spec.posture)
        from flexbot_description.linearize import antiresonance_resonance
        ta, tr = antiresonance_resonance(truth)
        print(f'  vs truth: antiresonance {100 * (r.antiresonance[0] / ta - 1):+.2f} %, '
              f'resonance {100 * (r.resonance[0] / tr - 1):+.2f} %, k_1 '
              f'{100 * (r.k_j / truth.kj - 1):+.2f} %')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=180.0)
    ap.add_argument('--block', type=float, nargs='*', default=[15.0, 30.0],
                    help="the identifier's block_duration [s] (seconds of sweep per "
                    "iteration); one end-to-end run per value (default 15, the node's, and 30)")
    ap.add_argument('--skip-stack', action='store_true')
    a = ap.parse_args()
    print(f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs')
    bench_estimate(a.duration)
    if not a.skip_stack:
        for block in a.block:
            bench_stack(a.duration, block)
            print(f'load average {os.getloadavg()[0]:.2f}')
    print(f'load average {os.getloadavg()[0]:.2f} at the end')


if __name__ == '__main__':
    main()
