"""Helpers of the tuning scripts (table_3_1.py, bench_tuner.py, compare_tuners.py).

`TuningGraph`: the composed stack as a process (`ros2 run flexbot_control stack --no-recorder`,
its own ROS_DOMAIN_ID, localhost discovery, its own process group, killed at the end) and, in
this process, the tuner node (flexbot_tuning.tuner_node.TunerNode) with an action client and a
ServoClient for the baselines, all on one MultiThreadedExecutor in a thread.
"""
import os
import random
import signal
import subprocess
import sys
import threading
import time


class TuningGraph:
    def __init__(self, domain=None, tuner_params=None, log_path=None, stack_args=()):
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter

        from flexbot_msgs.action import Tune
        from flexbot_runtime.orphans import die_with_parent   # the stack dies with this process
        from flexbot_tuning.tuner_node import ServoClient, TunerNode
        self.domain = int(domain if domain is not None else random.randint(30, 89))
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
        env.pop('ROS_LOCALHOST_ONLY', None)
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
        self.log = open(log_path or os.devnull, 'wb')
        self.proc = subprocess.Popen(['ros2', 'run', 'flexbot_control', 'stack', '--no-recorder',
                                      *stack_args], env=env, stdout=self.log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True, preexec_fn=die_with_parent())
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=self.domain)
        overrides = [Parameter(k, value=v) for k, v in (tuner_params or {}).items()]
        self.tuner = TunerNode(context=self.ctx, parameter_overrides=overrides)
        self.client = rclpy.create_node('tuning_script_client', context=self.ctx)
        self.action = ActionClient(self.client, Tune, '/flexbot/tuning/tune')
        self.servo = ServoClient(self.client, None, call_timeout=60.0, iteration_timeout=300.0,
                                 servo_wait=30.0)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.ctx)
        self.executor.add_node(self.tuner)
        self.executor.add_node(self.client)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        if not self.servo.c_run.wait_for_service(timeout_sec=90.0):
            self.close()
            raise RuntimeError('the stack did not come up within 90 s')
        time.sleep(1.0)

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown
            pass

    @staticmethod
    def wait(future, timeout=None, what='future'):
        end = None if timeout is None else time.monotonic() + timeout
        while not future.done():
            if end is not None and time.monotonic() > end:
                raise TimeoutError(f'timed out waiting for {what}')
            time.sleep(0.01)
        return future.result()

    def tune(self, goal, on_feedback=None, timeout=3600.0):
        """Send a Tune goal and wait; returns (result, wall seconds)."""
        t0 = time.perf_counter()
        handle = self.wait(self.action.send_goal_async(goal, feedback_callback=on_feedback),
                           60.0, 'the goal response')
        if not handle.accepted:
            raise RuntimeError('goal rejected')
        res = self.wait(handle.get_result_async(), timeout, 'the result')
        return res.result, time.perf_counter() - t0

    def close(self):
        try:
            self.executor.shutdown(timeout_sec=2.0)
            self.tuner.destroy_node()
            self.client.destroy_node()
            self.ctx.try_shutdown()
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
                if self.proc.poll() is not None:
                    break
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    pass
            self.log.close()


def load_average() -> str:
    try:
        a = os.getloadavg()
        return f'load average {a[0]:.2f} / {a[1]:.2f} / {a[2]:.2f} on {os.cpu_count()} CPUs'
    except OSError:
        return 'load average unknown'


def progress(prefix):
    def fb(msg):
        f = msg.feedback
        sys.stderr.write(f'\r{prefix} it {f.iteration:3d} cost {f.cost:10.4g} perf '
                         f'{f.performance_cost:10.4g} {f.status:8s}')
        sys.stderr.flush()
    return fb
