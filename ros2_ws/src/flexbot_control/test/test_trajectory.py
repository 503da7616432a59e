"""Trajectory interpolation, resampling, exact derivatives and validation."""

from array import array
from types import SimpleNamespace

import numpy as np
import pytest

from flexbot_control.trajectory import (JOINT_NAMES, from_dense, from_joint_trajectory_msg,
                                        from_points)

DT = 0.5e-3
LOWER = np.array([-2.9671, -1.5708, -2.9671, -3.4907, -2.4435, -7.8540])
UPPER = np.array([2.9671, 2.7925, 5.0615, 3.4907, 2.4435, 7.8540])
VEL = np.array([2.8798, 2.8798, 3.0543, 6.1087, 5.9341, 9.0757])
T_PTS = np.array([0.0, 0.5, 1.2, 2.0])
Q_PTS = np.array([[0.0, 0.1, -0.1, 0.2, 0.0, 0.3],
                  [0.2, 0.0, 0.1, 0.1, -0.2, 0.1],
                  [0.1, -0.1, 0.2, 0.0, 0.1, -0.2],
                  [0.3, 0.05, 0.0, -0.1, 0.2, 0.0]])


def idx(t):
    return int(round(t / DT))


def assert_derivatives_match_finite_differences(tr, rtol=2e-3):
    fd = np.gradient(tr.q, DT, axis=0)
    scale = np.abs(tr.dq).max()
    assert np.abs(fd[1:-1] - tr.dq[1:-1]).max() < rtol * scale
    fdd = np.gradient(tr.dq, DT, axis=0)
    scale = np.abs(tr.ddq).max()
    assert np.abs(fdd[1:-1] - tr.ddq[1:-1]).max() < rtol * scale


def test_quintic_spline_passes_through_points_with_rest_at_ends():
    tr = from_points(T_PTS, Q_PTS, DT, position_lower=LOWER, position_upper=UPPER,
                     velocity_limit=VEL)
    assert tr.joint_names == JOINT_NAMES and tr.meta['interpolant'].startswith('quintic')
    np.testing.assert_allclose(tr.t[1] - tr.t[0], DT)
    assert tr.t[-1] == pytest.approx(2.0)
    for t, q in zip(T_PTS, Q_PTS):
        np.testing.assert_allclose(tr.q[idx(t)], q, atol=1e-12)
    np.testing.assert_allclose(tr.dq[[0, -1]], 0, atol=1e-10)
    np.testing.assert_allclose(tr.ddq[[0, -1]], 0, atol=1e-8)
    assert_derivatives_match_finite_differences(tr)


def test_hermite_with_velocities_and_accelerations():
    v = np.array([[0.0] * 6, [0.3] * 6, [-0.2] * 6, [0.0] * 6])
    a = np.array([[0.0] * 6, [1.0] * 6, [0.5] * 6, [0.0] * 6])
    tr3 = from_points(T_PTS, Q_PTS, DT, velocities=v)
    tr5 = from_points(T_PTS, Q_PTS, DT, velocities=v, accelerations=a)
    assert tr3.meta['interpolant'] == 'cubic Hermite'
    assert tr5.meta['interpolant'] == 'quintic Hermite'
    for k, t in enumerate(T_PTS):
        for tr in (tr3, tr5):
            np.testing.assert_allclose(tr.q[idx(t)], Q_PTS[k], atol=1e-12)
            np.testing.assert_allclose(tr.dq[idx(t)], v[k], atol=1e-9)
        np.testing.assert_allclose(tr5.ddq[idx(t)], a[k], atol=1e-7)
    # the jerk of a piecewise quintic jumps at the points: central differences there are off by
    # about |jump| dt / 4, hence the looser bound
    assert_derivatives_match_finite_differences(tr5, rtol=5e-3)


def test_columns_reordered_by_name():
    perm = [3, 0, 5, 1, 4, 2]
    names = [JOINT_NAMES[i] for i in perm]
    tr = from_points(T_PTS, Q_PTS[:, perm], DT, joint_names=names)
    ref = from_points(T_PTS, Q_PTS, DT)
    np.testing.assert_array_equal(tr.q, ref.q)


def test_start_posture_prepended_when_first_point_later():
    tr = from_points([1.0], [Q_PTS[1]], DT, start_q=np.zeros(6))
    np.testing.assert_allclose(tr.q[0], 0, atol=1e-15)
    np.testing.assert_allclose(tr.q[-1], Q_PTS[1], atol=1e-12)
    with pytest.raises(ValueError, match='start_q'):
        from_points([1.0], [Q_PTS[1]], DT)


def test_grid_off_end_holds_last_point():
    tr = from_points([0.0, 1.00025 + 1e-4], Q_PTS[:2], DT)
    assert tr.t[-1] >= 1.00035
    np.testing.assert_allclose(tr.q[-1], Q_PTS[1], atol=1e-12)
    assert np.all(tr.dq[-1] == 0)


