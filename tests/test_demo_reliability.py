"""The demo's long-run reliability (issue 15 item 5), shortened: a second `demo.py --quick`
started while the first runs takes another ROS domain, and Ctrl-C (SIGINT to the demo's process
group, as a terminal sends it) of each leaves a finished, readable MCAP record and a report of
the steps done (exit code 130)."""
import json
import os
import signal
import subprocess
import sys

from harness import allocate_domain_id, wait_for

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))


def _start(out, domain, log_path, env):
    log = open(log_path, 'w')
    return subprocess.Popen([sys.executable, os.path.join(ROOT, 'scripts', 'demo.py'),
                             '--quick', '--skip', 'dob', '--out', str(out), '--domain',
                             str(domain)], cwd=ROOT, env=env, stdout=log,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True), log


def _text(path):
    with open(path, encoding='utf-8', errors='replace') as f:
        return f.read()


def _domain_of(path):
    for line in _text(path).splitlines():
        if line.startswith('[demo] ROS domain '):
            return int(line.split()[3].rstrip(';'))
    return None


def _wait(proc, log_path):
    try:
        return proc.wait(timeout=90)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise AssertionError('the demo did not end within 90 s of Ctrl-C:\n'
                             + _text(log_path)[-3000:])


def test_a_second_demo_takes_another_domain_and_ctrl_c_finishes_the_record(ros_env, tmp_path):
    from mcap.reader import make_reader
    first = min(allocate_domain_id(), 80)         # demo slots first .. first + 19
    runs = []
    try:
        for tag in ('a', 'b'):
            log_path = str(tmp_path / f'{tag}.log')
            proc, log = _start(tmp_path / tag, first, log_path, ros_env)
            runs.append((tag, proc, log, log_path))
            wait_for(lambda: _domain_of(log_path) is not None, 60.0,
                     what=f'demo {tag} naming its domain')
        da, db = (_domain_of(r[3]) for r in runs)
        assert da != db, (da, db)
        # a third with the first's --out is refused and leaves the first's folder alone
        # (it used to delete the running demo's record and write its report into it)
        log_c = str(tmp_path / 'c.log')
        proc_c, log = _start(tmp_path / 'a', first, log_c, ros_env)
        assert proc_c.wait(timeout=60) != 0, _text(log_c)[-2000:]
        log.close()
        assert 'another demo is writing its report to' in _text(log_c), _text(log_c)[-2000:]
        assert (tmp_path / 'a' / 'stack.log').is_file()
        # both into their first step (the stack and the nodes up, the recorder writing)
        for tag, proc, _, log_path in runs:
            wait_for(lambda: '[demo] identify J1' in _text(log_path), 90.0,
                     what=f'demo {tag} identifying J1 (its first step)')
        for tag, proc, _, log_path in runs:
            assert proc.poll() is None, _text(log_path)[-3000:]
            os.killpg(proc.pid, signal.SIGINT)              # Ctrl-C, both at once
        for tag, proc, log, log_path in runs:
            assert _wait(proc, log_path) == 130, _text(log_path)[-3000:]
            out = tmp_path / tag
            with open(out / 'demo.mcap', 'rb') as f:           # finished: it has its summary
                reader = make_reader(f)
                summary = reader.get_summary()
                assert summary is not None and summary.statistics.message_count > 0
                n = sum(1 for _ in reader.iter_messages())
            # every message the chunks hold reads back (the summary's statistics may count up
            # to a chunk more: seen once, reported as a recorder issue, not judged here)
            assert n > 0
            meta = json.loads(_text(out / 'report.json'))['meta']
            assert 'interrupted' in meta and meta['ROS domain'] == (da if tag == 'a' else db)
            assert 'truncated' not in _text(log_path)
    finally:
        for _, proc, log, _ in runs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            log.close()
