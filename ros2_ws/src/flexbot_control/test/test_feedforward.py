"""RNE feedforward (F2) and F1: against pinocchio's other algorithms and an energy balance."""

import numpy as np
import pinocchio as pin
import pytest
from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params

from flexbot_control.feedforward import (gravity_feedforward, load_torques, motor_reference,
                                         motor_torque_from_load, rne_feedforward)

# ---- robot model for the tests: the flexbot_sim robot (flexbot_control depends on it)
_PARAMS = load_robot_params()
MODEL = build_model(_PARAMS)
LOWER, UPPER, VEL = (np.asarray(_PARAMS.position_lower), np.asarray(_PARAMS.position_upper),
                     np.asarray(_PARAMS.velocity_limit))
GR = np.array([150.0, 150.0, 120.0, 80.0, 80.0, 60.0])
JM = np.array([3e-3, 3e-3, 1.5e-3, 4e-4, 4e-4, 2e-4])
DM = np.array([1e-2, 1e-2, 5e-3, 1e-3, 1e-3, 5e-4])


def random_samples(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(np.maximum(LOWER, -2.5), np.minimum(UPPER, 2.5), size=(n, 6))
    dq = rng.uniform(-1, 1, size=(n, 6)) * VEL
    ddq = rng.uniform(-5, 5, size=(n, 6))
    return q, dq, ddq


def test_feedforward_equals_rnea_and_crba_at_sampled_points():
    q, dq, ddq = random_samples(40)
    u = rne_feedforward(MODEL, q, dq, ddq, GR, JM, DM)
    data = MODEL.createData()
    for i in range(len(q)):
        tau_l = pin.rnea(MODEL, data, q[i], dq[i], ddq[i]).copy()
        # independent algorithms: CRBA mass matrix and the nonlinear effects
        m = pin.crba(MODEL, data, q[i]).copy()
        m = np.triu(m) + np.triu(m, 1).T
        nle = pin.nonLinearEffects(MODEL, data, q[i], dq[i]).copy()
        np.testing.assert_allclose(tau_l, m @ ddq[i] + nle, rtol=1e-9, atol=1e-9)
        expect = tau_l / GR + JM * GR * ddq[i] + DM * GR * dq[i]
        np.testing.assert_allclose(u[i], expect, rtol=1e-12, atol=1e-12)


def test_gravity_only_equals_generalized_gravity():
    q, dq, ddq = random_samples(20, seed=1)
    u = rne_feedforward(MODEL, q, dq, ddq, GR, JM, DM, gravity_only=True)
    data = MODEL.createData()
    for i in range(len(q)):
        g = pin.computeGeneralizedGravity(MODEL, data, q[i]).copy()
        np.testing.assert_allclose(u[i], g / GR, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(gravity_feedforward(MODEL, q[i], GR), g / GR, rtol=1e-12,
                                   atol=1e-12)
    np.testing.assert_allclose(gravity_feedforward(MODEL, q, GR), u)


def test_load_torques_satisfy_the_energy_balance():
    """Along a smooth trajectory the work of tau_l equals the change of kinetic + potential
    energy (energy balance, independent of rnea's internals)."""
    dt = 1e-4
    t = np.arange(0, 1.0 + dt / 2, dt)
    w = np.array([1.0, 1.3, 1.7, 2.1, 2.9, 3.3]) * 2
    amp = np.array([0.4, 0.3, 0.3, 0.5, 0.5, 0.5])
    q = amp * np.sin(np.outer(t, w))
    dq = amp * w * np.cos(np.outer(t, w))
    ddq = -amp * w ** 2 * np.sin(np.outer(t, w))
    tau = load_torques(MODEL, q, dq, ddq)
    power = np.sum(dq * tau, axis=1)
    work = np.trapezoid(power, t)
    data = MODEL.createData()

    def energy(k):
        ke = pin.computeKineticEnergy(MODEL, data, q[k], dq[k])
        pe = pin.computePotentialEnergy(MODEL, data, q[k])
        return ke + pe

    de = energy(-1) - energy(0)
    assert abs(work - de) < 1e-5 * max(1.0, np.trapezoid(np.abs(power), t))


def test_motor_mapping_and_optional_friction():
    dq = np.array([[0.5, -0.5, 1.0, -1.0, 2.0, 0.0]])
    ddq = np.zeros((1, 6))
    tau_l = np.full((1, 6), 30.0)
    base = motor_torque_from_load(tau_l, dq, ddq, GR, JM, DM)
    np.testing.assert_allclose(base, tau_l / GR + DM * GR * dq)
    fr = motor_torque_from_load(tau_l, dq, ddq, GR, JM, DM, motor_coulomb=0.2, load_viscous=5.0,
                                load_coulomb=10.0)
    expect = base + 0.2 * np.sign(dq) + (5.0 * dq + 10.0 * np.sign(dq)) / GR
    np.testing.assert_allclose(fr, expect, rtol=1e-9, atol=1e-12)


def test_f1_motor_reference():
    q, dq, _ = random_samples(5)
    th, dth = motor_reference(q, dq, GR)
    np.testing.assert_allclose(th, q * GR)
    np.testing.assert_allclose(dth, dq * GR)


def test_bad_input():
    q, dq, ddq = random_samples(5)
    bad = q.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        rne_feedforward(MODEL, bad, dq, ddq, GR, JM, DM)
    with pytest.raises(ValueError, match='columns'):
        rne_feedforward(MODEL, q, dq[:, :5], ddq, GR, JM, DM)
    with pytest.raises(ValueError, match='same number'):
        rne_feedforward(MODEL, q, dq[:4], ddq, GR, JM, DM)
    with pytest.raises(ValueError, match='gear_ratio'):
        rne_feedforward(MODEL, q, dq, ddq, np.zeros(6), JM, DM)
    with pytest.raises(ValueError, match='nv'):
        rne_feedforward(MODEL, q[:, :5], dq[:, :5], ddq[:, :5], GR[:5], JM[:5], DM[:5])
    arm = MODEL.copy()
    arm.armature = np.ones(6)
    with pytest.raises(ValueError, match='armature'):
        rne_feedforward(arm, q, dq, ddq, GR, JM, DM)
