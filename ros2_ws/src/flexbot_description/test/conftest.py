"""Shared fixtures of the flexbot_description unit tests (no ROS)."""
import pytest

from flexbot_description.params import load_robot_params


@pytest.fixture(scope='session')
def params():
    """The nominal model of the package, loaded once."""
    return load_robot_params()
