"""Table 4.1: the stable gain ranges of the DOB framework vs the plain PID, by analysis and by
simulated iterations (``ros2 run flexbot_tuning dob_range --joint joint_4``).

For one joint, each gain of C_t (Kp_t, Kv_t, Ki_t) is varied on its own over several decades,
the other two at C's values (C = Table 3.1's initial gains, eq 4.9), as Table 4.1 lays it out.
For every value:

(a) **analysis**: eq 4.7 with the checks of sec 4.3 (flexbot_tuning.dob_analysis.gain_axis_range)
    on the NOMINAL two-mass joint at the identification posture, continuous and sampled; the
    analysis range is where both guarantee stability (its ends refined by bisection);
(b) **DOB simulated**: a real iteration of the task (``arc:<joint>``, 2.5 s) on the composed stack
    (flexbot_control.stack, the simulated TRUTH robot) in DOB mode (servo/set_mode dob with C_t,
    Q of eq 4.11 at 20 Hz);
(c) **PID simulated**: the same iteration with those gains in the plain P-PI cascade
    (servo/set_gains force=true in pid mode).

The simulated verdict (:func:`judge`): an iteration is **stable** when
  1. the servo ends it ``ok`` (not ``unstable``: load error beyond 0.2 rad, torque saturated for
     0.25 s, or the servo's own chatter abort once it has one; not ``limit``), and
  2. no joint's motor torque meets flexbot_control.chatter's definition anywhere in the iteration
     (first-difference RMS above 1 % of the torque limit over 10 ms blocks for 0.1 s in a row:
     a sustained oscillation of a few hundred Hz), and
  3. at rest after the motion (the task's last 0.5 s) the joint neither chatters (first-difference
     RMS of its torque <= 1 % of the limit, chatter.tail_level) nor oscillates with a growing
     envelope (the RMS of the motor position error over the last 0.25 s is not more than 1.5 x
     that of the 0.25 s before while above 1e-4 rad motor side, 15 encoder counts: a slow
     instability that the 0.2 rad abort has not reached within the task).
Otherwise it is ``unstable`` / ``chatter`` / ``growing`` with the reason.

Iterations are independent (each resets the sim to the task start with the same noise seed), so
they may run in parallel stacks, one per process on its own ROS domain (``--workers``); the
results are identical to a serial run (tests/test_dob_range.py).

``--serve``: instead of the study, serve ``/flexbot/tuning/check_dob`` (flexbot_tuning.dob_service)
from this node until Ctrl-C (the tuner node hosts the same service when it runs).
"""
from __future__ import annotations

import argparse
import json
import functools
import math
import os
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

AXES = ('kp', 'kv', 'ki')
LABEL = {'kp': 'Kp', 'kv': 'Kv', 'ki': 'Ki'}
UNIT = {'kp': '1/s', 'kv': 'N m s/rad', 'ki': 'N m/rad'}
# Table 4.1 as printed (J4 only in the text's discussion; the other rows as the table gives them)
TABLE_4_1 = {
    'joint_4': {'dob': {'kp': (0.06, 305.0), 'kv': (0.03, 1.02), 'ki': (0.0, 10.4)},
                'pid': {'kp': (10.0, 20.0), 'kv': (None, 0.25), 'ki': (None, None)}},
}
REST_WINDOW = 0.5          # s at the end of the task (arc: the settle after the motion)
GROWTH_RATIO = 1.5
GROWTH_FLOOR = 1e-4        # rad, motor side
DEFAULT_GRID = {'kp': (-2.0, 3.0), 'kv': (-1.5, 2.0), 'ki': (-2.0, 3.0)}   # decades around C


