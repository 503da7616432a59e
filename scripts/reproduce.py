"""Regenerate every table of the reproduction (see scripts/reproduce) as independent jobs.

Each job is one of the project's table scripts (identification_table, table_3_1,
compare_tuners, dob_range, stable_ranges, shaping_table) for one joint or case, run as its own
process tree on a ROS domain of its own (one per job slot: the first ``--jobs`` domains from
``--domain`` up that no demo or other reproduce holds and on which no FlexBot node lives (a
graph query: a stack left by a killed run is skipped with a log line), each held by the lock file
/tmp/flexbot-demo-domain-<id>.lock that scripts/demo.py takes too; the job's stack is told its
domain by ROS_DOMAIN_ID / FLEXBOT_ID_DOMAIN / --domain), so ``--jobs N`` of them run at once
(default: one per CPU) without seeing each other; every job is deterministic for its seeds, so a
parallel run gives the same results as a serial one (tests/test_reproduce.py checks it).

``--quick`` shortens every job honestly (``--list`` shows what it adds: ESC 22 iterations, the
fewest its gradient filter allows, instead of 65; one seed, a 30 s sweep and 8 sine-by-sine
tones, the fewest the fit takes; dob_range on Kv only, one point per decade, no bisection or
repeats; stable ranges to 50 % instead of 10 % without the table-gain checks; 2 ILC
iterations and no square) for a check of the whole chain, not for the numbers.

Output in ``--out`` (default out/reproduce): per job a folder with stdout.txt, stderr.txt, its
figures and, for the jobs that write one, its results as JSON; ``index.html`` (a section per
job with the tables it printed and its figures) and ``report.json`` (per job: status, wall
time, the tables' lines, the results JSON, the memory figures).

Memory: while a job runs, every process of its tree (the script and whatever it starts: stack
processes, dob_range's workers) is sampled from /proc every second: RSS, and VmHWM (the peak).
Per job the summary gives the peak RSS of its largest process, and for each long-lived process
(alive for >= 50 % of the job: the script and the composed stack of the job) its RSS at start
(the first sample after min(20 s, half its life): imports done and the stack built) and at
the end, the growth between them; report.json keeps the samples (decimated).
"""
import argparse
import fcntl
import glob
import json
import queue
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from flexbot_runtime.orphans import die_with_parent

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PY = sys.executable
DOMAIN_MAX = 232          # ROS 2's largest domain id (on Linux 0..101 keep off the ephemeral ports)


def jobs():
    """name -> dict(argv, quick (options appended by --quick; argparse takes the last),
    source in the dissertation, result (the job's JSON, relative to its folder, or None)).
    '{dir}' is the job's folder, '{domain}' its ROS domain."""
    j = {}
    for k in range(1, 7):
        j[f'identification_j{k}'] = dict(
            argv=[PY, 'scripts/identification_table.py', '--joints', str(k), '--fig-dir',
                  '{dir}', '--record-dir', '{dir}/record'],
            quick=['--seeds', '0', '--duration', '30', '--sbs', '2', '3', '4.5', '6', '8', '10',
                   '13', '17'],
            source='Table 2.1, Figs 2.9-2.14, 3.6-3.8 (sec 2.5)', result=None)
    for k in range(1, 7):
        j[f'table_3_1_j{k}'] = dict(
            argv=[PY, 'scripts/table_3_1.py', '--joints', str(k), '--out', '{dir}',
                  '--domain', '{domain}'],
            quick=['--iterations', '22'], source='Table 3.1, Figs 3.9-3.14 (sec 3.7)',
            result=None)
    j['compare_tuners_j1'] = dict(
        argv=[PY, 'scripts/compare_tuners.py', '--joint', '1', '--out', '{dir}', '--domain',
              '{domain}'],
        quick=['--iterations', '22'], source='sec 3.7 vs Optuna TPE, CMA-ES, Nelder-Mead, SPSA',
        result=None)
    for k in (4, 1, 2, 3, 5, 6):          # issue 13 item 4: all six joints, J4 first
        j[f'table_4_1_j{k}'] = dict(
            argv=['ros2', 'run', 'flexbot_tuning', 'dob_range', '--joint', f'joint_{k}',
                  '--workers', '1', '--out', '{dir}/table_4_1.png', '--json',
                  '{dir}/table_4_1.json'],
            quick=['--axes', 'kv', '--per-decade', '1', '--refine', '0', '--no-confirm'],
            source='Table 4.1 (sec 4.4)', result='table_4_1.json')
    for k in range(1, 7):
        j[f'stable_ranges_j{k}'] = dict(
            argv=[PY, 'scripts/stable_ranges.py', '--joints', str(k), '--json',
                  '{dir}/stable_ranges.json'],
            quick=['--no-tables', '--tolerance', '0.5'],
            source="the truth's gain limits (sec 3.7, Table 4.1 row 2)",
            result='stable_ranges.json')
    j['shaping'] = dict(argv=[PY, 'scripts/shaping_table.py', '--out', '{dir}'],
                        quick=['--ilc', '2', '--skip-square'],
                        source='ch. 5: Figs 5.4-5.11, 5.16-5.19, ZV/ZVD baselines', result=None)
    return j


