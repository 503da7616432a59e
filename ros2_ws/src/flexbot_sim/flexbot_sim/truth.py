"""The plant's truth: flexbot_sim's own parameter file (config/m16ib20_truth.yaml).

Only the simulator reads it (DESIGN.md section 7). It has the schema of the nominal file of
flexbot_description (:func:`flexbot_description.params.params_from_dict`) and says, number by
number, what the simulated robot really is. Tests may load it to judge an estimate; no node but
the sim may. No rclpy here.
"""
import os

from flexbot_description.params import RobotParams, load_robot_params

TRUTH_FILE = 'm16ib20_truth.yaml'


def truth_params_path() -> str:
    """config/m16ib20_truth.yaml of this package: next to the module in a source tree, else the
    installed share directory."""
    here = os.path.dirname(os.path.realpath(__file__))
    candidate = os.path.join(os.path.dirname(here), 'config', TRUTH_FILE)
    if os.path.isfile(candidate):
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate2 = os.path.join(get_package_share_directory('flexbot_sim'), 'config',
                                  TRUTH_FILE)
        if os.path.isfile(candidate2):
            return candidate2
    except Exception:  # noqa: BLE001 - not installed / no ament index: report below
        pass
    raise ValueError(f'truth parameter file not found (looked at {candidate} and the '
                     'flexbot_sim share directory)')


def load_truth_params(path: str | None = None) -> RobotParams:
    """The simulated plant's parameters (default: this package's truth file)."""
    return load_robot_params(path or truth_params_path())