# ---- the grid and the verdicts (pure) -----------------------------------------------------------
def gain_grid(c_value, axis, decades=None, per_decade=2.0):
    """C's value times 10^k on ``per_decade`` points per decade over ``decades`` (lo, hi) below
    and above it (C's value itself included), plus 0 for Kp and Ki (C_t may have them zero)."""
    lo, hi = DEFAULT_GRID[axis] if decades is None else decades
    n_lo, n_hi = int(round(-lo * per_decade)), int(round(hi * per_decade))
    k = np.arange(-n_lo, n_hi + 1) / float(per_decade)
    vals = float(c_value) * 10.0 ** k
    if axis != 'kv':
        vals = np.concatenate([[0.0], vals])
    return vals


@dataclass(frozen=True)
class Job:
    mode: str            # 'dob' or 'pid'
    axis: str
    value: float


@dataclass
class SimVerdict:
    stable: bool
    verdict: str         # ok | unstable | limit | chatter | growing | error
    status: str          # the servo's status
    detail: str
    cost: float = float('nan')
    samples: int = 0
    rest_level: float = float('nan')
    rest_freq_hz: float = float('nan')


def judge(status, message, torque, position_error, joint, dt, torque_limit, cost=float('nan'),
          rest_window=REST_WINDOW):
    """The simulated verdict of the module docstring from one iteration's status and signals:
    ``torque`` (T, 6) [N m], ``position_error`` (T,) motor-side error of the joint [rad],
    ``torque_limit`` (6,).  Returns a :class:`SimVerdict`."""
    from flexbot_control.chatter import LEVEL, detect, tail_level
    torque = np.asarray(torque, float)
    samples = int(torque.shape[0])
    if status in ('unstable', 'limit'):
        return SimVerdict(False, status, status, message, cost, samples)
    if status != 'ok':
        return SimVerdict(False, 'error', status, message, cost, samples)
    lim = np.asarray(torque_limit, float)
    chat, first, _ = detect(torque, dt, lim)
    n_rest = int(round(rest_window / dt))
    if samples < max(8, n_rest):
        return SimVerdict(False, 'error', status, f'only {samples} samples returned', cost,
                          samples)
    lv, f = tail_level(torque[:, joint], dt, lim[joint], start=samples - n_rest)
    lv, f = float(lv[0]), float(f[0])
    if chat.any():
        k = int(np.flatnonzero(chat)[0])
        return SimVerdict(False, 'chatter', status,
                          f'joint_{k + 1} torque chatters from {first[k] * dt:.2f} s '
                          f'(chatter.detect)', cost, samples, lv, f)
    if lv > LEVEL:
        return SimVerdict(False, 'chatter', status,
                          f'torque first-difference RMS at rest {lv:.3g} of the limit '
                          f'(> {LEVEL:g}) at {f:.0f} Hz', cost, samples, lv, f)
    e = np.asarray(position_error, float)[samples - n_rest:]
    half = e.size // 2
    r1, r2 = (float(np.sqrt(np.mean((x - x.mean()) ** 2))) for x in (e[:half], e[half:]))
    if r2 > GROWTH_FLOOR and r2 > GROWTH_RATIO * r1:
        return SimVerdict(False, 'growing', status,
                          f'motor error at rest grows: RMS {r1:.3g} -> {r2:.3g} rad', cost,
                          samples, lv, f)
    return SimVerdict(True, 'ok', status, f'cost {cost:.4g}, rest level {lv:.2g}', cost,
                      samples, lv, f)


def stable_interval(values, mask, c_value):
    """The contiguous run of ``mask`` (stable) containing C's value on the grid ``values``:
    (lo, hi, lo_open, hi_open, below, above) with ``below``/``above`` the first unstable grid
    values outside (None at the scan's ends: ``*_open`` True).  None if C's value is unstable."""
    values = np.asarray(values, float)
    mask = np.asarray(mask, bool)
    k = int(np.argmin(np.abs(values - c_value)))
    if not mask[k]:
        return None
    i = k
    while i > 0 and mask[i - 1]:
        i -= 1
    j = k
    while j + 1 < values.size and mask[j + 1]:
        j += 1
    below = None if i == 0 else float(values[i - 1])
    above = None if j == values.size - 1 else float(values[j + 1])
    return float(values[i]), float(values[j]), below is None, above is None, below, above


