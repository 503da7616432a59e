"""A run_jobs job for tests/test_demo_reliability.py: announces its worker's pid on stdout of
the caller (through a file) and keeps calling the stack's get_gains, as a study's job keeps
calling the servo, for ``job`` seconds."""
import os
import time


def hold(runner, job):
    from flexbot_msgs.srv import GetGains
    seconds, pid_file = job
    with open(pid_file, 'w') as f:
        f.write(f'{os.getpid()}\n')
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        runner.call(GetGains, '/flexbot/servo/get_gains', GetGains.Request(), timeout=10.0)
        time.sleep(0.05)
    return 'held'
