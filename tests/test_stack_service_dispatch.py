"""Issue 15: the composed stack must serve the sim's services promptly while the sim steps.

With the direct coupling the sim steps in 4 ms slices of its wall-clock timer on the loop
executor, and the supervisor asks /flexbot/sim/reset at the start of every iteration. On rclpy's
EventsExecutor the request reached the sim's reader within 15 ms but its callback ran 0.03 s to
23 s later, growing over an ESC run (the demo's ESC step: 219 s for 65 iterations instead of
~65 s). The stack's loop executor for the direct coupling is now a waitset executor
(flexbot_runtime.spinning.make_loop_executor).

The timing check measures, in process, the time from the supervisor's reset request to the
sim's reset callback over 20 iterations of arc:joint_1 with the recorder composed, as in the
demo. Measured here on the EventsExecutor (quiet machine, 3 runs of 20): mean 0.09 / 0.05 /
0.002 s, max 0.27 / 0.23 / 0.004 s, so the old executor fails it in most runs, not every run
(the delay grows with load and over longer runs); on the SingleThreadedExecutor mean 0.006-0.011
s, max 0.008-0.018 s.
"""
import time

import numpy as np

from harness import ComposedStack, allocate_domain_id


def test_sim_reset_reaches_the_sim_promptly_over_iterations(ros_env):
    from flexbot_control.servo_core import GAIN_PRESETS
    stack = ComposedStack(allocate_domain_id(), with_recorder=True)
    try:
        assert type(stack._loop_exec).__name__ == 'SingleThreadedExecutor', (
            'the direct coupling must not spin the sim on the EventsExecutor (issue 15)')
        sup = stack.supervisor
        # the servo resets the composed sim in process (ServoSupervisor._reset_direct); the
        # sim's services must still be served promptly to callers over DDS: reset over DDS
        assert sup.loop.direct_robot is stack.sim
        sup.loop.direct_robot = None
        sent, served = [], []
        call = sup._call

        def timed_call(client, request, timeout):
            if client is sup.c_reset:
                sent.append(time.monotonic())
            return call(client, request, timeout)
        sup._call = timed_call
        service = next(s for s in stack.sim.services if s.srv_name == '/flexbot/sim/reset')
        on_reset = service.callback

        def timed_reset(request, response):
            served.append(time.monotonic())
            return on_reset(request, response)
        service.callback = timed_reset
        gains = {k: np.array(v, float) for k, v in GAIN_PRESETS['table_3_1_initial'].items()}
        for _ in range(20):
            reply = stack.iterate('arc:joint_1', gains, return_signals=False)
            assert reply.result.status == 'ok', reply.message
        assert len(sent) == len(served) == 20, (len(sent), len(served))
        delay = np.array(served) - np.array(sent)
        summary = (f'request -> callback: mean {delay.mean():.3f} s, max {delay.max():.3f} s '
                   f'({" ".join(f"{d:.3f}" for d in delay)})')
        assert delay.mean() < 0.04 and delay.max() < 0.5, summary
    finally:
        stack.close()