def format_interval(iv, unit=''):
    if iv is None:
        return 'none (C itself unstable)'
    lo, hi, lo_open, hi_open, below, above = iv
    a = f'{lo:.3g}' if (lo == 0.0 or not lo_open) else f'<={lo:.3g}'
    b = f'>={hi:.3g}' if hi_open else f'{hi:.3g}'
    s = f'{a} - {b}'
    edges = []
    if below is not None:
        edges.append(f'fails at {below:.3g}')
    if above is not None:
        edges.append(f'fails at {above:.3g}')
    return s + (f' ({", ".join(edges)})' if edges else '')


# ---- the iterations (flexbot_tuning.stack_runner: one stack per process) -----------------------
def run_job(runner, job, joint, c_gains, task, q_bandwidth=20.0) -> SimVerdict:
    """One :class:`Job` on a :class:`flexbot_tuning.stack_runner.StackRunner`: C with the job's
    gain changed, forced in pid mode or as C_t in DOB mode (C set, checked, first); the verdict
    of :func:`judge`.  A step the servo refuses is the verdict ``refused``."""
    from .stack_runner import Refused
    j = int(joint.split('_')[1]) - 1
    c = {k: np.asarray(v, float).copy() for k, v in c_gains.items()}
    g = {k: v.copy() for k, v in c.items()}
    g[job.axis][j] = float(job.value)
    try:
        if job.mode == 'pid':
            r = runner.iterate(task, g, 'pid')
        else:
            r = runner.iterate(task, c, 'dob', joint=j,
                               tuned=(g['kp'][j], g['kv'][j], g['ki'][j]),
                               q_bandwidth=q_bandwidth)
    except Refused as exc:
        if exc.what == 'set_trajectory':
            raise
        return SimVerdict(False, 'refused', 'refused', str(exc))
    res, sig = r.result, r.signals
    if not res.status:                 # refused before it ran (no result)
        return SimVerdict(False, 'error', 'error', r.message)
    n = len(sig.joint_names) or 6
    tau = np.asarray(sig.torque, float).reshape(-1, n)
    pos = np.asarray(sig.motor_position, float).reshape(-1, n)
    ref = np.asarray(sig.motor_position_ref, float).reshape(-1, n)
    err = ref[:, j] - pos[:, j] if pos.size else np.zeros(tau.shape[0])
    return judge(res.status, res.message, tau, err, j, runner.dt, runner.torque_limit,
                 float(res.cost))


def _run_job_dict(runner, job, joint, c_gains, task, q_bandwidth):
    return asdict(run_job(runner, job, joint, c_gains, task, q_bandwidth))


def simulate(jobs, joint, c_gains, task, workers=2, q_bandwidth=20.0, domain_id=None,
             progress=None):
    """Run ``jobs`` (list of Job) on ``workers`` stacks in separate processes (spawned, each on
    its own ROS domain, domain_id + k; stack_runner.run_jobs); returns a SimVerdict per job in
    the jobs' order.  Every iteration resets the sim, so the order does not matter."""
    from .stack_runner import run_jobs
    cg = {k: np.asarray(v, float).tolist() for k, v in c_gains.items()}
    fn = functools.partial(_run_job_dict, joint=joint, c_gains=cg, task=task,
                           q_bandwidth=float(q_bandwidth))

    def as_verdict(ok, value):
        return SimVerdict(**value) if ok else SimVerdict(False, 'error', 'error', value)

    def report(idx, ok, value):
        if progress:
            progress(jobs[idx], as_verdict(ok, value))
    out = run_jobs(fn, jobs, workers, domain_id, stack_kwargs={'log_level': 'warn',
                                                                'client_name': 'dob_range_client'},
                   progress=report)
    return [as_verdict(ok, value) for ok, value in out]


