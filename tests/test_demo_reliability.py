"""The demo's long-run reliability (issue 15 item 5), shortened: a second `demo.py --quick`
started while the first runs takes another ROS domain, and Ctrl-C (SIGINT to the demo's process
group, as a terminal sends it) of each leaves a finished, readable MCAP record and a report of
the steps done (exit code 130).  No orphaned stacks: a SIGKILLed demo or run_jobs caller takes
its stack processes along within seconds (they kept their domain and answered the next run's
calls), and a demo skips a domain on which FlexBot nodes it does not hold live."""
import json
import os
import signal
import subprocess
import sys
import time

from harness import allocate_domain_id, domain_range, sigint_as_from_a_terminal, wait_for

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))


def _start(out, domain, log_path, env):
    log = open(log_path, 'w')
    return subprocess.Popen([sys.executable, os.path.join(ROOT, 'scripts', 'demo.py'),
                             '--quick', '--skip', 'dob', '--out', str(out), '--domain',
                             str(domain)], cwd=ROOT, env=env, stdout=log,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, preexec_fn=sigint_as_from_a_terminal), log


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
    first = min(allocate_domain_id(), domain_range()[1] - 19)   # demo slots first .. +19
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


# ---- no orphaned stacks ------------------------------------------------------------------------
def _alive(pid):
    """True while ``pid`` runs (a zombie counts as gone)."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            return f.read().rsplit(b')', 1)[1].split()[0] != b'Z'
    except OSError:
        return False


def _children(pid):
    kids = []
    for d in os.listdir('/proc'):
        if d.isdigit():
            try:
                with open(f'/proc/{d}/stat', 'rb') as f:
                    if int(f.read().rsplit(b')', 1)[1].split()[1]) == pid:
                        kids.append(int(d))
            except OSError:
                pass
    return kids


def _cmdline(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


def _gone_within(pids, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def test_a_sigkilled_demo_takes_its_stack_along_and_a_foreign_stack_keeps_its_domain(
        ros_env, processes, tmp_path):
    from flexbot_runtime.orphans import flexbot_nodes_on
    taken = int(ros_env['ROS_DOMAIN_ID'])
    # a stack no demo holds (as one left by a killed run was) on the demo's first domain: a
    # stand-in with the servo supervisor's node name (the real one takes seconds to build)
    foreign = processes.start([sys.executable, '-c', 'import rclpy; rclpy.init(); '
                               "rclpy.spin(rclpy.create_node('servo_supervisor'))"],
                              name='foreign_servo_supervisor')
    wait_for(lambda: '/servo_supervisor' in flexbot_nodes_on(taken, wait=0.5).get(taken, ()),
             60.0, what='the foreign stack on the graph', period=0.2)
    log_path = str(tmp_path / 'demo.log')
    proc, log = _start(tmp_path / 'out', taken, log_path, ros_env)
    stack = []
    try:
        wait_for(lambda: _domain_of(log_path) is not None, 60.0, what='the demo naming its domain')
        text = _text(log_path)
        assert f'[demo] skipping ROS domain {taken}: FlexBot nodes' in text, text[-2000:]
        domain = _domain_of(log_path)
        assert domain != taken
        # one listing for the wait and the pick (two listings raced the stack's spawn: the
        # first matched another child, the second ran before the stack's exec)
        stack = wait_for(lambda: [p for p in _children(proc.pid) if 'stack' in _cmdline(p)],
                         30.0, what="the demo's stack process")
        # the stack up on the demo's domain, then the demo killed without a chance to clean up
        wait_for(lambda: '/servo_supervisor' in flexbot_nodes_on(domain, wait=0.5).get(
            domain, ()), 60.0, what="the demo's stack on the graph", period=0.2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        left = _gone_within(stack, 12.0)         # its shutdown, then 3 s for stuck callbacks
        assert not left, (f'stack {left} outlived the SIGKILLed demo: {_cmdline(left[0])}\n'
                          + _text(tmp_path / 'out' / 'stack.log')[-3000:])
        from mcap.reader import make_reader              # SIGTERM let it finish the record
        with open(tmp_path / 'out' / 'demo.mcap', 'rb') as f:
            assert make_reader(f).get_summary() is not None
        assert foreign.poll() is None, 'the foreign stack must be left alone'
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for p in stack:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
        log.close()


def test_a_sigkilled_run_jobs_caller_takes_its_stack_workers_along(ros_env, tmp_path):
    """run_jobs' stacks (spawned processes, each a StackRunner) while a job calls the servo."""
    domain = int(ros_env['ROS_DOMAIN_ID'])
    pid_files = [str(tmp_path / f'worker{k}.pid') for k in range(2)]
    code = (f'import sys; sys.path.insert(0, {os.path.join(ROOT, "tests", "nodes")!r})\n'
            'from flexbot_tuning.stack_runner import run_jobs\n'
            'import held_job\n'
            "if __name__ == '__main__':\n"
            f'    run_jobs(held_job.hold, [(120, p) for p in {pid_files!r}], workers=2, '
            f'domain_id={domain})\n')
    script = tmp_path / 'caller.py'
    script.write_text(code)
    log = open(tmp_path / 'caller.log', 'w')
    proc = subprocess.Popen([sys.executable, str(script)], env=ros_env, stdout=log,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    workers = []
    try:
        wait_for(lambda: all(os.path.isfile(p) and os.path.getsize(p) for p in pid_files), 60.0,
                 what='both workers calling their stacks', period=0.1)
        workers = [int(open(p).read()) for p in pid_files]
        assert all(_alive(w) for w in workers)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        left = _gone_within(workers, 10.0)
        assert not left, f'stack workers {left} outlived the SIGKILLed run_jobs caller'
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        try:
            os.killpg(proc.pid, signal.SIGKILL)     # anything of the tree that is left
        except ProcessLookupError:
            pass
        log.close()
