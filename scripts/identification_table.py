#!/usr/bin/env python3
"""Identification accuracy against the simulator's truth (issue 11 items 5-6): prints the table
and writes docs/figures/identification_*.png.

Runs the composed stack (sim, servo, recorder) and the identifier node in this process and sends
Identify goals through the action, as `ros2 run flexbot_tuning identify` would.  Per joint and
noise seed: a logarithmic sweep (default 1-100 Hz over 60 s, the paper's rate is 180 s: pass
--duration 180), sine by sine (J1-J3; 12 frequencies 2-20 Hz by default), the step of sec 5.3
(J1-J3).  Judged against the truth's eq 2.7 at the identification posture (this script may read
the truth; the node never does) and printed beside the nominal model's.

    source scripts/env.sh
    python scripts/identification_table.py                     # J1-J6, seeds 0 1 2
    python scripts/identification_table.py --joints 1 --seeds 0 --duration 180

Note: the seed is the simulator's noise seed, which draws the IMU noise and biases only (the
encoders are quantised, not noisy), so the sweep and sine-by-sine estimates repeat bit for bit
across seeds; the step's IMU source is what the seed moves.
"""
import argparse
import os
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'tests'))

FIG_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'docs', 'figures')


class IdentificationStack:
    """Stack + identifier node + action client in one rclpy context (a private domain)."""

    def __init__(self, seed=0, record_dir='/tmp/flexbot_identification', block=15.0,
                 recorder=True):
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter

        from flexbot_control.servo_node import spin_supervisor
        from flexbot_control.stack import build_stack
        from flexbot_msgs.action import Identify
        from flexbot_tuning.identifier_node import ACTION, IdentifierNode
        from harness import InProcessGraph, allocate_domain_id
        self.Identify = Identify
        # a domain of its own: tests of other engineers on this machine use the pid-spread
        # ids of tests/harness.py, and a collision lets their clients call this servo
        domain = int(os.environ.get('FLEXBOT_ID_DOMAIN', 0)) or \
            (allocate_domain_id() + 1 + int.from_bytes(os.urandom(1), 'little')) % 90 + 10
        self.graph = InProcessGraph(domain)
        nodes, self.sup = build_stack(self.graph.context, with_recorder=recorder)
        self.sup.set_parameters([Parameter('seed', value=int(seed))])
        for n in nodes:
            self.graph.add(n)
        self.sup_exec, self.sup_thread = spin_supervisor(self.sup, self.graph.context)
        self.graph.nodes.insert(0, self.sup)
        self.ident = IdentifierNode(context=self.graph.context, parameter_overrides=[
            Parameter('record_dir', value=record_dir),
            Parameter('block_duration', value=float(block))])
        self.cnode = rclpy.create_node('identification_table', context=self.graph.context)
        self.exec = MultiThreadedExecutor(num_threads=4, context=self.graph.context)
        self.exec.add_node(self.ident)
        self.exec.add_node(self.cnode)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.action = ActionClient(self.cnode, Identify, ACTION)
        if not self.action.wait_for_server(timeout_sec=10.0):
            raise RuntimeError('identifier not found')

    def _spin(self):
        # spin_once until close() says stop, so close() can join this thread before it shuts
        # the executor down and destroys the nodes (see close)
        while not self._stop.is_set() and self.graph.context.ok():
            self.exec.spin_once(timeout_sec=0.1)

    def identify(self, verbose=True, **fields):
        fb = []
        t0 = time.monotonic()

        def on_fb(m):
            fb.append(m.feedback)
            if verbose:
                f = m.feedback
                print(f'\r  block {f.block}/{f.block_count} {f.frequency:7.2f} Hz {f.status} '
                      f'{time.monotonic() - t0:6.1f} s', end='', flush=True)
        fut = self.action.send_goal_async(self.Identify.Goal(**fields), feedback_callback=on_fb)
        while not fut.done():
            time.sleep(0.02)
        rf = fut.result().get_result_async()
        while not rf.done():
            time.sleep(0.05)
        if verbose:
            print()
        return rf.result().result, time.monotonic() - t0

    def close(self):
        # the spin thread is stopped and joined before the executor is shut down and the nodes
        # destroyed: Executor.shutdown() does not wait for a thread in spin(), which may still
        # be building a wait set from the nodes' entities or the executor's own guard condition
        # (the full reproduce's J2/J3: "cannot use Destroyable because destruction was
        # requested" in that thread when the identifier node was destroyed under it)
        # Nor does it wait for callbacks still running on the executor's worker threads: wait
        # for those too, so none runs into a destroyed entity (a Task left with InvalidHandle)
        self._stop.set()
        self.thread.join(timeout=5.0)
        _wait_for_callbacks(self.exec)
        self.exec.shutdown(timeout_sec=2.0)
        self.ident.destroy_node()
        self.cnode.destroy_node()
        self.sup_exec.shutdown(timeout_sec=2.0)
        self.sup_thread.join(timeout=5.0)
        _wait_for_callbacks(self.sup_exec)
        self.graph.close()