# ---- the study -----------------------------------------------------------------------------------
def c_gains_of_table_3_1():
    from flexbot_control.cascade import TABLE_3_1_INITIAL
    return {k: np.asarray(v, float).copy() for k, v in TABLE_3_1_INITIAL.items()}


def analyse(joint, c, grids, q_bandwidth=20.0):
    """gain_axis_range per axis on the nominal joint (identification posture), the grid values."""
    from . import dob_analysis as da
    g = da.nominal_joint_plant(joint)
    return {ax: da.gain_axis_range(g, c, ax, values=grids[ax], q_bandwidth_hz=q_bandwidth)
            for ax in grids}


def analysis_interval(rng, c_value):
    """The guaranteed run (continuous and sampled both) containing C's value, refined ends."""
    both = rng.guaranteed['continuous'] & rng.guaranteed['sampled']
    iv = stable_interval(rng.values, both, c_value)
    if iv is None:
        return None
    # the refined ends (gain_axis_range bisects each domain's runs): both domains must hold
    ivs = [i for i in rng.intervals[('guaranteed', 'sampled')] + rng.intervals[
        ('guaranteed', 'continuous')] if i.lo <= c_value <= i.hi]
    lo = max(i.lo for i in ivs) if ivs and iv[4] is not None else iv[0]
    hi = min(i.hi for i in ivs) if ivs and iv[5] is not None else iv[1]
    return (float(lo), float(hi), iv[2], iv[3], iv[4], iv[5])


def run_study(joint, axes=AXES, per_decade=2.0, decades=None, workers=2, task=None,
              q_bandwidth=20.0, simulate_pid=True, simulate_dob=True, progress=None, refine=0,
              confirm=True):
    """Everything dob_range prints: grids, analysis, simulated verdicts; a dict (JSON-able)."""
    j = int(joint.split('_')[1]) - 1
    cg = c_gains_of_table_3_1()
    c = tuple(float(cg[k][j]) for k in AXES)
    task = task or f'arc:{joint}'
    grids = {ax: gain_grid(c[AXES.index(ax)], ax, (decades or {}).get(ax), per_decade)
             for ax in axes}
    t0 = time.monotonic()
    ana = analyse(joint, c, grids, q_bandwidth)
    t_ana = time.monotonic() - t0
    jobs = []
    for ax in axes:
        for v in grids[ax]:
            if simulate_dob:
                jobs.append(Job('dob', ax, float(v)))
            if simulate_pid:
                jobs.append(Job('pid', ax, float(v)))
    t0 = time.monotonic()
    sims = simulate(jobs, joint, cg, task, workers, q_bandwidth, progress=progress) if jobs else []
    inconsistent = _confirm(jobs, sims, joint, cg, task, workers, q_bandwidth, progress) \
        if confirm and jobs else []
    t_sim = time.monotonic() - t0
    out = {'joint': joint, 'task': task, 'c': dict(zip(AXES, c)), 'q_bandwidth_hz': q_bandwidth,
           'workers': workers, 'analysis_seconds': t_ana, 'simulation_seconds': t_sim,
           'iterations': len(jobs), 'inconsistent': inconsistent, 'axes': {}}
    for ax in axes:
        vals = grids[ax]
        row = {'values': vals.tolist(),
               'guaranteed_continuous': ana[ax].guaranteed['continuous'].tolist(),
               'guaranteed_sampled': ana[ax].guaranteed['sampled'].tolist(),
               'nominal_stable_sampled': ana[ax].stable['sampled'].tolist(),
               'analysis': analysis_interval(ana[ax], c[AXES.index(ax)])}
        for mode in ('dob', 'pid'):
            verdicts = {jb.value: s for jb, s in zip(jobs, sims)
                        if jb.mode == mode and jb.axis == ax}
            if not verdicts:
                continue
            row[mode] = [asdict(verdicts[v]) if v in verdicts else None for v in vals]
            mask = [bool(verdicts[v].stable) if v in verdicts else False for v in vals]
            row[f'{mode}_stable'] = mask
            row[f'{mode}_interval'] = stable_interval(vals, mask, c[AXES.index(ax)])
        out['axes'][ax] = row
    if refine and jobs:
        _refine_edges(out, joint, cg, task, workers, q_bandwidth, int(refine), progress)
    return out


