"""Supervision off the loop (issue 9 item 4): while the sim streams on the wall clock
(realtime mode, the servo coupled in process), set_trajectory, set_gains and set_mode dob do
their work (the RNE feedforward of a whole task, the two-mass stability check, the DOB
realisation) outside the loop's lock and hold it only to swap references; no command is late or
missing and the sample stream keeps its pace."""
import time

from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import SetGains, SetMode, SetTrajectory

from harness import ComposedStack, allocate_domain_id, wait_for


def test_reconfiguration_in_realtime_holds_the_loop_lock_only_to_swap(ros_env):
    stack = ComposedStack(allocate_domain_id(),
                          args=['--ros-args', '-p', 'sim:mode:=realtime', '-p',
                                'sim:brakes_on_start:=false'])
    sim, sup = stack.sim, stack.supervisor
    try:
        def call(srv, name, req, timeout=60.0):
            t0 = time.perf_counter()
            result = stack.call(srv, name, req, timeout)
            return result, time.perf_counter() - t0

        wait_for(lambda: sim.k > 2000, 30.0, what='the sim streaming in real time')
        late0, missing0, k0, t0 = sim.late, sim.missing, sim.k, time.monotonic()
        walls = {}
        r, walls['square'] = call(SetTrajectory, '/flexbot/servo/set_trajectory',
                                  SetTrajectory.Request(task='square'))
        assert r.success, r.message
        r, walls['arc'] = call(SetTrajectory, '/flexbot/servo/set_trajectory',
                               SetTrajectory.Request(task='arc:joint_1'))
        assert r.success, r.message
        g = JointGains(name='joint_1', kp=10.293, kv=0.3493, ki=0.1257)
        r, walls['gains'] = call(SetGains, '/flexbot/servo/set_gains', SetGains.Request(gains=[g]))
        assert r.success, r.message
        r, walls['dob'] = call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(mode='dob'))
        assert r.success, r.message
        r, walls['gains_dob'] = call(SetGains, '/flexbot/servo/set_gains',
                                     SetGains.Request(gains=[JointGains(
                                         name='joint_1', kp=10.0, kv=0.3, ki=0.1)]))
        assert r.success, r.message
        r, walls['pid'] = call(SetMode, '/flexbot/servo/set_mode', SetMode.Request(mode='pid'))
        assert r.success, r.message
        elapsed = time.monotonic() - t0
        print(f'loop lock held at most {1e6 * sup.lock_hold_max:.0f} us; service wall times '
              + ', '.join(f'{k} {1e3 * v:.1f} ms' for k, v in walls.items()))
        # the work took its time (the square's feedforward alone tens of ms), the loop's lock
        # was held only for the swaps
        assert walls['square'] > 0.01, walls
        assert sup.lock_hold_max < 0.002, (sup.lock_hold_max, walls)
        assert sup.lock_hold_max < 0.1 * walls['square'], (sup.lock_hold_max, walls)
        # the stream kept its real-time pace and no command was late or missing
        assert sim.late == late0 and sim.missing == missing0, (sim.late, sim.missing)
        # the stream went on (its pace against the wall clock depends on the machine's load,
        # so it is printed, not judged; the lock's hold time above is the measure)
        stepped = (sim.k - k0) * sim.dt
        print(f'stepped {stepped:.2f} s of samples in {elapsed:.2f} s of wall time')
        assert stepped > 0.0
    finally:
        stack.close()
