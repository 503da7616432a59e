"""The identifier's load side from the tool IMU (flexbot_tuning.identification.imu_load), judged
against the simulator's own IMU model and kinematics (truth parameters: allowed in a test).

Small load-side oscillations of joint j (and of the joint with a parallel axis, J3 beside J2,
as J2's excitation makes it) at j's identification posture, read through
flexbot_sim.sensors.ToolImu (noise-free): the identifier's projection p(w) . f (nominal
kinematics) must return joint j's phasor alone, gravity's tilt term included.  The live
comparison with the ground truth's transmissibility is in tests/test_identifier.py.
"""
import numpy as np
import pytest

from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params
from flexbot_sim.sensors import ToolImu
from flexbot_sim.truth import load_truth_params
from flexbot_tuning import identification as idf

DT = 0.5e-3


def lock_in(x, w, t):
    """Phasor (relative to sin(w t)) of each column of x: least squares on sin, cos, 1."""
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    c = np.linalg.lstsq(A, x, rcond=None)[0]
    return c[0] + 1j * c[1]


def imu_phasor(j, f, amp):
    """(ImuLoad of j, f's phasor (3,)) of q = q0 + amp[k] sin(w t + phase_k) on joints k."""
    nominal = load_robot_params()
    truth = load_truth_params()
    q0, _ = idf.default_posture(nominal, j)
    imu = idf.imu_load(build_model(nominal), q0, j)
    sensor = ToolImu(truth, build_model(truth, payload_mass=0.0), seed=0)
    w = 2 * np.pi * f
    t = np.arange(int(round(4.0 / f / DT))) * DT          # 4 whole periods
    acc = np.empty((t.size, 3))
    for i, tk in enumerate(t):
        q, dq, ddq = q0.copy(), np.zeros(6), np.zeros(6)
        for k, (a, ph) in amp.items():
            q[k] += a * np.sin(w * tk + ph)
            dq[k] = a * w * np.cos(w * tk + ph)
            ddq[k] = -a * w ** 2 * np.sin(w * tk + ph)
        acc[i] = sensor.true_values(q, dq, ddq)[1]
    return imu, lock_in(acc, w, t)


def test_companions():
    p = load_robot_params()
    m = build_model(p)
    got = {j: idf.imu_load(m, idf.default_posture(p, j)[0], j).joints for j in range(3)}
    assert got[0] == (0,) and got[1] == (1, 2) and got[2] == (2, 1), got


@pytest.mark.parametrize('j', [0, 1, 2])
@pytest.mark.parametrize('f', [1.0, 2.0, 8.0, 14.0])
def test_imu_projection_reads_the_load_side(j, f):
    delta = 1e-4
    imu, F = imu_phasor(j, f, {j: (delta, 0.0)})
    theta = imu.projection(f)[0] @ F
    assert abs(theta / delta - 1) < 2e-3, (theta, imu)
    if j == 0:
        assert np.allclose(imu.G, 0.0, atol=1e-9)            # J1's axis is vertical
    elif f <= 2.0:
        # gravity's share is not negligible at the low end of the band: without it (the
        # tangential acceleration alone) the reading is off by more than 1 %
        d = imu.direction
        assert abs((d @ F) / (-imu.lever * (2 * np.pi * f) ** 2) / delta - 1) > 0.01


@pytest.mark.parametrize('f', [2.0, 10.0, 14.0])
def test_j3_beside_j2_is_separated(f):
    """J3 deflecting by a tenth of J2's, out of phase: on d_2 alone it would dominate (0.74 m
    against 0.037 m of lever arm); the two-column solve returns J2's phasor."""
    delta = 1e-4
    imu, F = imu_phasor(1, f, {1: (delta, 0.0), 2: (0.1 * delta, 2.0)})
    theta = imu.projection(f)[0] @ F
    assert abs(theta / delta - 1) < 5e-3, theta
    d = imu.direction
    alone = (d @ F) / (imu.gravity - imu.lever * (2 * np.pi * f) ** 2)
    assert abs(alone / delta - 1) > 0.2, alone


def test_imu_on_grid_refuses_a_gap():
    t = np.arange(100) * DT
    rec = idf.Record('identification:joint_2', 'ok', DT, {}, {'time': t}, start_time=5.0)
    rec.imu_t, rec.imu_acc = 5.0 + t, np.ones((100, 3))
    assert idf.imu_on_grid(rec).shape == (100, 3)
    rec.imu_t, rec.imu_acc = 5.0 + t[1:], np.ones((99, 3))
    assert idf.imu_on_grid(rec) is None