def _wait_for_callbacks(executor, timeout=2.0):
    """Wait (up to ``timeout`` s) for the callbacks a MultiThreadedExecutor handed to its worker
    threads (its private ``_futures``; nothing when the attribute is absent)."""
    end = time.monotonic() + timeout
    for task in list(getattr(executor, '_futures', ())):
        while not task.done() and time.monotonic() < end:
            time.sleep(0.01)


def models(j):
    """(truth, nominal) eq 2.7 of joint index j at its identification posture (the node's
    default: identification.default_posture, from the nominal model)."""
    from flexbot_description.linearize import two_mass_parameters
    from flexbot_description.params import load_robot_params
    from flexbot_sim.truth import load_truth_params
    from flexbot_tuning.identification import default_posture
    nominal = load_robot_params()
    q, _ = default_posture(nominal, j)
    return (two_mass_parameters(load_truth_params(), j, q),
            two_mass_parameters(nominal, j, q))


def sweep_vs_sine(r_sweep, r_sine, f_max=20.0):
    """max |dB| and |deg| of sine by sine against the sweep (interpolated on log f) at the
    sine-by-sine frequencies up to f_max, and the frequency of the largest dB difference."""
    fs, ms, ps = (np.asarray(x, float) for x in (r_sweep.frequencies,
                                                  r_sweep.open_loop_magnitude,
                                                  r_sweep.open_loop_phase))
    f, m, p = (np.asarray(x, float) for x in (r_sine.frequencies, r_sine.open_loop_magnitude,
                                               r_sine.open_loop_phase))
    k = (f <= f_max) & (f >= fs.min()) & (f <= fs.max())
    dm = m[k] - np.interp(np.log(f[k]), np.log(fs), ms)
    dp = (p[k] - np.degrees(np.interp(np.log(f[k]), np.log(fs), np.unwrap(np.radians(ps))))
          + 180) % 360 - 180
    i = int(np.argmax(np.abs(dm)))
    return float(np.abs(dm).max()), float(np.abs(dp).max()), float(f[k][i])


def tf_frf(tm, f):
    from flexbot_description.linearize import two_mass_tf
    return np.asarray(two_mass_tf(tm)(2j * np.pi * np.asarray(f))).reshape(-1)


def db_error(r, tm, f_max=20.0):
    f = np.asarray(r.frequencies)
    H = 10 ** (np.asarray(r.open_loop_magnitude) / 20)
    m = (f <= f_max) & (f >= 1.0)
    e = np.abs(20 * np.log10(H[m] / np.abs(tf_frf(tm, f[m]))))
    return float(np.percentile(e, 90)), float(e.max()), float(np.median(e))


def complex_ol(r):
    return 10 ** (np.asarray(r.open_loop_magnitude) / 20) * \
        np.exp(1j * np.radians(np.asarray(r.open_loop_phase)))