@pytest.mark.parametrize('kwargs,match', [
    (dict(time_from_start=[], positions=np.zeros((0, 6))), 'empty'),
    (dict(time_from_start=[0.0, 1.0, 1.0], positions=Q_PTS[:3]), 'strictly increasing'),
    (dict(time_from_start=[0.0, 2.0, 1.0], positions=Q_PTS[:3]), 'strictly increasing'),
    (dict(time_from_start=[0.0, np.nan], positions=Q_PTS[:2]), 'non-finite'),
    (dict(time_from_start=T_PTS, positions=np.where(np.eye(4, 6) > 0, np.nan, Q_PTS)),
     'non-finite'),
    (dict(time_from_start=T_PTS, positions=Q_PTS[:, :5]), 'joints'),
    (dict(time_from_start=T_PTS[:3], positions=Q_PTS), 'points'),
    (dict(time_from_start=T_PTS, positions=Q_PTS,
          joint_names=['joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5', 'elbow']),
     'unknown joint'),
    (dict(time_from_start=T_PTS, positions=Q_PTS, joint_names=['joint_1'] * 6), 'duplicate'),
    (dict(time_from_start=T_PTS, positions=Q_PTS + np.array([0, 3.0, 0, 0, 0, 0]),
          position_lower=LOWER, position_upper=UPPER),
     'joint_2 is above the upper position limit'),
    (dict(time_from_start=[0.0, 0.1], positions=[[0] * 6, [1.0, 0, 0, 0, 0, 0]],
          velocity_limit=VEL), 'joint_1 exceeds its velocity limit'),
])
def test_invalid_trajectories_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        from_points(dt=DT, **kwargs)


def test_overshoot_between_points_is_caught():
    # points inside the limits, but the interpolated path leaves them
    q = np.zeros((3, 6))
    q[1, 1] = 2.79
    with pytest.raises(ValueError, match='interpolated trajectory: joint_2 is above'):
        from_points([0.0, 0.5, 0.6], q, DT, position_lower=LOWER, position_upper=UPPER)


def test_dense_trajectory_differentiated_exactly():
    t = np.arange(0, 2.0, DT)
    w = 2 * np.pi * 0.7
    q = 0.3 * np.sin(w * t)[:, None] * np.ones(6)
    tr = from_dense(q, DT, velocity_limit=VEL)
    np.testing.assert_allclose(tr.dq[10:-10], (0.3 * w * np.cos(w * t))[10:-10, None] * np.ones(6),
                               atol=1e-8)
    np.testing.assert_allclose(tr.ddq[10:-10], (-0.3 * w * w * np.sin(w * t))[10:-10, None]
                               * np.ones(6), atol=1e-5)
    with pytest.raises(ValueError, match='empty'):
        from_dense(np.zeros((0, 6)), DT)
    with pytest.raises(ValueError, match='joints'):
        from_dense(np.zeros((10, 7)), DT)


def test_joint_trajectory_message_duck_typed():
    pts = [SimpleNamespace(time_from_start=SimpleNamespace(sec=int(t),
                                                           nanosec=int(round((t % 1) * 1e9))),
                           positions=list(q), velocities=[], accelerations=[])
           for t, q in zip(T_PTS, Q_PTS)]
    msg = SimpleNamespace(joint_names=list(JOINT_NAMES), points=pts)
    tr = from_joint_trajectory_msg(msg, DT)
    np.testing.assert_allclose(tr.q, from_points(T_PTS, Q_PTS, DT).q, atol=1e-12)
    with pytest.raises(ValueError, match='empty'):
        from_joint_trajectory_msg(SimpleNamespace(joint_names=list(JOINT_NAMES), points=[]), DT)


def _points(t_pts, q, dq=None, ddq=None):
    """Duck-typed points with list fields (empty where not given)."""
    return [SimpleNamespace(time_from_start=SimpleNamespace(sec=int(t),
                                                            nanosec=int(round((t % 1) * 1e9))),
                            positions=list(q[k]),
                            velocities=[] if dq is None else list(dq[k]),
                            accelerations=[] if ddq is None else list(ddq[k]))
            for k, t in enumerate(t_pts)]


def _as_arrays(points):
    """The same points with array('d') fields, as rclpy's messages hold them."""
    return [SimpleNamespace(time_from_start=p.time_from_start, positions=array('d', p.positions),
                            velocities=array('d', p.velocities),
                            accelerations=array('d', p.accelerations)) for p in points]


def _msg(points):
    return SimpleNamespace(joint_names=list(JOINT_NAMES), points=points)


def test_joint_trajectory_message_array_fields_as_the_lists():
    """rclpy's messages hold each point's values in an array('d'): read as one buffer, the same
    trajectory as from lists, the same refusals (a point with 5 positions, velocities on some
    points only)."""
    dq = 0.1 * np.cos(Q_PTS)
    ddq = 0.2 * np.sin(Q_PTS)
    for args in ((), (dq,), (dq, ddq)):
        ref = from_joint_trajectory_msg(_msg(_points(T_PTS, Q_PTS, *args)), DT)
        tr = from_joint_trajectory_msg(_msg(_as_arrays(_points(T_PTS, Q_PTS, *args))), DT)
        for x, y in ((tr.t, ref.t), (tr.q, ref.q), (tr.dq, ref.dq), (tr.ddq, ref.ddq)):
            np.testing.assert_array_equal(x, y)
    pts = _as_arrays(_points(T_PTS, Q_PTS, dq))
    pts[2].positions = array('d', Q_PTS[2, :5])
    with pytest.raises(ValueError, match='every point needs 6 positions'):
        from_joint_trajectory_msg(_msg(pts), DT)
    pts = _as_arrays(_points(T_PTS, Q_PTS, dq))
    pts[1].velocities = array('d')
    with pytest.raises(ValueError, match='velocities must be given for all points or for none'):
        from_joint_trajectory_msg(_msg(pts), DT)
    pts = _as_arrays(_points(T_PTS, Q_PTS, dq))
    pts[3].positions = array('d', [np.nan, *Q_PTS[3, 1:]])
    with pytest.raises(ValueError, match='non-finite value at point 3'):
        from_joint_trajectory_msg(_msg(pts), DT)