def _confirm(jobs, sims, joint, cg, task, workers, q_bandwidth, progress):
    """Every not-stable verdict is run again on fresh stacks; if the repeat is stable a third
    run decides (two of three).  A verdict that does not repeat comes from the machine, not the
    gains (e.g. a busy machine: the servo's sim/reset times out after 2 s and the iteration
    starts where the robot stands, without reseeding).  Updates ``sims`` in place; returns the
    jobs whose runs disagreed, as (mode, axis, value, [verdicts])."""
    bad = [i for i, v in enumerate(sims) if not v.stable and v.verdict != 'refused']
    if not bad:
        return []
    again = simulate([jobs[i] for i in bad], joint, cg, task, workers, q_bandwidth,
                     progress=progress)
    flip = [(i, a) for i, a in zip(bad, again) if a.stable]
    third = simulate([jobs[i] for i, _ in flip], joint, cg, task, workers, q_bandwidth,
                     progress=progress) if flip else []
    out = []
    for (i, a), b in zip(flip, third):
        first = sims[i]
        out.append((jobs[i].mode, jobs[i].axis, jobs[i].value,
                    [first.verdict, a.verdict, b.verdict]))
        if b.stable:
            a.detail += f' (2 of 3 runs ok; one ended {first.verdict}: {first.detail[:80]})'
            sims[i] = a
        else:
            first.detail += ' (2 of 3 runs not ok)'
    return out


def _refine_edges(study, joint, cg, task, workers, q_bandwidth, steps, progress):
    """Bisect every finite end of the simulated stable intervals ``steps`` times (geometric
    means; arithmetic next to 0), one parallel batch per step; the intervals are updated and the
    extra iterations kept in row['<mode>_refined'] as (value, verdict, detail)."""
    edges = []          # [ax, mode, side, stable value, unstable value]
    for ax, row in study['axes'].items():
        for mode in ('dob', 'pid'):
            iv = row.get(f'{mode}_interval')
            row.setdefault(f'{mode}_refined', [])
            if iv is None:
                continue
            lo, hi, _, _, below, above = iv
            if below is not None:
                edges.append([ax, mode, 'lo', lo, below])
            if above is not None:
                edges.append([ax, mode, 'hi', hi, above])
    for _ in range(steps):
        if not edges:
            break
        mids = [(0.5 * (a + b) if min(a, b) == 0.0 else math.sqrt(a * b)) for *_, a, b in edges]
        jobs = [Job(e[1], e[0], float(m)) for e, m in zip(edges, mids)]
        res = simulate(jobs, joint, cg, task, workers, q_bandwidth, progress=progress)
        for e, m, v in zip(edges, mids, res):
            study['axes'][e[0]][f'{e[1]}_refined'].append((m, v.verdict, v.detail))
            if v.stable:
                e[3] = m
            else:
                e[4] = m
    for ax, mode, side, good, bad in edges:
        row = study['axes'][ax]
        lo, hi, lo_open, hi_open, below, above = row[f'{mode}_interval']
        if side == 'lo':
            lo, below = good, bad
        else:
            hi, above = good, bad
        row[f'{mode}_interval'] = (lo, hi, lo_open, hi_open, below, above)


