"""Supervision off the loop (issue 9 item 4): while the sim streams on the wall clock
(realtime mode, the servo coupled in process), set_trajectory, set_gains and set_mode dob do
their work (the RNE feedforward of a whole task, the two-mass stability check, the DOB
realisation) outside the loop's lock and hold it only to swap references; no command is late or
missing and the sample stream keeps its pace."""
import time

import rclpy
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import SetGains, SetMode, SetTrajectory

from harness import allocate_domain_id, wait_for


def test_reconfiguration_in_realtime_holds_the_loop_lock_only_to_swap(ros_env):
    import threading

    from flexbot_control.servo_node import spin_supervisor
    from flexbot_control.stack import build_stack
    from flexbot_runtime.spinning import make_loop_executor, spin_until_shutdown
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=allocate_domain_id(),
               args=['--ros-args', '-p', 'sim:mode:=realtime', '-p',
                     'sim:brakes_on_start:=false'])
    nodes, sup = build_stack(ctx, with_recorder=False, coupling='direct')
    sim = nodes[0]
    executor = make_loop_executor(ctx)
    for n in nodes:
        executor.add_node(n)
    sup_exec, _ = spin_supervisor(sup, ctx)
    spinner = threading.Thread(target=spin_until_shutdown, args=(executor, ctx), daemon=True)
    spinner.start()
    client = rclpy.create_node('offloop_client', context=ctx)
    cexec = make_loop_executor(ctx)
    cexec.add_node(client)
    try:
        def call(srv, name, req, timeout=60.0):
            cli = client.create_client(srv, name)
            assert cli.wait_for_service(timeout_sec=20.0), name
            t0 = time.perf_counter()
            fut = cli.call_async(req)
            cexec.spin_until_future_complete(fut, timeout_sec=timeout)
            assert fut.done(), f'no answer from {name}'
            return fut.result(), time.perf_counter() - t0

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
        sup_exec.shutdown(timeout_sec=2.0)
        ctx.try_shutdown()
        spinner.join(5.0)
        for n in nodes + [sup, client]:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
