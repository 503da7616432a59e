"""sim/reset with hold_motor (issue 9 item 5): the motor side at N q, as a servo holding the
posture keeps it, and the load in static equilibrium under gravity; without it the load exactly
on the posture and the motor deflected."""
import numpy as np
from flexbot_msgs.srv import Reset

HOME = [0.0, 0.0, 0.0, 0.0, -1.5708, 0.0]
Q = [0.3, 0.6, 0.6, 0.2, -1.2, 0.1]


def test_reset_places_the_motor_or_the_load(graph):
    from flexbot_sim.sim_node import SimNode
    # not spun: the reset's state is read before any sample steps it on
    sim = SimNode(context=graph.context)
    try:
        _check(sim)
    finally:
        sim.destroy_node()


def _check(sim):
    robot, p = sim.robot, sim.params
    r = sim.on_reset(Reset.Request(position=Q, hold_motor=True), Reset.Response())
    assert r.success, r.message
    N, k = p.gear_ratio, p.joint_stiffness
    np.testing.assert_array_equal(robot.theta, N * np.asarray(Q))
    # static equilibrium of eq 2.9 at rest: the spring carries gravity
    spring = k * (robot.theta / N - robot.q - robot.transmission_error_of(robot.theta))
    np.testing.assert_allclose(spring, robot.gravity_torque(robot.q), rtol=1e-9, atol=1e-9)
    sag = robot.q - np.asarray(Q)
    assert np.all(np.abs(sag) < 1e-2) and np.abs(sag[1]) > 1e-5     # J2 sags under gravity
    np.testing.assert_allclose(sag + robot.transmission_error_of(robot.theta),
                               -robot.gravity_torque(robot.q) / k, rtol=1e-9, atol=1e-15)
    assert 'motor held' in r.message
    r = sim.on_reset(Reset.Request(position=Q), Reset.Response())
    assert r.success, r.message
    np.testing.assert_array_equal(robot.q, np.asarray(Q))            # the load on the posture
    assert np.abs(robot.theta / N - np.asarray(Q))[1] > 1e-5          # the motor deflected


def test_reset_rest_is_the_lockstep_settle_and_bad_rests_change_nothing(graph):
    """Reset.rest_samples (the servo's settle answered by the sim, flexbot_sim.rest): every
    sample it publishes and the state after it are those of a reset followed by the same
    samples stepped one by one under the same torque, as the lockstep loop steps them; the
    same request again comes from the cache with the same messages and state; a bad rest is
    refused and changes nothing."""
    from flexbot_sim.sim_node import SimNode
    sim = SimNode(context=graph.context)          # not spun: stepped by hand below
    try:
        robot = sim.robot
        sent = []
        for sp in sim.sample_publishers:          # every message the sim publishes, in order
            sp.add_tap(lambda data, t=sp.topic_name: sent.append((t, data)))
        tau = list(0.97 * robot.gravity_torque(np.asarray(Q)) / sim.params.gear_ratio)

        def state():
            return b''.join(np.asarray(x, dtype=float).tobytes() for x in (
                robot.q, robot.dq, robot.theta, robot.dtheta, robot.tau_applied,
                sim.c_enc.position, sim.c_enc.velocity, sim.c_imu.linear_acceleration,
                sim.c_imu.angular_velocity))
        request = dict(position=Q, hold_motor=True, reseed=True, seed=5)
        # the settle as the lockstep loop steps it: reset, then sample after sample
        r = sim.on_reset(Reset.Request(**request), Reset.Response())
        assert r.success, r.message
        first = sim.k
        sim.tau[:] = tau
        for _ in range(400):
            sim.advance()                         # step under sim.tau, publish the next sample
        lockstep, lockstep_sent = state(), list(sent)
        # the same settle as the reset's rest (its stamps shifted: the clock went on), then once
        # more from the cache
        for cached in (False, True):
            sent.clear()
            offset = (sim.k + 1 - first) * sim.dt_ns
            r = sim.on_reset(Reset.Request(**request, rest_samples=400, rest_effort=tau),
                             Reset.Response())
            assert r.success, r.message
            assert ('(cached)' in r.message) == cached, r.message
            assert 'after 400 samples at rest' in r.message
            assert r.stamp.sec * 1_000_000_000 + r.stamp.nanosec == sim.k * sim.dt_ns
            assert state() == lockstep
            assert len(sent) == len(lockstep_sent) == 401 * 5
            for (topic, data), (topic0, data0) in zip(sent, lockstep_sent):
                assert topic == topic0
                assert _restamped(data0, offset) == data, topic
        # and it moved: the torque does not hold the robot there
        assert np.max(np.abs(robot.q - np.asarray(Q))) > 1e-4
        # a separate servo's answers to the rest's samples are not counted as late
        from flexbot_msgs.msg import MotorCommand
        from rclpy.serialization import serialize_message
        late = sim.late
        cmd = MotorCommand(name=[f'joint_{i}' for i in range(1, 7)], torque=tau)
        stamp = (sim.k - 10) * sim.dt_ns
        cmd.header.stamp.sec, cmd.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        sim.on_command(serialize_message(cmd))
        assert sim.late == late
        before = state()
        k = sim.k
        bad = [dict(rest_samples=10, rest_effort=tau[:5]),
               dict(rest_samples=10, rest_effort=[float('nan')] + tau[1:]),
               dict(rest_samples=10, rest_effort=[1e6] + tau[1:]),
               dict(rest_samples=10_000_000, rest_effort=tau),
               dict(rest_samples=0, rest_effort=tau),
               dict(rest_samples=10, rest_effort=tau, name=['joint_1'] * 6)]
        for extra in bad:
            r = sim.on_reset(Reset.Request(**dict(request, **extra)), Reset.Response())
            assert not r.success and r.message.startswith('reset refused'), (extra, r.message)
            assert state() == before and sim.k == k, extra
    finally:
        sim.destroy_node()


def _restamped(data, offset_ns):
    """A sample message (CDR: 4-byte encapsulation header, then header.stamp sec, nanosec)
    with its stamp moved by offset_ns."""
    import struct
    sec, nsec = struct.unpack_from('<iI', data, 4)
    sec, nsec = divmod(sec * 1_000_000_000 + nsec + offset_ns, 1_000_000_000)
    return data[:4] + struct.pack('<iI', sec, nsec) + data[12:]
