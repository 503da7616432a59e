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


# --- start_or_exit_code: the start policy of every node process ------------------------------

class _Node:
    def __init__(self, name, order):
        self.name, self.order = name, order

    def destroy_node(self):
        self.order.append(self.name)


@pytest.fixture
def rclpy_up():
    import rclpy
    rclpy.init()
    yield rclpy
    rclpy.try_shutdown()


def test_start_returns_what_was_built_and_leaves_rclpy_up(rclpy_up):
    from flexbot_runtime.spinning import start_or_exit_code
    order = []
    result, code = start_or_exit_code(lambda built: built.append(_Node('a', order)) or 'x', 't')
    assert (result, code) == ('x', None)
    assert order == [] and rclpy_up.ok()


def _build_then(exc, order, shutdown=False):
    def build(built):
        built.append(_Node('first', order))
        built.append(_Node('second', order))
        if shutdown:
            import rclpy
            rclpy.shutdown()                   # what SIGTERM does to the context
        raise exc
    return build


def test_a_bad_parameter_exits_2_destroying_the_nodes_newest_first(rclpy_up):
    from flexbot_runtime.spinning import start_or_exit_code
    order = []
    assert start_or_exit_code(_build_then(ValueError('rate must be > 0'), order), 't') == \
        (None, 2)
    assert order == ['second', 'first']
    assert not rclpy_up.ok()


def test_a_shutdown_while_starting_exits_0_even_when_the_next_node_raises(rclpy_up):
    from flexbot_runtime.spinning import start_or_exit_code
    order = []
    # the next node on a shut-down context raises some error; the shutdown decides: exit 0
    build = _build_then(RuntimeError('context is not valid'), order, shutdown=True)
    assert start_or_exit_code(build, 't') == (None, 0)
    assert order == ['second', 'first']


def test_an_unexpected_error_is_raised_after_the_clean_up(rclpy_up):
    from flexbot_runtime.spinning import start_or_exit_code
    order = []
    with pytest.raises(RuntimeError, match='boom'):
        start_or_exit_code(_build_then(RuntimeError('boom'), order), 't')
    assert order == ['second', 'first'] and not rclpy_up.ok()


def test_a_callers_own_failure_is_a_fatal_exit_2(rclpy_up):
    from flexbot_runtime.spinning import start_or_exit_code
    order = []
    code = start_or_exit_code(_build_then(LookupError('no such component'), order), 't',
                              running=lambda e: str(e) if isinstance(e, LookupError) else None)
    assert code == (None, 2) and order == ['second', 'first']


def test_a_parameter_of_the_wrong_type_exits_2(rclpy_up):
    from rclpy.exceptions import InvalidParameterTypeException
    from rclpy.parameter import Parameter

    from flexbot_runtime.spinning import start_or_exit_code
    order = []
    exc = InvalidParameterTypeException(Parameter('rate', value='fast'), 'DOUBLE')
    assert start_or_exit_code(_build_then(exc, order), 't') == (None, 2)
    assert order == ['second', 'first']