# ---- memory of a job's process tree ----------------------------------------------------------
def _proc_tree():
    """{ppid: [pid, ...]} of every process now."""
    kids = {}
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            with open(f'/proc/{d}/stat', 'rb') as f:
                data = f.read()
        except OSError:
            continue
        fields = data[data.rindex(b')') + 2:].split()
        kids.setdefault(int(fields[1]), []).append(int(d))
    return kids


def _status_kb(pid):
    """(VmRSS, VmHWM) in kB, or None when the process is gone (or a zombie)."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii', errors='replace') as f:
            text = f.read()
    except OSError:
        return None
    vals = {}
    for line in text.splitlines():
        if line.startswith(('VmRSS:', 'VmHWM:')):
            vals[line[:5]] = int(line.split()[1])
    if 'VmRSS' not in vals:
        return None
    return vals['VmRSS'], vals.get('VmHWM', vals['VmRSS'])


def _cmd(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            parts = [p.decode(errors='replace') for p in f.read().split(b'\0') if p]
    except OSError:
        return '?'
    parts = [os.path.basename(p) if i < 2 else p for i, p in enumerate(parts)]
    return ' '.join(parts)[:120]


class MemoryMonitor:
    """Samples the process trees of the registered roots every ``period`` s (one thread)."""

    def __init__(self, period=1.0):
        self.period = period
        self.roots = {}          # root pid -> {pid: record}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name='rss-monitor')
        self._thread.start()

    def watch(self, root):
        with self._lock:
            self.roots[root] = {}
        self.sample()

    def release(self, root):
        """The records of ``root``'s tree (call after its last process ended)."""
        with self._lock:
            return self.roots.pop(root, {})

    def sample(self):
        with self._lock:
            roots = list(self.roots)
        if not roots:
            return
        kids = _proc_tree()
        now = time.monotonic()
        for root in roots:
            todo, seen = [root], []
            while todo:
                p = todo.pop()
                seen.append(p)
                todo.extend(kids.get(p, ()))
            for pid in seen:
                st = _status_kb(pid)
                if st is None:
                    continue
                with self._lock:
                    recs = self.roots.get(root)
                    if recs is None:
                        break
                    rec = recs.get(pid)
                    if rec is None:
                        rec = recs[pid] = {'pid': pid, 'samples': []}
                    rec['cmd'] = _cmd(pid)        # the last one: after any exec
                    rec['samples'].append((now, st[0] / 1024.0))
                    rec['hwm_mb'] = max(rec.get('hwm_mb', 0.0), st[1] / 1024.0)

    def _run(self):
        while not self._stop.wait(self.period):
            try:
                self.sample()
            except Exception as exc:  # noqa: BLE001 - a sampling hiccup must not end the run
                print(f'[reproduce] memory sample failed: {exc}', file=sys.stderr)

    def close(self):
        self._stop.set()
        self._thread.join(5.0)


