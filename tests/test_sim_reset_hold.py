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
