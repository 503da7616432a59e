"""flexbot_runtime.spinning: CPU pinning of a process (the nodes' cpu_affinity parameter)."""
import os
import threading

import pytest

from flexbot_runtime.spinning import set_cpu_affinity


@pytest.fixture
def restore_affinity():
    before = os.sched_getaffinity(0)
    yield before
    os.sched_setaffinity(0, before)
    for tid in os.listdir('/proc/self/task'):
        try:
            os.sched_setaffinity(int(tid), before)
        except OSError:
            pass


def test_pins_every_thread_of_the_process(restore_affinity):
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()                                   # a thread that exists before the pinning
    try:
        cpu = min(restore_affinity)
        assert set_cpu_affinity([cpu]) == {cpu}
        assert os.sched_getaffinity(t.native_id) == {cpu}
        assert os.sched_getaffinity(0) == {cpu}
    finally:
        stop.set()
        t.join()


def test_empty_leaves_the_affinity_alone(restore_affinity):
    assert set_cpu_affinity([]) == set(restore_affinity)
    assert os.sched_getaffinity(0) == restore_affinity


def test_cpus_that_do_not_exist_are_refused_and_nothing_changes(restore_affinity):
    n = os.cpu_count()
    with pytest.raises(ValueError, match=f'no CPU \\[{n}\\]'):
        set_cpu_affinity([0, n])
    with pytest.raises(ValueError, match='no CPU'):
        set_cpu_affinity([-3])
    assert os.sched_getaffinity(0) == restore_affinity
