"""The FlexBot demo, the main job (see scripts/demo): the dissertation end to end on the node graph.

One composed stack (`ros2 run flexbot_control stack --record ... --with-tuning`: sim, servo,
recorder, tuner, identifier, shaper) on a ROS domain of its own, then, through the same actions
and services a user calls:

1. identify J1 (sec 2.5): a sine sweep and sine-by-sine (/flexbot/identification/identify),
   Bode plots with the truth's eq 2.7 overlaid;
2. initial gains of J1 by sec 3.6 (/flexbot/tuning/initial_gains) beside Table 3.1's;
3. ESC tuning of J1 on arc:joint_1 (/flexbot/tuning/tune, 65 iterations, Fig 3.9's shape);
4. the DOB stable range of J4 on a coarse grid (`flexbot_tuning dob_range`, Table 4.1's layout);
5. k_1, d_1 by a step with ILC and the log decrement, then step:joint_1 shaped by the trajectory
   modification of eqs 5.7-5.10 and by the ZVD shaper (/flexbot/shaping/shape);

then one summary table (paper vs FlexBot per step) on the terminal and `out/report/index.html`
(a static page, the PNGs beside it) with the MCAP record of the whole run, and the figures of the
record redrawn from the MCAP alone (`ros2 run flexbot_control bag plot`).

The truth is read here only to judge the identification (the overlay and the error columns),
as tests do; no node reads it. `--quick` shortens every step (the suite's test of this path).
Ctrl-C at any point: the running goal is cancelled, the stack stops with the record finished and
the report written for the steps done. A second demo while one runs takes another ROS domain,
as does a demo finding FlexBot nodes on a domain (a stack no demo holds); the stack and the DOB
study get SIGTERM when the demo dies, SIGKILL included (flexbot_runtime.orphans).
"""
import argparse
import fcntl
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from flexbot_runtime.orphans import die_with_parent   # a SIGKILLed demo takes its stack along

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TABLE_3_1_J1 = ((10.0, 0.2300, 0.1000), (10.293, 0.3493, 0.1257))
FULL = dict(sweep_duration=30.0, sweep_band=(1.0, 50.0), sines=list(np.geomspace(4.0, 28.0, 14)),
            dwell=1.0, settle=0.5, iterations=65, dob_per_decade=1.0, ilc=20)
QUICK = dict(sweep_duration=6.0, sweep_band=(2.0, 30.0), sines=list(np.geomspace(4.0, 28.0, 9)),
             dwell=0.4, settle=0.2, iterations=22, dob_per_decade=0.34, ilc=3)


# the DOB study's parallel stacks: one per CPU (the demo's own stack only idles meanwhile)
DOB_WORKERS = max(1, os.cpu_count() or 1)