def spread(xs):
    xs = np.asarray(xs, float)
    return f'{np.mean(xs):+.2f} ({np.min(xs):+.2f}..{np.max(xs):+.2f})' if xs.size > 1 \
        else f'{xs[0]:+.2f}'


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--joints', type=int, nargs='*', default=[1, 2, 3, 4, 5, 6])
    ap.add_argument('--seeds', type=int, nargs='*', default=[0, 1, 2])
    ap.add_argument('--frf-seeds', type=int, nargs='*', default=None,
                    help='seeds for the sweep / sine by sine (default: all for J1-J3, the '
                    'first for J4-J6; they repeat bit for bit, see the module note)')
    ap.add_argument('--duration', type=float, default=60.0, help='sweep duration [s]')
    ap.add_argument('--sbs', type=float, nargs='*', default=None,
                    help='sine-by-sine frequencies [Hz] (default 12 from 2 to 20 Hz)')
    ap.add_argument('--methods', nargs='*', default=['sweep', 'sine_by_sine', 'step'],
                    choices=['sweep', 'sine_by_sine', 'step'],
                    help='which experiments to run (default all three)')
    ap.add_argument('--no-figures', action='store_true')
    ap.add_argument('--fig-dir', default=FIG_DIR, help='where the figures go (docs/figures)')
    ap.add_argument('--record-dir', default='/tmp/flexbot_identification',
                    help="the identifier's record_dir")
    a = ap.parse_args()
    from flexbot_runtime.heap import release_large_blocks
    release_large_blocks()      # the signals' MB-sized blocks back to the system when freed
    from flexbot_description.linearize import antiresonance_resonance
    from flexbot_tuning import identification_plots as ip
    def sbs_for(j):
        # J2's modes lie at about 20 / 23 Hz at its posture: its tones reach 30 Hz
        if a.sbs:
            return a.sbs
        hi, n = (30.0, 14) if j == 1 else (20.0, 12)
        return [float(f'{f:.3g}') for f in np.geomspace(2.0, hi, n)]
    rows, frf_keep = [], {}
    t_all = time.monotonic()
    for seed in a.seeds:
        st = IdentificationStack(seed, record_dir=a.record_dir)
        try:
            for jn in a.joints:
                j = jn - 1
                joint = f'joint_{jn}'
                truth, nom = models(j)
                frf_seeds = a.frf_seeds if a.frf_seeds is not None else (
                    a.seeds if j < 3 else a.seeds[:1])
                if seed in frf_seeds and 'sweep' in a.methods:
                    print(f'seed {seed} {joint} sweep {a.duration:g} s')
                    r, wall = st.identify(joint=joint, method='sweep', duration=a.duration)
                    rows.append(('sweep', jn, seed, r, wall))
                    frf_keep.setdefault((jn, 'sweep'), r)
                    print('  ' + r.message)
                if seed in frf_seeds and 'sine_by_sine' in a.methods:
                    if j < 3:
                        sbs = sbs_for(j)
                        print(f'seed {seed} {joint} sine by sine ({len(sbs)} frequencies)')
                        r, wall = st.identify(joint=joint, method='sine_by_sine',
                                              frequencies=sbs, dwell=1.0, settle=0.5)
                        rows.append(('sine_by_sine', jn, seed, r, wall))
                        frf_keep.setdefault((jn, 'sine_by_sine'), r)
                        print('  ' + r.message)
                if j < 3 and 'step' in a.methods:
                    print(f'seed {seed} {joint} step')
                    r, wall = st.identify(joint=joint, method='step', verbose=False)
                    rows.append(('step', jn, seed, r, wall))
                    print('  ' + r.message)
        finally:
            st.close()
    print(f'\nall runs: {time.monotonic() - t_all:.0f} s wall\n')
    # ------------------------------------------------------------------- the tables
    print('| joint | method | seeds | antiresonance [Hz] id / truth / nominal (err %) | '
          'resonance [Hz] id / truth / nominal (err %) | k_j [N m/rad] id / truth / nominal '
          '(err %) | k_j motor side alone (err %) | N_e / N, D_l [N m s/rad] | '
          '|dB err| < 20 Hz p90 / max vs truth eq 2.7 | wall [s] |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for jn in a.joints:
        j = jn - 1
        truth, nom = models(j)
        ta, tr = antiresonance_resonance(truth)
        na, nr = antiresonance_resonance(nom)
        for method in ('sweep', 'sine_by_sine'):
            rs = [(s, r, w) for m, jj, s, r, w in rows if m == method and jj == jn]
            if not rs:
                continue
            ok = [x for x in rs if x[1].success]
            if not ok:
                print(f'| J{jn} | {method} | | failed: {rs[0][1].message} |||||')
                continue
            seeds = ' '.join(str(s) for s, _, _ in ok)
            walls = f'{np.mean([w for _, _, w in ok]):.0f}'
            errs = [db_error(r, truth) for _, r, _ in ok]
            dbs = f'{max(e[0] for e in errs):.2f} / {max(e[1] for e in errs):.2f}'
            if j < 3:
                ar = [r.antiresonance[0] for _, r, _ in ok]
                rr = [r.resonance[0] for _, r, _ in ok]
                kj = [r.parameter_values[r.parameter_names.index('k_j')] for _, r, _ in ok]

                def par(r, n):
                    return r.parameter_values[r.parameter_names.index(n)] \
                        if n in r.parameter_names else np.nan
                km = [par(r, 'k_j_motor') for _, r, _ in ok]
                ne = [par(r, 'N_e') / par(r, 'N') for _, r, _ in ok]
                dl = [par(r, 'D_l') for _, r, _ in ok]
                print(f'| J{jn} | {method} | {seeds} | {np.mean(ar):.3f} / {ta:.3f} / {na:.3f} '
                      f'({spread([100 * (x / ta - 1) for x in ar])}) | {np.mean(rr):.3f} / '
                      f'{tr:.3f} / {nr:.3f} ({spread([100 * (x / tr - 1) for x in rr])}) | '
                      f'{np.mean(kj):.4g} / {truth.kj:.4g} / {nom.kj:.4g} '
                      f'({spread([100 * (x / truth.kj - 1) for x in kj])}) | '
                      f'{spread([100 * (x / truth.kj - 1) for x in km])} | '
                      f'{np.mean(ne):.4f}, {np.mean(dl):.3g} | {dbs} | {walls} |')
            else:
                r = ok[0][1]
                J = r.parameter_values[r.parameter_names.index('J')]
                D = r.parameter_values[r.parameter_names.index('D')]
                vu = r.parameter_values[r.parameter_names.index('valid_up_to')]
                vf = r.parameter_values[r.parameter_names.index('valid_from')] \
                    if 'valid_from' in r.parameter_names else np.nan
                print(f'| J{jn} | {method} (eq 3.17) | {seeds} | J {J:.4g} / '
                      f'{truth.reduced_inertia:.4g} / {nom.reduced_inertia:.4g} kg m^2 '
                      f'({100 * (J / truth.reduced_inertia - 1):+.2f} %) | D {D:.3g} / '
                      f'{truth.dm:.3g} / {nom.dm:.3g} N m s/rad | first-order model within '
                      f'1 dB / 10 deg from {vf:.3g} up to {vu:.3g} Hz; truth ar/r '
                      f'{ta:.1f}/{tr:.1f} Hz | | | {dbs} | {walls} |')
    print('\n| joint | seed | sine by sine vs sweep below 20 Hz: max |dB| (at f) / max |deg| | '
          'tones capped [Hz: N m] |')
    print('|---|---|---|---|')
    for jn in a.joints:
        for seed in a.seeds:
            rsw = [r for m, jj, s, r, w in rows if m == 'sweep' and jj == jn and s == seed]
            rsb = [r for m, jj, s, r, w in rows if m == 'sine_by_sine' and jj == jn and
                   s == seed]
            if not (rsw and rsb and rsw[0].success and rsb[0].success):
                continue
            ddb, ddeg, fat = sweep_vs_sine(rsw[0], rsb[0])
            msg = rsb[0].message
            capped = msg.split('capped [Hz: N m]: ')[-1] if 'capped' in msg else 'none'
            print(f'| J{jn} | {seed} | {ddb:.2f} dB (at {fat:.3g} Hz) / {ddeg:.1f} deg | '
                  f'{capped} |')
    print('\n| joint | seeds | k_j ground truth id / truth (err %) | d_j ground truth id / truth '
          '(err %) | k_j IMU (err %) | d_j IMU (err %) | d_j + D_l (the decay): ground truth / '
          'IMU [N m s/rad] | eqs 5.5-5.6 as printed (motor held, no D_l): d_j ground truth / IMU '
          '(err %) | F_c [N m] id / truth |')
    print('|---|---|---|---|---|---|---|---|---|')
    for jn in a.joints:
        truth, nom = models(jn - 1)
        rs = [(s, r) for m, jj, s, r, w in rows if m == 'step' and jj == jn and r.success]
        if not rs:
            continue
        def par(r, n):
            return r.parameter_values[r.parameter_names.index(n)] if n in r.parameter_names \
                else np.nan
        # the node's k_j, d_j are the IMU's (step_load_source imu); the load position's (the
        # sim's ground truth) are reported beside them and judge them here
        kj = [par(r, 'k_j_load_position') for _, r in rs]
        dj = [par(r, 'd_j_load_position') for _, r in rs]
        ki = [par(r, 'k_j_imu') for _, r in rs]
        di = [par(r, 'd_j_imu') for _, r in rs]
        dd = [par(r, 'd_j_decay_load_position') for _, r in rs]
        ddi = [par(r, 'd_j_decay_imu') for _, r in rs]
        ds = [par(r, 'd_j_single_mass_load_position') for _, r in rs]
        dsi = [par(r, 'd_j_single_mass_imu') for _, r in rs]
        fc = [par(r, 'F_c_load_position') for _, r in rs]
        from flexbot_sim.truth import load_truth_params
        fct = float(load_truth_params().load_coulomb[jn - 1])
        print(f'| J{jn} | {" ".join(str(s) for s, _ in rs)} | {np.mean(kj):.4g} / '
              f'{truth.kj:.4g} ({spread([100 * (x / truth.kj - 1) for x in kj])}) | '
              f'{np.mean(dj):.4g} / {truth.dj:.4g} '
              f'({spread([100 * (x / truth.dj - 1) for x in dj])}) | '
              f'{spread([100 * (x / truth.kj - 1) for x in ki])} | '
              f'{spread([100 * (x / truth.dj - 1) for x in di])} | '
              f'{np.mean(dd):.4g} / {np.mean(ddi):.4g} | '
              f'{spread([100 * (x / truth.dj - 1) for x in ds])} / '
              f'{spread([100 * (x / truth.dj - 1) for x in dsi])} | '
              f'{np.nanmean(fc):.3g} / {fct:.3g} |')
    if a.no_figures:
        return
    os.makedirs(a.fig_dir, exist_ok=True)
    written = []
    for jn in a.joints:
        truth, nom = models(jn - 1)
        pts = []
        for method, marker, label in (('sweep', 'o', 'sweep'), ('sine_by_sine', 'x',
                                                                'sine by sine')):
            r = frf_keep.get((jn, method))
            if r is not None and r.success:
                pts.append((label, r.frequencies, complex_ol(r), marker))
        if not pts:
            continue
        ms = [('truth eq 2.7', truth, 'r--'), ('nominal eq 2.7', nom, 'b:')]
        rs = frf_keep.get((jn, 'sweep'))
        if rs is not None and rs.success:
            vals = dict(zip(rs.parameter_names, rs.parameter_values))
            if rs.model_name == 'two_mass':
                from flexbot_tuning.fitting import two_mass_frf
                ms.insert(0, ('fit eq 2.7 + D_l, N_e (sweep)',
                              lambda f, v=vals: two_mass_frf(
                                  f, v['J_m'], v['J_l'], v['N'], v['k_j'], v['d_j'], v['d_m'],
                                  v.get('D_l', 0.0), v.get('N_e')), 'k-'))
            else:
                J, D = vals['J'], vals['D']
                ms.insert(0, ('fit eq 3.17 (sweep)',
                              lambda f, J=J, D=D: 1 / (2j * np.pi * np.asarray(f) * J + D),
                              'k-'))
        written.append(ip.bode(os.path.join(a.fig_dir, f'identification_j{jn}.png'),
                               f'J{jn}: u -> dtheta_m (Fig 2.{8 + jn} shape)', pts, ms,
                               f_range=(1.0, 100.0)))
        if jn >= 4 and rs is not None and rs.success:
            J, D = vals['J'], vals['D']
            written.append(ip.bode(
                os.path.join(a.fig_dir, f'identification_wrist_j{jn}.png'),
                f'J{jn}: measured vs first-order 1/(J s + D) (Fig 3.{2 + jn} shape)',
                [('sweep', rs.frequencies, complex_ol(rs), 'o')],
                [('1/(J s + D), fitted 1-8 Hz',
                  lambda f, J=J, D=D: 1 / (2j * np.pi * np.asarray(f) * J + D), 'k-'),
                 ('truth eq 2.7', truth, 'r--')], f_range=(1.0, 100.0)))
    for p in written:
        print('wrote', os.path.relpath(p))


if __name__ == '__main__':
    main()
