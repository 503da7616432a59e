"""scripts/reproduce.py: jobs run in parallel on separate ROS domains give the results of a
serial run (issue 15 item 2), on a small case (--quick: dob_range on J4 over Kv, the stable
Kv range of J5), and every job's memory figures are in the report; bad options change nothing."""
import fcntl
import json
import math
import os
import subprocess
import sys

from harness import domain_range, allocate_domain_id

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SCRIPT = os.path.join(ROOT, 'scripts', 'reproduce.py')
JOBS = ['table_4_1_j4', 'stable_ranges_j5']

sys.path.insert(0, os.path.join(ROOT, 'scripts'))
from reproduce import measured  # noqa: E402


def _run(args, env, timeout=300):
    return subprocess.run([sys.executable, SCRIPT] + args, cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _report(out):
    with open(os.path.join(out, 'report.json'), encoding='utf-8') as f:
        return {j['name']: j for j in json.load(f)['jobs']}


def _values(job):
    """The job's measured values as canonical text (NaN == NaN), without its timings and the
    git revision of the simulator it names."""
    res = measured(job['results'])
    if isinstance(res, dict):
        res.pop('truth_revision', None)
    return json.dumps(res, sort_keys=True), job['tables']


def test_parallel_jobs_give_the_serial_results_and_report_memory(ros_env, tmp_path):
    domain = min(allocate_domain_id(), domain_range()[1] - 3)  # the first free ones from there
    par, ser = str(tmp_path / 'parallel'), str(tmp_path / 'serial')
    runs = {}
    # a demo holding the first domain (its lock file): reproduce leaves it to the demo
    with open(f'/tmp/flexbot-demo-domain-{domain}.lock', 'w') as demo_lock:
        try:
            fcntl.flock(demo_lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:         # a demo holds it indeed: the same check
            pass
        for out, jobs in ((par, '2'), (ser, '1')):
            r = _run(['--quick', '--only', *JOBS, '--jobs', jobs, '--out', out, '--domain',
                      str(domain)], ros_env)
            assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
            runs[out] = _report(out)
            assert domain not in {j['domain'] for j in runs[out].values()}
        assert 'peak RSS' in r.stdout and 'start ->' in r.stdout, r.stdout[-2000:]
    a, b = runs[par], runs[ser]
    assert sorted(a) == sorted(b) == sorted(JOBS)
    assert a['table_4_1_j4']['domain'] != a['stable_ranges_j5']['domain']
    for name in JOBS:
        assert a[name]['status'] == b[name]['status'] == 'ok'
        assert a[name]['results'] is not None, name
        va, vb = _values(a[name]), _values(b[name])
        assert va[0] == vb[0], (name, va[0][:500], vb[0][:500])
        assert va[1] == vb[1] and va[1], name              # the printed tables, non-empty
    # the study itself: the Kv grid of J4 simulated in both modes, C's value stable in both
    kv = a['table_4_1_j4']['results']['axes']['kv']
    assert kv['dob_interval'] is not None and kv['pid_interval'] is not None
    assert len(kv['dob']) == len(kv['values']) >= 3
    assert a['stable_ranges_j5']['results']['scans'][0]['ok_up_to'] >= 0.0025
    for name in JOBS:                                       # memory figures per job
        job = a[name]
        assert 50.0 < job['peak_rss_mb'] < 4000.0, job['peak_rss_mb']
        long = [p for p in job['processes'] if p['long_lived']]
        assert long, job['processes']
        for p in long:
            assert p['rss_start_mb'] > 10.0 and p['rss_end_mb'] > 10.0
            assert p['peak_mb'] >= max(p['rss_start_mb'], p['rss_end_mb']) - 1.0
            assert math.isfinite(p['growth_mb'])
    index = os.path.join(par, 'index.html')
    assert 'stable_ranges_j5' in open(index, encoding='utf-8').read()


def test_bad_options_are_refused_and_change_nothing(tmp_path, ros_env):
    keep = tmp_path / 'mine'
    keep.mkdir()
    (keep / 'notes.txt').write_text('not a report')
    for args, msg in ((['--only', 'no_such_job'], 'unknown jobs'),
                      (['--jobs', '0'], '--jobs must be >= 1'),
                      (['--domain', '232', '--jobs', '2', '--only', *JOBS], 'domain'),
                      (['--out', str(keep), '--only', JOBS[1]], 'not empty')):
        r = _run(args if '--out' in args else args + ['--out', str(keep)], ros_env, 60)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert msg in r.stderr, (args, r.stderr)
        assert (keep / 'notes.txt').read_text() == 'not a report'
        assert sorted(os.listdir(keep)) == ['notes.txt']


def test_list_names_every_table_with_its_quick_options(ros_env):
    r = _run(['--list'], ros_env, 60)
    assert r.returncode == 0, r.stderr
    for name in ['identification_j1', 'table_3_1_j6', 'compare_tuners_j1', 'shaping',
                 'stable_ranges_j1'] + [f'table_4_1_j{k}' for k in range(1, 7)]:
        assert name in r.stdout
    assert r.stdout.count('--quick adds:') == 26