def table_text(study):
    """Table 4.1's layout: per gain, the range guaranteed by the analysis, simulated with the
    DOB and simulated with the plain PID (and the dissertation's, where it gives them)."""
    joint = study['joint']
    ref = TABLE_4_1.get(joint)
    c = study['c']
    lines = [f'Table 4.1 layout, {joint}: C = Table 3.1 initial (Kp {c["kp"]:g}, Kv {c["kv"]:g}, '
             f'Ki {c["ki"]:g}); one gain of C_t varied, the others at C; Q {study["q_bandwidth_hz"]:g}'
             f' Hz; task {study["task"]}',
             f'{"gain":<5}| {"analysis (eq 4.7, guaranteed)":<34}| {"DOB simulated":<34}| '
             f'{"PID simulated":<34}| dissertation DOB / PID']
    for ax, row in study['axes'].items():
        def cell(key):
            return format_interval(row[key]) if key in row else '-'
        diss = ''
        if ref:
            d, p = ref['dob'][ax], ref['pid'][ax]
            fmt = (lambda r: '-' if r == (None, None) else
                   (f'< {r[1]:g}' if r[0] is None else f'{r[0]:g}-{r[1]:g}'))
            diss = f'{fmt(d)} / {fmt(p)}'
        lines.append(f'{LABEL[ax]:<5}| {cell("analysis"):<34}| {cell("dob_interval"):<34}| '
                     f'{cell("pid_interval"):<34}| {diss}')
    return '\n'.join(lines)


def verdict_lines(study):
    lines = []
    for ax, row in study['axes'].items():
        lines.append(f'{LABEL[ax]} [{UNIT[ax]}]:')
        for i, v in enumerate(row['values']):
            a = ('G' if row['guaranteed_continuous'][i] and row['guaranteed_sampled'][i]
                 else '-')
            parts = [f'  {v:<10.4g} analysis {a}']
            for mode in ('dob', 'pid'):
                if mode in row and row[mode][i] is not None:
                    s = row[mode][i]
                    parts.append(f'{mode} {s["verdict"]:<8}' + ('' if s['stable'] else
                                                                f' ({s["detail"][:70]})'))
            lines.append(' | '.join(parts))
    return '\n'.join(lines)


