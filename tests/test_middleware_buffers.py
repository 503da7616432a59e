"""flexbot_runtime.heap.release_middleware_buffers: a large service reply's buffers leave the
process after the call (issue 15 item 5: shaping_table's square kept 10.5 MB per writer and
reader that had carried a 24,001-sample run_iteration reply)."""
import subprocess
import sys

# A server and a client in one process, as shaping_table composes them: three calls whose
# replies carry the signals of a 24,001-sample iteration, then the memory of the large blocks
# (mmap'ed, the threshold fixed at 1 MB) still in use.
CHILD = """
import array, ctypes, ctypes.util, gc, os, sys, threading, time
from flexbot_runtime.heap import release_large_blocks, release_middleware_buffers, trim
release_large_blocks()
if sys.argv[1] == 'dynamic':
    assert release_middleware_buffers()
import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from flexbot_msgs.srv import RunIteration

class MI2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ('arena', 'ordblks', 'smblks', 'hblks', 'hblkhd',
                                               'usmblks', 'fsmblks', 'uordblks', 'fordblks',
                                               'keepcost')]
libc = ctypes.CDLL(ctypes.util.find_library('c'))
libc.mallinfo2.restype = MI2
N = 24001
def handle(request, response):
    column = array.array('d', np.linspace(0.0, 1.0, 6 * N).tobytes())
    response.signals.time = array.array('d', np.arange(N) * 5e-4)
    for k in ('motor_position_ref', 'motor_velocity_ref', 'motor_position', 'motor_velocity',
              'load_position_ref', 'load_position', 'torque', 'feedforward', 'excitation'):
        setattr(response.signals, k, column)
    return response
ctx = rclpy.Context()
rclpy.init(context=ctx, domain_id=int(os.environ['ROS_DOMAIN_ID']))
server = rclpy.create_node('big_reply_server', context=ctx)
server.create_service(RunIteration, '/big_reply/run', handle)
node = rclpy.create_node('big_reply_client', context=ctx)
client = node.create_client(RunIteration, '/big_reply/run')
ex = MultiThreadedExecutor(3, context=ctx)
ex.add_node(server)
ex.add_node(node)
threading.Thread(target=ex.spin, daemon=True).start()
assert client.wait_for_service(10.0)
before = libc.mallinfo2().hblkhd
for _ in range(3):
    future = client.call_async(RunIteration.Request(return_signals=True))
    end = time.monotonic() + 20.0
    while not future.done() and time.monotonic() < end:
        time.sleep(0.01)
    assert len(future.result().signals.time) == N
    del future
    gc.collect()
    trim()
print((libc.mallinfo2().hblkhd - before) / 2**20, flush=True)
os._exit(0)
"""


def _kept(mode, env):
    out = subprocess.run([sys.executable, '-c', CHILD, mode], capture_output=True, text=True,
                         timeout=120, env=env, check=True).stdout
    return float(out.strip().splitlines()[-1])


def test_a_large_reply_leaves_no_buffer_in_the_process(ros_env):
    env = dict(ros_env, RMW_IMPLEMENTATION='rmw_fastrtps_cpp')
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_FASTRTPS_USE_QOS_FROM_XML'):
        env.pop(var, None)
    default = _kept('default', env)
    assert default > 8.0, f'the test no longer shows the retention ({default:.1f} MB)'
    dynamic = _kept('dynamic', env)
    assert dynamic < 2.0, f'{dynamic:.1f} MB of the replies stayed with the DYNAMIC policy'