def memory_summary(records, job_wall):
    """Per process: RSS at start/end, peak (VmHWM), life; long-lived ones flagged."""
    out = []
    for rec in sorted(records.values(), key=lambda r: r['samples'][0][0]):
        s = rec['samples']
        t0, life = s[0][0], s[-1][0] - s[0][0]
        warm = min(20.0, 0.5 * life)
        start = next(rss for t, rss in s if t - t0 >= warm)
        step = max(1, len(s) // 200)
        out.append({'pid': rec['pid'], 'cmd': rec['cmd'], 'life_s': round(life, 1),
                    'long_lived': life >= 0.5 * job_wall,
                    'rss_start_mb': round(start, 1), 'rss_end_mb': round(s[-1][1], 1),
                    'growth_mb': round(s[-1][1] - start, 1),
                    'peak_mb': round(rec.get('hwm_mb', max(r for _, r in s)), 1),
                    'samples': [(round(t - t0, 1), round(r, 1)) for t, r in s[::step]]})
    return out


# ---- running the jobs --------------------------------------------------------------------------
_running = {}          # job name -> Popen (for Ctrl-C)
_running_lock = threading.Lock()
_stopping = threading.Event()


def foreign_nodes(domains):
    """{domain: [FlexBot nodes / services]} on those of ``domains`` where any lives now (a
    graph query in a child process: rclpy stays out of this one)."""
    proc = subprocess.run([PY, '-m', 'flexbot_runtime.orphans', *map(str, domains)],
                          capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        raise SystemExit(f'reproduce: the domain check failed: {proc.stderr[-800:]}')
    return {int(k): v for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items()}


def lock_domains(first, n, check=True):
    """The first ``n`` ROS domains from ``first`` up whose lock file
    /tmp/flexbot-demo-domain-<id>.lock (scripts/demo.py's) nobody holds and on which no FlexBot
    node lives (``check``: a stack no run holds, e.g. one left by a killed run, would answer
    the jobs' calls), each locked: [(domain, open lock file)]; SystemExit when they run out."""
    held, d = [], first
    while len(held) < n:
        new = []
        while len(held) + len(new) < n:
            if d > DOMAIN_MAX:
                for _, fh in held + new:
                    fh.close()
                raise SystemExit(f'reproduce: not {n} free ROS domains in {first}..{DOMAIN_MAX}')
            fh = open(f'/tmp/flexbot-demo-domain-{d}.lock', 'w')
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.close()
            else:
                new.append((d, fh))
            d += 1
        foreign = foreign_nodes([dom for dom, _ in new]) if check else {}
        for dom, fh in new:
            if dom in foreign:
                print(f'[reproduce] skipping ROS domain {dom}: FlexBot nodes no run holds '
                      f'already live on it ({", ".join(foreign[dom][:4])}; a stack left by a '
                      'killed run?)', flush=True)
                fh.close()
            else:
                held.append((dom, fh))
    return held


def run_job(name, spec, job_dir, domains, quick, monitor):
    """One job on a domain taken from the queue ``domains`` (given back at the end)."""
    domain = domains.get()
    try:
        return _run_job(name, spec, job_dir, domain, quick, monitor)
    finally:
        domains.put(domain)


def _run_job(name, spec, job_dir, domain, quick, monitor):
    os.makedirs(job_dir, exist_ok=True)
    argv = spec['argv'] + (spec['quick'] if quick else [])
    argv = [a.replace('{dir}', job_dir).replace('{domain}', str(domain)) for a in argv]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), FLEXBOT_ID_DOMAIN=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', MPLBACKEND='Agg',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    t0 = time.monotonic()
    with open(os.path.join(job_dir, 'stdout.txt'), 'w') as out, \
            open(os.path.join(job_dir, 'stderr.txt'), 'w') as err, _running_lock:
        if _stopping.is_set():
            raise RuntimeError('stopped before it started')
        # SIGTERM to the job when this process dies (SIGKILL too): no stack outlives reproduce
        # (the pool's threads, which start the jobs, live until every job has ended)
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=die_with_parent())
        _running[name] = proc
    monitor.watch(proc.pid)
    try:
        _, status, usage = os.wait4(proc.pid, 0)
    finally:
        with _running_lock:
            _running.pop(name, None)
    rc = os.waitstatus_to_exitcode(status)
    wall = time.monotonic() - t0
    # the tree's processes that outlived the script (none should) end with it
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    mem = memory_summary(monitor.release(proc.pid), wall)
    return {'name': name, 'argv': argv, 'domain': domain, 'rc': rc, 'wall_s': round(wall, 1),
            'peak_rss_rusage_mb': round(usage.ru_maxrss / 1024.0, 1),
            'peak_rss_mb': max([m['peak_mb'] for m in mem] + [usage.ru_maxrss / 1024.0]),
            'processes': mem}