def _lock_domain(first):
    """A ROS domain no other demo uses now (a lock file per domain) and on which no FlexBot node
    lives (a stack no running demo holds, e.g. one left by a killed run): runs never mix."""
    from flexbot_runtime.orphans import describe, flexbot_nodes_on
    for domain in range(first, first + 20):
        fh = open(f'/tmp/flexbot-demo-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        foreign = flexbot_nodes_on(domain).get(domain)
        if foreign:
            print(f'[demo] skipping ROS domain {domain}: FlexBot nodes no demo holds already '
                  f'live on it ({describe(foreign)}; a stack left by a killed run?)', flush=True)
            fh.close()
            continue
        return domain, fh
    raise SystemExit(f'[demo] domains {first}..{first + 19} are all taken by running demos or '
                     'by FlexBot nodes no demo holds')


def _lock_out(report_dir):
    """Hold a lock named after the report folder for the whole run, or exit saying who has it."""
    key = hashlib.sha1(report_dir.encode()).hexdigest()[:16]
    fh = open(f'/tmp/flexbot-demo-out-{key}.lock', 'w')
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise SystemExit(f'[demo] another demo is writing its report to {report_dir} now: wait '
                         'for it, or give this one another folder with --out') from None
    return fh


class Progress:
    """One line per step, rewritten in place: a bar, what runs now, the ETA."""

    def __init__(self, name, total):
        self.name, self.total, self.t0 = name, max(1, total), time.monotonic()
        self.tty = sys.stdout.isatty()
        self._last = 0.0

    def update(self, done, text=''):
        now = time.monotonic()
        if not self.tty and now - self._last < 2.0 and done < self.total:
            return
        self._last = now
        frac = min(1.0, done / self.total)
        eta = (now - self.t0) * (1 - frac) / frac if frac > 0 else float('nan')
        bar = '#' * int(25 * frac) + '.' * (25 - int(25 * frac))
        line = (f'[demo] {self.name:<26} [{bar}] {done}/{self.total} {text[:50]:<50} '
                f'ETA {eta:5.0f} s' if math.isfinite(eta) else
                f'[demo] {self.name:<26} [{bar}] {done}/{self.total} {text[:50]}')
        print(('\r' + line) if self.tty else line, end='' if self.tty else '\n', flush=True)

    def done(self, text):
        print(('\r' if self.tty else '') + f'[demo] {self.name:<26} done in '
              f'{time.monotonic() - self.t0:5.1f} s: {text}' + ' ' * 20, flush=True)


class Graph:
    """The demo's client node: services and actions of the stack, cancel on Ctrl-C."""

    def __init__(self):
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        # Ctrl-C stays Python's: a KeyboardInterrupt in the main thread, with the context still
        # up so the running goal can be cancelled (main's except). With rclpy's SIGINT handler
        # the context went down first (no cancel could be sent), and twice in CI the
        # KeyboardInterrupt never came: both demos waited for a result that could no longer
        # arrive. rclpy keeps SIGTERM.
        rclpy.init(signal_handler_options=SignalHandlerOptions.SIGTERM)
        self.rclpy = rclpy
        self.node = rclpy.create_node('flexbot_demo')
        self.executor = MultiThreadedExecutor(num_threads=2)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.active_goal = None

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown
            pass

    def wait(self, future, timeout, what):
        end = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > end:
                raise RuntimeError(f'{what}: no answer within {timeout:g} s')
            time.sleep(0.02)
        return future.result()

    def call(self, srv_type, name, request, timeout=60.0):
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=60.0):
            raise RuntimeError(f'{name} did not appear within 60 s (see the stack log)')
        return self.wait(client.call_async(request), timeout, name)

    def action(self, action_type, name, goal, progress, timeout=1200.0):
        """Send a goal, feed its feedback to ``progress(fb)``, return the result."""
        from rclpy.action import ActionClient
        client = ActionClient(self.node, action_type, name)
        if not client.wait_for_server(timeout_sec=60.0):
            raise RuntimeError(f'action {name} did not appear within 60 s')
        handle = self.wait(client.send_goal_async(
            goal, feedback_callback=lambda m: progress(m.feedback)), 60.0, name)
        if not handle.accepted:
            raise RuntimeError(f'{name} rejected the goal')
        self.active_goal = handle        # cleared only when its result came: a Ctrl-C (or a
        res = self.wait(handle.get_result_async(), timeout, name)   # timeout) leaves it to
        self.active_goal = None          # cancel_active
        return res.result

    def cancel_active(self):
        if self.active_goal is not None:
            try:
                self.wait(self.active_goal.cancel_goal_async(), 10.0, 'cancel')
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def _copy_figs(paths, figs_dir, report_dir, prefix):
    out = []
    for p in paths:
        if p and os.path.isfile(p):
            dst = os.path.join(figs_dir, f'{prefix}_{os.path.basename(p)}')
            shutil.copyfile(p, dst)
            out.append(os.path.relpath(dst, report_dir))
    return out


def _pct(x, ref):
    return 100.0 * (x / ref - 1.0)


