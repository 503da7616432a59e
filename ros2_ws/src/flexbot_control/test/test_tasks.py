"""Built-in tasks (DESIGN.md sec 3): arc, step and the IK square."""

import numpy as np
import pinocchio as pin
import pytest
from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params

from flexbot_control.tasks import ARC_AMPLITUDE, make_task, min_jerk

DT = 0.5e-3

# ---- robot model for the tests: the flexbot_sim robot (flexbot_control depends on it)
_PARAMS = load_robot_params()
MODEL = build_model(_PARAMS)
LOWER, UPPER, VEL = (np.asarray(_PARAMS.position_lower), np.asarray(_PARAMS.position_upper),
                     np.asarray(_PARAMS.velocity_limit))
LIMITS = dict(position_lower=LOWER, position_upper=UPPER, velocity_limit=VEL)


def i(t):
    return int(round(t / DT))


def test_min_jerk_profile():
    tau = np.linspace(0, 1, 1001)
    s, ds, dds = min_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and ds[0] == ds[-1] == 0 and dds[0] == dds[-1] == 0
    np.testing.assert_allclose(np.gradient(s, tau)[1:-1], ds[1:-1], atol=1e-4)
    assert ds.max() == pytest.approx(1.875)


def test_arc_amplitude_duration_and_rest_at_ends():
    q0 = np.array([0.1, 0.2, -0.1, 0.0, -0.5, 0.3])
    tr = make_task('arc:joint_2', start_q=q0, dt=DT, **LIMITS)
    assert tr.name == 'arc:joint_2'
    np.testing.assert_allclose(tr.q[0], q0)
    np.testing.assert_allclose(tr.q[i(1.0), 1] - q0[1], np.deg2rad(22.5), atol=1e-12)
    np.testing.assert_allclose(tr.q[i(2.0)], q0, atol=1e-12)
    assert tr.q[:, 1].max() - q0[1] == pytest.approx(np.deg2rad(22.5))
    others = np.delete(tr.q, 1, axis=1) - np.delete(q0, 1)
    assert np.all(others == 0)
    for t in (0.0, 1.0, 2.0):
        assert abs(tr.dq[i(t), 1]) < 1e-12 and abs(tr.ddq[i(t), 1]) < 1e-9
    assert np.abs(tr.dq[:, 1]).max() == pytest.approx(1.875 * ARC_AMPLITUDE / 1.0, rel=1e-5)
    assert tr.t[-1] == pytest.approx(2.5)        # 0.5 s settle by default
    np.testing.assert_allclose(np.gradient(tr.q[:, 1], DT)[1:-1], tr.dq[1:-1, 1], atol=1e-6)
    # the minimum-jerk jerk (60 A/T^3) jumps where the moves meet: central differences there are
    # off by about jerk * dt / 4 = 6e-3 rad/s^2 (the peak ddq is 2.3 rad/s^2)
    np.testing.assert_allclose(np.gradient(tr.dq[:, 1], DT)[1:-1], tr.ddq[1:-1, 1], atol=1e-2)


def test_arc_turns_around_at_the_upper_limit_and_accepts_numbers():
    q0 = np.zeros(6)
    q0[0] = UPPER[0] - 0.1
    tr = make_task('arc:1', start_q=q0, dt=DT, **LIMITS)
    assert tr.q[i(1.0), 0] == pytest.approx(q0[0] - ARC_AMPLITUDE)
    q0[0] = 0.0
    with pytest.raises(ValueError, match='cannot move'):
        make_task('arc:1', start_q=q0, dt=DT, position_lower=LOWER, position_upper=LOWER + 0.2)


def test_step_task():
    tr = make_task('step:joint_1', dt=DT, **LIMITS)
    rise = tr.meta['rise_time']
    assert tr.q[i(rise), 0] == pytest.approx(0.2)
    assert np.all(np.abs(tr.q[i(rise):i(rise + 1.0) + 1, 0] - 0.2) < 1e-12)   # hold 1 s
    assert tr.q[i(2 * rise + 1.0), 0] == pytest.approx(0.0, abs=1e-12)
    assert np.abs(tr.dq[:, 0]).max() < VEL[0]


def test_square_corners_within_1mm_and_on_the_square():
    tr = make_task('square', MODEL, dt=DT, **LIMITS)
    data = MODEL.createData()
    fid = MODEL.getFrameId('tool0')

    def pose(q):
        pin.framesForwardKinematics(MODEL, data, q)
        return data.oMf[fid].translation.copy(), data.oMf[fid].rotation.copy()

    p0, r0 = pose(tr.q[0])
    ex, ey = np.array([0.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0])
    corners = [p0, p0 + 0.2 * ex, p0 + 0.2 * (ex + ey), p0 + 0.2 * ey, p0]
    seg = 1.0 + 2.0
    for c in range(4):
        # the whole 2 s stop at corner c+1 sits within 1 mm of it
        stop = slice(i(c * seg + 1.0), i((c + 1) * seg) + 1)
        assert np.all(tr.dq[stop] == 0)
        for k in range(stop.start, stop.stop, 500):
            p, _ = pose(tr.q[k])
            assert np.linalg.norm(p - corners[c + 1]) < 1e-3
    # along the path: on the edge (distance to the segment < 1 mm), horizontal, orientation held
    for k in range(0, len(tr), 97):
        p, r = pose(tr.q[k])
        c = min(int(tr.t[k] // seg), 3)
        a, b = corners[c], corners[c + 1]
        lam = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        assert np.linalg.norm(p - (a + lam * (b - a))) < 1e-3
        assert abs(p[2] - p0[2]) < 1e-6
        assert np.linalg.norm(pin.log3(r @ r0.T)) < 1e-6
    # differential kinematics equals finite differences of the IK solutions
    fd = np.gradient(tr.q, DT, axis=0)
    assert np.abs(fd[1:-1] - tr.dq[1:-1]).max() < 1e-3 * np.abs(tr.dq).max()
    assert tr.t[-1] == pytest.approx(12.0)


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match=r"valid tasks are \['arc:<joint>', 'step:<joint>', "
                                         r"'square'\]"):
        make_task('circle')
    with pytest.raises(ValueError, match='valid joints'):
        make_task('arc:joint_7')
    with pytest.raises(ValueError, match='valid tasks'):
        make_task('arc:')
    with pytest.raises(ValueError, match='pinocchio.Model'):
        make_task('square', None)
    with pytest.raises(ValueError, match='bad option'):
        make_task('arc:joint_1', amplitud=0.1)
    with pytest.raises(ValueError, match='start_q'):
        make_task('arc:joint_1', start_q=[0.0] * 5)