def _group_alive(pgid):
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stop_running(grace=10.0):
    """SIGINT to every running job's process group (the jobs finish their records and stacks),
    SIGKILL after ``grace`` s; no job starts after this."""
    with _running_lock:
        _stopping.set()
        procs = list(_running.values())
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    end = time.monotonic() + grace
    while time.monotonic() < end and any(_group_alive(p.pid) for p in procs):
        time.sleep(0.1)
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def tables_of(text):
    """The table lines a job printed (markdown rows, dob_range's 'gain | ...' layout)."""
    return [line.rstrip() for line in text.splitlines() if '|' in line
            and not line.startswith('[')]


TIMING_KEYS = ('seconds', 'wall', 'elapsed', 'workers')


def measured(obj):
    """A job's results without its timings (keys naming seconds/wall/elapsed, and the
    number of workers): what a parallel run must reproduce exactly."""
    if isinstance(obj, dict):
        return {k: measured(v) for k, v in obj.items()
                if not any(t in k.lower() for t in TIMING_KEYS)}
    if isinstance(obj, (list, tuple)):
        return [measured(v) for v in obj]
    return obj


def _label(cmd):
    """A short name of a process from its command line."""
    words = cmd.split()
    if 'resource_tracker' in cmd:
        return 'mp-resource-tracker'
    if 'multiprocessing' in cmd:
        return 'mp-worker'
    if len(words) > 3 and words[1] == 'ros2' and words[2] == 'run':
        return words[4] if len(words) > 4 else words[3]
    rest = [w for w in words[1:] if not w.startswith('-')]
    return os.path.basename(rest[0]) if rest else (words[0] if words else '?')