# ------------------------------------------------------------------------------------ steps
def step_identify(g, cfg, figs, report_dir):
    from flexbot_description import linearize as lin
    from flexbot_msgs.action import Identify
    from flexbot_sim.truth import load_truth_params     # judging only (the node never reads it)
    from flexbot_tuning.report import Row, Section
    truth = lin.two_mass_parameters(load_truth_params(), 0, 'identification')
    f_ar_t, f_r_t = lin.antiresonance_resonance(truth)
    rows, plots, results = [], [], {}
    for method in ('sweep', 'sine_by_sine'):
        goal = Identify.Goal(joint='joint_1', method=method, plot_dir=os.path.join(figs, 'raw'))
        if method == 'sweep':
            goal.f_start, goal.f_end = cfg['sweep_band']
            goal.duration = cfg['sweep_duration']
        else:
            goal.frequencies = [float(f) for f in cfg['sines']]
            goal.dwell, goal.settle = cfg['dwell'], cfg['settle']
        bar = Progress(f'identify J1 ({method})', 100)
        r = g.action(Identify, '/flexbot/identification/identify', goal,
                     lambda fb: bar.update(int(100 * fb.progress), fb.message or fb.status))
        if not r.success:
            raise RuntimeError(f'identification ({method}) failed: {r.message}')
        results[method] = r
        ar = r.antiresonance[0] if len(r.antiresonance) else float('nan')
        res = r.resonance[0] if len(r.resonance) else float('nan')
        bar.done(f'antiresonance {ar:.2f} Hz, resonance {res:.2f} Hz (truth {f_ar_t:.2f}, '
                 f'{f_r_t:.2f})')
        plots += _copy_figs(r.plot_paths, figs, report_dir, f'identify_{method}')
        rows.append(Row(f'{method}: antiresonance / resonance [Hz]', 'about 8-10 / 10-12 '
                        '(Fig 2.9)', f'{ar:.2f} / {res:.2f} (truth {f_ar_t:.2f} / {f_r_t:.2f}: '
                        f'{_pct(ar, f_ar_t):+.1f} % / {_pct(res, f_r_t):+.1f} %)',
                        'within 3 %' if max(abs(_pct(ar, f_ar_t)), abs(_pct(res, f_r_t))) <= 3
                        else 'off by more than the 3 % target'))
        params = dict(zip(r.parameter_names, r.parameter_values))
        if 'k_j' in params:
            k = params['k_j']
            rows.append(Row(f'{method}: k_1 [N m/rad]', 'not given (model of eq 2.7)',
                            f'{k:.4g} (truth {truth.kj:.4g}: {_pct(k, truth.kj):+.1f} %)',
                            'within 5 %' if abs(_pct(k, truth.kj)) <= 5 else
                            'off by more than the 5 % target'))
    return Section('Identification of J1 (Figs 2.9, Table 2.1 gains)', 'sec 2.5, eqs 2.13-2.20',
                   rows, plots, notes=f'fit residual sweep {results["sweep"].fit_residual:.3g}, '
                   f'sine-by-sine {results["sine_by_sine"].fit_residual:.3g}; truth from '
                   'flexbot_sim (judging only)'), results


def step_initial_gains(g):
    from flexbot_msgs.srv import InitialGains
    from flexbot_tuning.report import Row, Section
    rows = []
    kp0, kv0, ki0 = TABLE_3_1_J1[0]
    for method in ('standard', 'alternate'):
        r = g.call(InitialGains, '/flexbot/tuning/initial_gains',
                   InitialGains.Request(joint='joint_1', method=method))
        if not r.success:
            raise RuntimeError(f'initial_gains ({method}): {r.message}')
        rows.append(Row(f'{method} (eqs 3.17-3.19' if method == 'standard' else
                        f'{method} (eqs 3.20-3.26', f'Kp {kp0:g}, Kv {kv0:g}, Ki {ki0:g} '
                        '(Table 3.1 initial)',
                        f'Kp {r.gains.kp:.3g}, Kv {r.gains.kv:.3g}, Ki {r.gains.ki:.3g} '
                        f'(bandwidths {r.inner_bandwidth_achieved:.3g} / '
                        f'{r.outer_bandwidth_achieved:.3g} rad/s, '
                        f'{"stable" if r.stable else "NOT stable"} on the model)',
                        f'Kv {_pct(r.gains.kv, kv0):+.0f} % vs the table'))
        rows[-1].item = rows[-1].item + ')'
    print(f'[demo] initial gains J1 (sec 3.6): ' + '; '.join(r.flexbot for r in rows))
    return Section('Initial gains of J1', 'sec 3.6 vs Table 3.1', rows)


