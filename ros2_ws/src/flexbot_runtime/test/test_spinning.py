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


def _test_domain():
    """A domain of the range FLEXBOT_TEST_DOMAINS gives ('FIRST-LAST'; else 10..99)."""
    import random
    first, _, last = (os.environ.get('FLEXBOT_TEST_DOMAINS') or '10-99').partition('-')
    return random.randint(int(first), int(last or first))


def test_spin_until_shutdown_holds_no_callback_per_dispatch():
    """Issue 15 item 5: the SingleThreadedExecutor adds a done callback to the future it spins
    on for every callback it runs; one future kept for the whole spin held them all (the
    composed stack grew by ~170 lambdas a second).  Futures alive after a run of 1 ms timer
    callbacks must hold no more callbacks than one slice dispatches."""
    import weakref

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from flexbot_runtime.spinning import spin_until_shutdown
    seen = []

    class Spy(SingleThreadedExecutor):
        def spin_until_future_complete(self, future, timeout_sec=None):
            seen.append(weakref.ref(future))
            return super().spin_until_future_complete(future, timeout_sec)

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=_test_domain())
    try:
        node = rclpy.create_node('spin_leak_probe', context=ctx)
        ticks = [0]
        node.create_timer(0.001, lambda: ticks.__setitem__(0, ticks[0] + 1))
        ex = Spy(context=ctx)
        ex.add_node(node)
        t = threading.Thread(target=spin_until_shutdown, args=(ex, ctx, 0.1), daemon=True)
        t.start()
        threading.Event().wait(2.0)
        rclpy.shutdown(context=ctx)
        t.join(5.0)
        assert not t.is_alive()
        alive = [f for f in (r() for r in seen) if f is not None]
        held = sum(len(f._callbacks) for f in alive)
        assert ticks[0] > 200, f'only {ticks[0]} timer callbacks ran in 2 s'
        assert len(seen) >= 10          # 0.1 s slices over 2 s
        # one slice runs ~1/20 of the callbacks; the old single future held every one of them
        assert held < 0.25 * ticks[0], f'{held} done callbacks held after {ticks[0]} callbacks'
        ex.shutdown()
        node.destroy_node()
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
