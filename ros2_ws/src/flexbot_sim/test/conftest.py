"""Shared fixtures of the flexbot_sim unit tests (the physics core, no ROS)."""
import pytest

from flexbot_sim.truth import load_truth_params


@pytest.fixture(scope='session')
def params():
    """The robot parameter file of the package, loaded once."""
    return load_truth_params()


# Dissertation Table 2.1: identification gains, one row per joint under test (motor side,
# Kp [1/s], Kv [N m s/rad], Ki = 0 in every experiment).
TABLE_2_1_KP = [
    [0, 10, 10, 20, 20, 20],
    [10, 5, 10, 20, 20, 20],
    [10, 10, 2, 20, 20, 20],
    [10, 10, 10, 0, 20, 20],
    [10, 10, 10, 20, 0, 20],
    [10, 10, 10, 20, 20, 0],
]
TABLE_2_1_KV = [
    [0, 0.2280, 0.05072, 0.08592, 0.0046, 0.003986],
    [0.1533, 0.1, 0.05072, 0.08592, 0.0046, 0.003986],
    [0.1533, 0.2280, 0.01, 0.08592, 0.0046, 0.003986],
    [0.1533, 0.2280, 0.05072, 0, 0.0046, 0.003986],
    [0.1533, 0.2280, 0.05072, 0.08592, 0, 0.003986],
    [0.1533, 0.2280, 0.05072, 0.08592, 0.0046, 0],
]
# Dissertation Table 3.1: (Kp, Kv, Ki) initial and after 65 tuning iterations, per joint.
TABLE_3_1 = [
    ((10, 0.2300, 0.1000), (10.293, 0.3493, 0.1257)),
    ((10, 0.2000, 0.1000), (10.030, 0.2250, 0.1310)),
    ((10, 0.0507, 0.0100), (9.991, 0.1010, 0.0954)),
    ((20, 0.0560, 0.2000), (19.998, 0.0622, 0.2010)),
    ((15, 0.0020, 0.0020), (15.000, 0.0025, 0.0024)),
    ((20, 0.0040, 0.0040), (19.999, 0.0069, 0.0035)),
]


@pytest.fixture(scope='session')
def table_2_1():
    """(Kp rows, Kv rows) of Table 2.1, row = joint under test, column = joint."""
    return TABLE_2_1_KP, TABLE_2_1_KV


@pytest.fixture(scope='session')
def table_3_1():
    """Per joint ((Kp, Kv, Ki) initial, (Kp, Kv, Ki) final) of Table 3.1."""
    return TABLE_3_1