def step_tune(g, cfg, figs, report_dir):
    from flexbot_msgs.action import Tune
    from flexbot_msgs.msg import JointGains
    from flexbot_tuning.report import Row, Section
    (kp0, kv0, ki0), (kpf, kvf, kif) = TABLE_3_1_J1
    goal = Tune.Goal(joints=['joint_1'], task='arc:joint_1', iterations=cfg['iterations'],
                     apply_final=True,
                     initial_gains=[JointGains(name='joint_1', kp=kp0, kv=kv0, ki=ki0)])
    bar = Progress('ESC tuning J1 (arc)', cfg['iterations'])
    r = g.action(Tune, '/flexbot/tuning/tune', goal,
                 lambda fb: bar.update(int(fb.iteration), f'cost {fb.performance_cost:.4g} '
                                       f'{fb.status}'))
    if not r.success:
        raise RuntimeError(f'tuning failed: {r.message}')
    perf = np.asarray(r.performance_cost, float)
    last = perf[np.isfinite(perf)][-1]
    fin = r.final_gains[0]
    bar.done(f'performance cost {perf[0]:.4g} -> {last:.4g} ({_pct(last, perf[0]):+.0f} '
             f'%), Kp {fin.kp:.4g} Kv {fin.kv:.4g} Ki {fin.ki:.4g}, '
             f'{r.non_ok_iterations} not ok')

    def direction(a0, a1, b0, b1):
        return 'same direction' if (a1 - a0) * (b1 - b0) > 0 else 'opposite direction'
    rows = [Row('Kp', f'{kp0:g} -> {kpf:g}', f'{kp0:g} -> {fin.kp:.4g}',
                direction(kp0, kpf, kp0, fin.kp)),
            Row('Kv', f'{kv0:g} -> {kvf:g}', f'{kv0:g} -> {fin.kv:.4g}',
                direction(kv0, kvf, kv0, fin.kv)),
            Row('Ki', f'{ki0:g} -> {kif:g}', f'{ki0:g} -> {fin.ki:.4g}',
                direction(ki0, kif, ki0, fin.ki)),
            # a refused (never run) iteration's cost is NaN: last and best of those that ran
            Row('performance cost, first -> last (best)', 'falls (Fig 3.9)',
                f'{perf[0]:.4g} -> {last:.4g} ({_pct(last, perf[0]):+.0f} %; best '
                f'{np.nanmin(perf):.4g})', 'falls' if last < perf[0] else 'does NOT fall'),
            Row('iterations not ok / refused steps', '0 (barrier)',
                f'{r.non_ok_iterations} / {r.refused_steps}',
                'none unstable' if r.non_ok_iterations == 0 else 'some iterations not ok')]
    plots = _copy_figs(r.plot_paths, figs, report_dir, 'tune')
    return Section(f'ESC tuning of J1, {cfg["iterations"]} iterations (Table 3.1, Fig 3.9)',
                   'ch. 3, eqs 3.2-3.16', rows, plots), r