def _rss_line(r):
    long = [m for m in r['processes'] if m['long_lived']]
    s = ', '.join(f'{_label(m["cmd"])} {m["rss_start_mb"]:.0f}->{m["rss_end_mb"]:.0f} MB'
                  for m in long)
    return f'peak RSS {r["peak_rss_mb"]:5.0f} MB' + (f'; long-lived RSS start->end: {s}'
                                                       if s else '')


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                    help='jobs at once (default one per CPU)')
    ap.add_argument('--only', nargs='+', default=None, help='job names (see --list)')
    ap.add_argument('--list', action='store_true', help='list the jobs and exit')
    ap.add_argument('--quick', action='store_true',
                    help='shortened jobs (fewer iterations / seeds / grid points)')
    ap.add_argument('--out', default=os.path.join(ROOT, 'out', 'reproduce'),
                    help='output folder (replaced; must be empty or a previous report)')
    ap.add_argument('--domain', type=int, default=30,
                    help='first ROS_DOMAIN_ID to use: the jobs run on the first --jobs free '
                    f'ones from there (<= {DOMAIN_MAX})')
    return ap.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    all_jobs = jobs()
    if args.list:
        for name, spec in all_jobs.items():
            print(f'{name:20s} {spec["source"]}\n    {" ".join(spec["argv"])}\n'
                  f'    --quick adds: {" ".join(spec["quick"])}')
        return 0
    names = list(all_jobs) if args.only is None else list(dict.fromkeys(args.only))
    unknown = [n for n in names if n not in all_jobs]
    if unknown:
        print(f'reproduce: unknown jobs {unknown}; --list shows them', file=sys.stderr)
        return 2
    if args.jobs < 1:
        print('reproduce: --jobs must be >= 1', file=sys.stderr)
        return 2
    slots = min(args.jobs, len(names))
    if args.domain < 0 or args.domain + slots - 1 > DOMAIN_MAX:
        print(f'reproduce: {slots} jobs at once need domains {args.domain}..'
              f'{args.domain + slots - 1}; --domain must leave them within 0..{DOMAIN_MAX}',
              file=sys.stderr)
        return 2
    out = os.path.abspath(args.out)
    if os.path.isdir(out) and os.listdir(out) and not os.path.exists(
            os.path.join(out, 'report.json')):
        print(f'reproduce: {out} is not empty and holds no earlier report (report.json); '
              'give an empty or new --out', file=sys.stderr)
        return 2
    if os.path.exists(out) and not os.path.isdir(out):
        print(f'reproduce: {out} is not a folder', file=sys.stderr)
        return 2
    held = lock_domains(args.domain, slots)
    domains = queue.Queue()
    for d, _ in held:
        domains.put(d)
    if os.path.isdir(out):
        shutil.rmtree(out)
    os.makedirs(out)
    t0 = time.monotonic()
    self_start = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f'[reproduce] {len(names)} jobs{" (quick)" if args.quick else ""}, {slots} at '
          f'once on ROS domains {" ".join(str(d) for d, _ in held)}, into {out}', flush=True)
    monitor = MemoryMonitor()
    results = {}
    with ThreadPoolExecutor(max_workers=slots) as pool:
        futures = {pool.submit(run_job, n, all_jobs[n], os.path.join(out, n), domains,
                               args.quick, monitor): n for n in names}
        try:
            for f in futures:
                r = f.result()
                results[r['name']] = r
                print(f'[reproduce] {r["name"]:20s} '
                      f'{"ok" if r["rc"] == 0 else "FAILED rc " + str(r["rc"])} in '
                      f'{r["wall_s"]:6.0f} s, {_rss_line(r)}  ({len(results)}/{len(names)}, '
                      f'{time.monotonic() - t0:.0f} s)', flush=True)
        except KeyboardInterrupt:
            print('[reproduce] Ctrl-C: the running jobs are stopped', file=sys.stderr)
            for f in futures:
                f.cancel()
            stop_running()
            monitor.close()
            return 130
    monitor.close()
    for _, fh in held:
        fh.close()
    from flexbot_tuning.report import Section, write_report
    sections, report = [], []
    for name in names:
        r = results[name]
        spec = all_jobs[name]
        job_dir = os.path.join(out, name)
        text = open(os.path.join(job_dir, 'stdout.txt'), encoding='utf-8',
                    errors='replace').read()
        figs = sorted(os.path.relpath(p, out) for p in glob.glob(
            os.path.join(job_dir, '**', '*.png'), recursive=True))
        tables = tables_of(text)
        res = None
        if spec['result'] and os.path.exists(os.path.join(job_dir, spec['result'])):
            with open(os.path.join(job_dir, spec['result']), encoding='utf-8') as fh:
                res = json.load(fh)
        status = 'ok' if r['rc'] == 0 else f'failed: exit code {r["rc"]} (see {name}/stderr.txt)'
        sections.append(Section(name, spec['source'], figures=figs[:16],
                                notes=('\n'.join(tables) or text[-2000:]) + '\n\n' +
                                _rss_line(r), wall_time=r['wall_s'], status=status))
        report.append(dict(r, source=spec['source'], status=status, tables=tables,
                           results=res, figures=figs))
    wall = time.monotonic() - t0
    self_end = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    meta = {'jobs at once': slots, 'quick': args.quick,
            'wall time': f'{wall:.0f} s', 'load average at the end': ' '.join(
                f'{x:.2f}' for x in os.getloadavg()),
            'peak RSS per job [MB]': ', '.join(
                f'{n} {results[n]["peak_rss_mb"]:.0f}' for n in names),
            'reproduce itself, peak RSS at start / end [MB]': f'{self_start:.0f} / {self_end:.0f}'}
    index = write_report(out, sections, title='FlexBot: every table of the reproduction',
                         meta=meta)
    with open(os.path.join(out, 'report.json'), 'w', encoding='utf-8') as fh:
        json.dump({'meta': meta, 'jobs': report}, fh, indent=1)
    print('[reproduce] memory (RSS of each job\'s long-lived processes at start -> end, '
          'growth; peak):')
    for name in names:
        for m in results[name]['processes']:
            if m['long_lived']:
                print(f'  {name:20s} {m["cmd"][:60]:60s} {m["rss_start_mb"]:6.0f} -> '
                      f'{m["rss_end_mb"]:6.0f} MB ({m["growth_mb"]:+.0f}), peak '
                      f'{m["peak_mb"]:.0f} MB over {m["life_s"]:.0f} s')
    print(f'[reproduce] reproduce itself: peak RSS {self_start:.0f} MB at start, '
          f'{self_end:.0f} MB at the end; {wall:.0f} s wall; load average '
          f'{meta["load average at the end"]}')
    print(f'[reproduce] report {index} and report.json')
    return 0 if all(r['rc'] == 0 for r in results.values()) else 1


if __name__ == '__main__':
    sys.exit(main())