def plot(study, path):
    """The verdicts over the gain axes: one panel per gain, rows analysis / DOB / PID."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    axes = list(study['axes'])
    fig, panels = plt.subplots(len(axes), 1, figsize=(8, 1.9 * len(axes) + 0.6), squeeze=False)
    rows = [('analysis', 'analysis\n(eq 4.7)'), ('dob', 'DOB\nsimulated'),
            ('pid', 'PID\nsimulated')]
    for pa, ax in zip(panels[:, 0], axes):
        row = study['axes'][ax]
        v = np.asarray(row['values'], float)
        pos = v[v > 0]
        zero_x = pos.min() / 10 ** 0.75 if pos.size else 1e-3
        x = np.where(v > 0, v, zero_x)
        for y, (key, _) in enumerate(rows):
            if key == 'analysis':
                ok = np.array(row['guaranteed_continuous']) & np.array(row['guaranteed_sampled'])
            elif f'{key}_stable' in row:
                ok = np.array(row[f'{key}_stable'])
            else:
                continue
            pa.scatter(x[ok], np.full(ok.sum(), y), marker='o', c='tab:green', s=40,
                       label='stable' if y == 0 else None)
            pa.scatter(x[~ok], np.full((~ok).sum(), y), marker='x', c='tab:red', s=40,
                       label='not guaranteed / unstable' if y == 0 else None)
            for val, verdict, _ in row.get(f'{key}_refined', []):      # bisection points
                pa.scatter([val if val > 0 else zero_x], [y], s=14,
                           marker='o' if verdict == 'ok' else 'x',
                           c='tab:green' if verdict == 'ok' else 'tab:red')
        pa.axvline(study['c'][ax], color='0.5', ls=':', lw=1)
        pa.set_xscale('log')
        pa.set_yticks(range(len(rows)), [r[1] for r in rows], fontsize=8)
        pa.set_ylim(-0.6, len(rows) - 0.4)
        pa.set_xlabel(f'{LABEL[ax]}_t [{UNIT[ax]}]' + (' (0 plotted at the left end)'
                                                       if np.any(v == 0) else ''), fontsize=8)
        pa.grid(True, axis='x', which='both', alpha=0.3)
    panels[0, 0].legend(fontsize=7, loc='upper right', ncol=2)
    panels[0, 0].set_title(f'Table 4.1, {study["joint"]}: stable gains (dotted: C, Table 3.1)',
                           fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def truth_revision():
    """git log -1 of the simulator package (which truth the PID side ran on), or ''."""
    import subprocess
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        root = subprocess.run(['git', 'rev-parse', '--show-toplevel'], cwd=here,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        if not root:
            return ''
        return subprocess.run(['git', 'log', '-1', '--format=%h %ad %s', '--date=iso',
                               '--', 'ros2_ws/src/flexbot_sim'], cwd=root, capture_output=True,
                              text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


# ---- --serve: the check_dob service from this node ----------------------------------------------
def serve(args=None):
    import rclpy
    from flexbot_msgs.srv import CheckDob, GetGains
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.callback_groups import ReentrantCallbackGroup
    from .dob_service import fill_response
    rclpy.init(args=args)
    node = rclpy.create_node('dob_range')
    group = ReentrantCallbackGroup()
    gains_cli = node.create_client(GetGains, '/flexbot/servo/get_gains', callback_group=group)

    def servo_gains():
        if not gains_cli.service_is_ready():
            return None
        fut = gains_cli.call_async(GetGains.Request())
        end = time.monotonic() + 2.0
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.005)
        if not fut.done():
            gains_cli.remove_pending_request(fut)
            return None
        r = fut.result()
        # in DOB mode get_gains returns C_t: C is then not known here
        if not r.success or 'C_t' in r.message:
            return None
        return list(r.gains)

    def on_check(request, response):
        fill_response(request, response,
                      servo_gains=servo_gains() if _all_zero(request.baseline_gains) else None)
        node.get_logger().info(response.message)
        return response

    node.create_service(CheckDob, '/flexbot/tuning/check_dob', on_check, callback_group=group)
    node.get_logger().info('serving /flexbot/tuning/check_dob')
    ex = MultiThreadedExecutor(num_threads=2)
    ex.add_node(node)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _all_zero(g):
    return not (g.kp or g.kv or g.ki)


# ---- command line --------------------------------------------------------------------------------
def parse_args(argv):
    ap = argparse.ArgumentParser(prog='dob_range', description=__doc__.splitlines()[0])
    ap.add_argument('--joint', default='joint_4', help='joint_1 ... joint_6 (default joint_4)')
    ap.add_argument('--axes', default='kp,kv,ki', help='gains to vary, e.g. kp,kv')
    ap.add_argument('--per-decade', type=float, default=2.0, help='grid points per decade')
    for ax in AXES:
        lo, hi = DEFAULT_GRID[ax]
        ap.add_argument(f'--{ax}-decades', type=float, nargs=2, metavar=('LO', 'HI'),
                        default=None, help=f'decades below/above C (default {lo:g} {hi:g})')
    ap.add_argument('--workers', type=int, default=2, help='parallel stacks (processes)')
    ap.add_argument('--task', default=None, help='task (default arc:<joint>)')
    ap.add_argument('--q-bandwidth', type=float, default=20.0, help='Q of eq 4.11 [Hz]')
    ap.add_argument('--refine', type=int, default=3,
                    help='bisections of each end of the simulated ranges (default 3)')
    ap.add_argument('--no-confirm', action='store_true',
                    help='do not repeat the not-stable iterations on fresh stacks')
    ap.add_argument('--no-sim', action='store_true', help='analysis only')
    ap.add_argument('--no-pid', action='store_true', help='skip the PID iterations')
    ap.add_argument('--out', default=None,
                    help='plot path (default docs/figures/table_4_1_<joint>.png)')
    ap.add_argument('--json', default=None, help='also write the study as JSON')
    ap.add_argument('--quiet', action='store_true')
    ap.add_argument('--serve', action='store_true',
                    help='serve /flexbot/tuning/check_dob instead of running the study')
    args, ros_args = ap.parse_known_args(argv)
    from .dob_service import JOINT_NAMES
    if args.joint not in JOINT_NAMES:
        ap.error(f'unknown joint {args.joint!r}; known: {", ".join(JOINT_NAMES)}')
    axes = tuple(a.strip() for a in args.axes.split(',') if a.strip())
    if not axes or any(a not in AXES for a in axes):
        ap.error(f'--axes must name some of {",".join(AXES)}, got {args.axes!r}')
    args.axes = axes
    if not (math.isfinite(args.per_decade) and args.per_decade > 0):
        ap.error('--per-decade must be > 0')
    if args.workers < 1:
        ap.error('--workers must be >= 1')
    if not (math.isfinite(args.q_bandwidth) and 0 < args.q_bandwidth <= 500.0):
        ap.error('--q-bandwidth must be in (0, 500] Hz (a quarter of the 2 kHz rate)')
    return args, ros_args


def _default_figure(joint):
    here = os.path.dirname(os.path.abspath(__file__))
    for up in range(2, 7):          # the repository's docs/figures when run from the tree
        root = os.path.abspath(os.path.join(here, *(['..'] * up)))
        if os.path.isdir(os.path.join(root, 'docs', 'figures')):
            return os.path.join(root, 'docs', 'figures', f'table_4_1_{joint}.png')
    return os.path.join(os.getcwd(), f'table_4_1_{joint}.png')


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    args, ros_args = parse_args(argv)
    if args.serve:
        return serve(['dob_range'] + ros_args)
    log = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    decades = {ax: tuple(getattr(args, f'{ax}_decades')) for ax in AXES
               if getattr(args, f'{ax}_decades') is not None}
    count = [0]

    def progress(job, v):
        count[0] += 1
        log(f'  [{count[0]}] {job.mode} {LABEL[job.axis]}={job.value:.4g}: {v.verdict}'
            + ('' if v.stable else f' ({v.detail[:90]})'))
    if not args.no_sim:
        from flexbot_runtime.orphans import describe
        from .stack_runner import base_domain_id, foreign_domains
        base = base_domain_id()
        busy = foreign_domains(base, args.workers)
        if busy:
            print(f'dob_range: ROS domain(s) {", ".join(map(str, sorted(busy)))} of this '
                  f'study\'s {args.workers} ({base}..{base + args.workers - 1}) already have '
                  f'FlexBot nodes ({"; ".join(describe(v) for v in busy.values())}); their '
                  f'services would answer the study\'s calls. Stop them, or set ROS_DOMAIN_ID '
                  f'to the first of {args.workers} free domains', file=sys.stderr)
            return 2
    truth = truth_revision()
    log(f'dob_range {args.joint}: truth (flexbot_sim) at {truth or "unknown revision"}')
    study = run_study(args.joint, args.axes, args.per_decade, decades, args.workers, args.task,
                      args.q_bandwidth, simulate_pid=not (args.no_sim or args.no_pid),
                      simulate_dob=not args.no_sim, progress=progress,
                      refine=max(0, args.refine), confirm=not args.no_confirm)
    study['truth_revision'] = truth
    log(verdict_lines(study))
    print(table_text(study))
    for mode, ax, val, runs in study['inconsistent']:
        print(f'not repeatable: {mode} {LABEL[ax]}={val:.4g}: runs {", ".join(runs)}')
    print(f'{study["iterations"]} iterations on {args.workers} stack(s) in '
          f'{study["simulation_seconds"]:.1f} s wall; analysis {study["analysis_seconds"]:.1f} s')
    path = plot(study, args.out or _default_figure(args.joint))
    print(f'plot: {path}')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(study, f, indent=1)
        print(f'json: {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