def step_dob(cfg, figs, report_dir, env, dob_domain):
    from flexbot_tuning.dob_range import format_interval
    from flexbot_tuning.report import Row, Section
    js = os.path.join(figs, 'dob_range_joint_4.json')
    png = os.path.join(figs, 'table_4_1_joint_4.png')
    bar = Progress('DOB range J4 (coarse)', 1)
    bar.update(0, 'dob_range on its own stacks')
    # its own stacks on domains apart from the demo's (they would answer the demo's clients)
    # and from any other demo's (see main)
    env = dict(env, ROS_DOMAIN_ID=str(dob_domain))
    proc = subprocess.run(['ros2', 'run', 'flexbot_tuning', 'dob_range', '--joint', 'joint_4',
                           '--per-decade', str(cfg['dob_per_decade']), '--refine', '0',
                           '--no-confirm', '--workers', str(DOB_WORKERS), '--json', js,
                           '--out', png,
                           '--quiet'], env=env, capture_output=True, text=True, timeout=900,
                          preexec_fn=die_with_parent())
    if proc.returncode != 0 or not os.path.isfile(js):
        raise RuntimeError(f'dob_range failed ({proc.returncode}): {proc.stdout[-400:]} '
                           f'{proc.stderr[-400:]}')
    study = json.load(open(js, encoding='utf-8'))
    paper = {'kp': ('0.06-305', '10-20'), 'kv': ('0.03-1.02', '< 0.25'), 'ki': ('0-10.4', '-')}
    rows = []
    for ax, row in study['axes'].items():
        rows.append(Row(f'{ax.upper()}_t: analysis / DOB sim / PID sim',
                        f'DOB {paper[ax][0]} / PID {paper[ax][1]}',
                        f'{format_interval(row["analysis"])} / '
                        f'{format_interval(row.get("dob_interval"))} / '
                        f'{format_interval(row.get("pid_interval"))}',
                        'coarse grid (demo); scripts/reproduce runs the full study'))
    bar.done(f'{study["iterations"]} iterations in {study["simulation_seconds"]:.0f} s')
    return Section('DOB framework: stable ranges of J4 (Table 4.1)', 'ch. 4, eqs 4.3-4.11',
                   rows, [os.path.relpath(png, report_dir)] if os.path.isfile(png) else [])


def step_shape(g, cfg, figs, report_dir):
    from flexbot_msgs.action import Shape
    from flexbot_sim.truth import load_truth_params     # judging only
    from flexbot_tuning.report import Row, Section
    truth = load_truth_params()
    rows, plots, results = [], [], {}
    k = d = None
    for method in ('modification', 'zvd'):
        goal = Shape.Goal(joints=['joint_1'], task='step:joint_1', method=method,
                          ilc_iterations=cfg['ilc'], plot_dir=os.path.join(figs, 'raw'))
        if k is not None:
            goal.k_j, goal.d_j = [k], [d]
        bar = Progress(f'shape step J1 ({method})', cfg['ilc'] + 3 if k is None else 3)
        count = [0]

        def fb_cb(fb, bar=bar, count=count):
            count[0] += 1
            bar.update(count[0], f'{fb.phase} {fb.iteration}: load 2-norm '
                       f'{fb.load_error_norm:.3g}')
        r = g.action(Shape, '/flexbot/shaping/shape', goal, fb_cb)
        if not r.success:
            raise RuntimeError(f'shaping ({method}) failed: {r.message}')
        results[method] = r
        k, d = r.k_j[0], r.d_j[0]
        change = -r.reduction[0]       # reduction [%] > 0: the error fell
        bar.done(f'load-side error 2-norm {r.load_error_before[0]:.4g} -> '
                 f'{r.load_error_after[0]:.4g} ({change:+.0f} %)')
        plots += _copy_figs(r.plot_paths, figs, report_dir, f'shape_{method}')
        if method == 'modification':
            kt, dt = truth.joint_stiffness[0], truth.joint_damping[0]
            rows.append(Row('k_1 [N m/rad] by step + ILC + log decrement', 'identified (sec 5.4)',
                            f'{k:.4g} (truth {kt:.4g}: {_pct(k, kt):+.0f} %)',
                            'within 5 %' if abs(_pct(k, kt)) <= 5 else 'off by more than 5 %'))
            # the shaper's step fit (step_id 'fit') keeps the friction's share of the decay in
            # d_1, an effective damping for its single-mass model; the identifier's 'ode' step
            # separates it (README, Table 2.1 rows)
            rows.append(Row('d_1 [N m s/rad], effective (the shaper\'s model)',
                            'identified (sec 5.4)',
                            f'{d:.4g} (truth d_1 {dt:.4g}: {_pct(d, dt):+.0f} %)',
                            'within 25 %' if abs(_pct(d, dt)) <= 25 else
                            'off by more than 25 %: friction in the decay (the identifier\'s '
                            'ode step separates it)'))
        rows.append(Row(f'{method}: load-side error 2-norm change',
                        '-35 % (sim, home), -40 % (real J1 step)' if method == 'modification'
                        else 'baseline (not in the paper)',
                        f'{change:+.1f} % (added delay {r.added_delay * 1e3:.0f} ms)',
                        'meets -35 %' if method == 'modification' and change <= -35 else
                        ('misses -35 %' if method == 'modification' else
                         'ZVD in the same run')))
    return Section('Input shaping of the J1 step (Figs 5.4-5.11)', 'ch. 5, eqs 5.1-5.10',
                   rows, plots, notes='Errors are judged against the desired (unshaped) load '
                   'trajectory, so a shaper\'s added delay counts as error: that is what the user '
                   'wanted, and why ZVD, which delays the motion, scores far worse here.'), results


