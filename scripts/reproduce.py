"""Regenerate every table of the reproduction (see scripts/reproduce) as independent jobs.

Each job is one of the project's table scripts (identification_table, table_3_1,
compare_tuners, dob_range, stable_ranges, shaping_table) for one joint or case, run as its own
process group on a ROS domain of its own, so `--jobs N` of them run at once (default: one per
CPU) without seeing each other; every job is deterministic for its seeds, so a parallel run
prints the same tables as a serial one (tests/test_reproduce.py checks it on a small case).
Each job's output goes to out/reproduce/<job>/ (stdout.txt and its figures); the report page
out/reproduce/index.html has a section per job with the tables it printed (the lines starting
with '|') and its figures. Peak RSS per job is reported (memory flat over the run).
"""
import argparse
import glob
import os
import resource
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PY = sys.executable


def jobs(out):
    """name -> (argv, source in the dissertation, figure globs relative to the job folder)."""
    j = {}
    for k in range(1, 7):
        j[f'identification_j{k}'] = ([PY, 'scripts/identification_table.py', '--joints', str(k)],
                                     'Table 2.1, Figs 2.9-2.14, 3.6-3.8 (sec 2.5)')
        j[f'table_3_1_j{k}'] = ([PY, 'scripts/table_3_1.py', '--joints', str(k), '--out',
                                 '{dir}'], 'Table 3.1, Figs 3.9-3.14 (sec 3.7)')
    j['compare_tuners_j1'] = ([PY, 'scripts/compare_tuners.py', '--joint', '1', '--out', '{dir}'],
                              'sec 3.7 vs Optuna TPE, CMA-ES, Nelder-Mead, SPSA')
    for k in (4, 1, 6):
        j[f'table_4_1_j{k}'] = (['ros2', 'run', 'flexbot_tuning', 'dob_range', '--joint',
                                 f'joint_{k}', '--workers', '1', '--out',
                                 '{dir}/table_4_1.png', '--json', '{dir}/table_4_1.json'],
                                'Table 4.1 (sec 4.4)')
    for k in range(1, 7):
        j[f'stable_ranges_j{k}'] = ([PY, 'scripts/stable_ranges.py', '--joints', str(k)],
                                    'the truth\'s gain limits (sec 3.7, Table 4.1 row 2)')
    j['shaping'] = ([PY, 'scripts/shaping_table.py', '--out', '{dir}'],
                    'ch. 5: Figs 5.4-5.11, 5.16-5.19, ZV/ZVD baselines')
    return j


def run_job(name, argv, job_dir, domain):
    os.makedirs(job_dir, exist_ok=True)
    argv = [a.replace('{dir}', job_dir) for a in argv]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               MPLBACKEND='Agg')
    t0 = time.monotonic()
    with open(os.path.join(job_dir, 'stdout.txt'), 'w') as out, \
            open(os.path.join(job_dir, 'stderr.txt'), 'w') as err:
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=out, stderr=err,
                                start_new_session=True)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
            rc = os.waitstatus_to_exitcode(status)
        except KeyboardInterrupt:
            os.killpg(proc.pid, 2)
            proc.wait()
            raise
    return name, rc, time.monotonic() - t0, usage.ru_maxrss / 1024.0


def tables_of(text):
    return '\n'.join(line for line in text.splitlines() if line.startswith('|'))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                    help='jobs at once (default one per CPU)')
    ap.add_argument('--only', nargs='*', default=None, help='job names (see --list)')
    ap.add_argument('--list', action='store_true', help='list the jobs and exit')
    ap.add_argument('--out', default=os.path.join(ROOT, 'out', 'reproduce'))
    ap.add_argument('--domain', type=int, default=30, help='first ROS_DOMAIN_ID of the jobs')
    args = ap.parse_args()
    out = os.path.abspath(args.out)
    all_jobs = jobs(out)
    if args.list:
        for name, (argv, src) in all_jobs.items():
            print(f'{name:22s} {src}: {" ".join(argv)}')
        return 0
    names = list(all_jobs) if args.only is None else args.only
    unknown = [n for n in names if n not in all_jobs]
    if unknown:
        print(f'reproduce: unknown jobs {unknown}; --list shows them', file=sys.stderr)
        return 2
    if args.jobs < 1:
        print('reproduce: --jobs must be >= 1', file=sys.stderr)
        return 2
    if os.path.isdir(out):
        shutil.rmtree(out)
    os.makedirs(out)
    t0 = time.monotonic()
    print(f'[reproduce] {len(names)} jobs, {args.jobs} at once, into {out}')
    results = {}
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_job, n, all_jobs[n][0], os.path.join(out, n),
                               args.domain + 3 * i) for i, n in enumerate(names)]
        try:
            for f in futures:
                name, rc, wall, rss = f.result()
                results[name] = (rc, wall, rss)
                print(f'[reproduce] {name:22s} {"ok" if rc == 0 else f"FAILED rc {rc}"} in '
                      f'{wall:6.0f} s, peak RSS {rss:6.0f} MB  ({len(results)}/{len(names)}, '
                      f'{time.monotonic() - t0:.0f} s)', flush=True)
        except KeyboardInterrupt:
            print('[reproduce] Ctrl-C: the running jobs are stopped', file=sys.stderr)
            pool.shutdown(cancel_futures=True)
            return 130
    from flexbot_tuning.report import Section, write_report
    sections = []
    for name in names:
        rc, wall, rss = results[name]
        job_dir = os.path.join(out, name)
        text = open(os.path.join(job_dir, 'stdout.txt'), encoding='utf-8',
                    errors='replace').read()
        figs = sorted(os.path.relpath(p, out) for p in glob.glob(
            os.path.join(job_dir, '**', '*.png'), recursive=True))
        sections.append(Section(name, all_jobs[name][1], figures=figs[:16],
                                notes=tables_of(text) or text[-2000:], wall_time=wall,
                                status='ok' if rc == 0 else f'failed: exit code {rc} (see '
                                f'{name}/stderr.txt)'))
    index = write_report(out, sections, title='FlexBot: every table of the reproduction',
                         meta={'jobs at once': args.jobs,
                               'wall time': f'{time.monotonic() - t0:.0f} s',
                               'peak RSS per job [MB]': ', '.join(
                                   f'{n} {results[n][2]:.0f}' for n in names),
                               'self peak RSS [MB]':
                                   f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f}'})
    print(f'[reproduce] report {index}')
    return 0 if all(r[0] == 0 for r in results.values()) else 1


if __name__ == '__main__':
    sys.exit(main())