# ------------------------------------------------------------------------------------ main
def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', default=os.path.join(ROOT, 'out', 'report'),
                    help='report folder (default out/report): index.html, figures, demo.mcap')
    ap.add_argument('--domain', type=int, default=40, help='first ROS_DOMAIN_ID to try (the '
                    'DOB study takes a block of domains 20 above the 20 demo slots)')
    ap.add_argument('--quick', action='store_true', help='every step shortened (tests)')
    ap.add_argument('--skip', default='', help='comma-separated steps to skip: '
                    'identify,gains,tune,dob,shape')
    args = ap.parse_args()
    cfg = QUICK if args.quick else FULL
    skip = {s.strip() for s in args.skip.split(',') if s.strip()}
    t_start = time.monotonic()
    report_dir = os.path.abspath(args.out)
    figs = os.path.join(report_dir, 'figures')
    # the report folder is this demo's alone while it runs: a second demo with the same --out
    # would delete this one's record mid-run and write into it (seen), so it is refused
    out_lock = _lock_out(report_dir)
    domain, lock = _lock_domain(args.domain)
    if os.path.isdir(report_dir):
        shutil.rmtree(report_dir)
    os.makedirs(os.path.join(figs, 'raw'))
    # the DOB study's stacks take DOB_WORKERS domains of their own, a block per demo slot
    # (20 above the slots' range): concurrent demos never share one
    dob_domain = args.domain + 20 + (domain - args.domain) * DOB_WORKERS
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(env)
    bag = os.path.join(report_dir, 'demo.mcap')
    log_path = os.path.join(report_dir, 'stack.log')
    print(f'[demo] ROS domain {domain}; starting the composed stack with the tuning nodes '
          f'(log {os.path.relpath(log_path, ROOT)})')
    log = open(log_path, 'wb')
    stack = subprocess.Popen(['ros2', 'run', 'flexbot_control', 'stack', '--record', bag,
                              '--with-tuning',
                              '--ros-args', '-p', f'tuner:output_dir:={figs}/raw',
                              '-p', f'identifier:record_dir:={figs}/raw'],
                             env=env, stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True, preexec_fn=die_with_parent())
    sections, timings = [], {}
    from flexbot_tuning.report import Section, missing_links, summary_text, write_report
    graph = None
    interrupted = False
    try:
        graph = Graph()
        steps = [('identify', lambda: step_identify(graph, cfg, figs, report_dir)[0]),
                 ('gains', lambda: step_initial_gains(graph)),
                 ('tune', lambda: step_tune(graph, cfg, figs, report_dir)[0]),
                 ('dob', lambda: step_dob(cfg, figs, report_dir, env, dob_domain)),
                 ('shape', lambda: step_shape(graph, cfg, figs, report_dir)[0])]
        for name, run in steps:
            if name in skip:
                continue
            t0 = time.monotonic()
            try:
                sec = run()
            except RuntimeError as exc:
                print(f'\n[demo] step {name} failed: {exc}')
                sec = Section(name, status=f'failed: {exc}')
            sec.wall_time = timings[name] = time.monotonic() - t0
            sections.append(sec)
    except KeyboardInterrupt:
        interrupted = True
        print('\n[demo] Ctrl-C: cancelling the running goal, stopping the stack (the record is '
              'finished), writing the report of the steps done')
        if graph is not None:
            graph.cancel_active()
    finally:
        if graph is not None:
            graph.close()
        try:
            os.killpg(stack.pid, signal.SIGINT)
            stack.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(stack.pid, signal.SIGKILL)
            stack.wait()
        except ProcessLookupError:
            pass
        log.close()
    # the figures of the record, from the MCAP alone (what a real robot's record allows)
    from_bag = os.path.join(figs, 'from_bag')
    if os.path.isfile(bag):
        # the last two iterations (the shaped step and its baseline, or the last tuned arc);
        # `bag plot` redraws any other one the same way
        try:
            from flexbot_control.bag.cli import _iteration_numbers, plot_bag
            for n in _iteration_numbers(bag)[-2:]:
                plot_bag(bag, from_bag, iteration=n)
        except Exception as exc:  # noqa: BLE001 - a damaged record is reported, not fatal
            print(f'[demo] could not redraw from the record: {exc}')
    bag_figs = sorted(os.path.relpath(os.path.join(from_bag, f), report_dir)
                      for f in (os.listdir(from_bag) if os.path.isdir(from_bag) else [])
                      if f.endswith('.png'))
    sections.append(Section('The record (MCAP), its figures redrawn from the file alone',
                            'ros2 run flexbot_control bag plot', figures=bag_figs[:12],
                            notes=f'{os.path.relpath(bag, report_dir)}: every topic of the run',
                            status='ok' if bag_figs else 'no figures drawn from the record'))
    wall = time.monotonic() - t_start
    meta = {'wall time': f'{wall:.0f} s (' + ', '.join(f'{k} {v:.0f} s'
                                                        for k, v in timings.items()) + ')',
            'mode': 'quick' if args.quick else 'full', 'ROS domain': domain,
            'record': os.path.relpath(bag, report_dir),
            'commit': subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                                     capture_output=True, text=True).stdout.strip()}
    if interrupted:
        meta['interrupted'] = 'Ctrl-C: the steps after the interruption did not run'
    index = write_report(report_dir, sections, meta=meta)
    with open(os.path.join(report_dir, 'report.json'), 'w', encoding='utf-8') as fh:
        json.dump({'meta': meta, 'sections': [dict(vars(sec), rows=[vars(r) for r in sec.rows])
                                              for sec in sections]}, fh, indent=1, default=str)
    print()
    print(summary_text(sections))
    print(f'\n[demo] {wall:.0f} s wall in all; report {os.path.relpath(index, ROOT)}; '
          f'record {os.path.relpath(bag, ROOT)}')
    bad = missing_links(index)
    if bad:
        print(f'[demo] missing files in the report: {bad}')
    lock.close()
    out_lock.close()
    failed = [s.title for s in sections if s.status != 'ok']
    return 130 if interrupted else (1 if failed else 0)


if __name__ == '__main__':
    sys.exit(main())
