"""Robot parameter files of the FANUC M-16iB/20-like arm: one schema, two files.

* the NOMINAL model (this package's ``config/m16ib20_nominal.yaml``, the default of
  :func:`load_robot_params`): what a user of a real M-16iB knows from catalogues and CAD, the
  model the servo, the tuners and the identification start from (DESIGN.md section 7);
* the plant's TRUTH (flexbot_sim's ``config/m16ib20_truth.yaml``): read by the simulator only.

A file holds every physical number of the model: the per-joint
parameters of the two-mass model of each joint (Fig. 2.1, eqs. 2.2 and 2.9-2.10: gear ratio N,
rotor inertia J_m, motor damping d_m, reducer stiffness k_j and damping d_j, viscous and Coulomb
friction on both sides, transmission error q~ = A sin(h theta_m + phi)), encoder resolution,
joint limits, the kinematics of DESIGN.md section 4 with link inertials, the default payload,
the IMU noise figures (ADIS16400 datasheet) and named postures.  Each number carries its source
or rationale (in the nominal file: its deviation from what the robot really is) as a YAML
comment.  Sections the schema does not know (e.g. truth-only dynamics) are kept in ``raw``.

``load_robot_params`` validates the file and returns a :class:`RobotParams` with numpy arrays;
every problem raises ``ValueError`` naming the offending key.  No rclpy here.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import yaml

from .joints import JOINT_NAMES, LINK_NAMES, N_JOINTS

NOMINAL_FILE = 'm16ib20_nominal.yaml'

# Per-joint arrays: key -> must the values be strictly positive?
_JOINT_KEYS_POSITIVE = {
    'gear_ratio': True,
    'motor_inertia': True,
    'motor_damping': False,      # >= 0 (may be switched off)
    'motor_coulomb': False,
    'joint_stiffness': True,
    'joint_damping': False,
    'load_damping': False,
    'load_coulomb': False,
    'torque_limit': True,
    'te_amplitude': False,
    'te_harmonic': True,
    'te_phase': None,            # any finite value
    'encoder_counts': True,
    'position_lower': None,
    'position_upper': None,
    'velocity_limit': True,
    'coulomb_velocity': True,
}


@dataclass
class LinkInertial:
    """Mass [kg], centre of mass [m] in the link frame, inertia about the COM in link axes:
    3x3 [kg m^2]."""
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass
class Payload:
    """Payload rigidly attached to tool0: mass [kg], COM in tool0 [m], radius of gyration [m]
    (inertia about the COM = mass * radius_of_gyration^2 * I3)."""
    mass: float
    com: np.ndarray
    radius_of_gyration: float


@dataclass
class ImuParams:
    """ADIS16400-class IMU figures, SI units: noise densities [rad/s/sqrt(Hz)] and
    [m/s^2/sqrt(Hz)], noise-equivalent bandwidth [Hz], 1-sigma of the constant bias drawn per
    axis at reset [rad/s], [m/s^2]."""
    gyro_noise_density: float
    accel_noise_density: float
    bandwidth_hz: float
    gyro_bias_sigma: float
    accel_bias_sigma: float


@dataclass
class RobotParams:
    """Every physical number of the robot (see the parameter file for sources).

    Per-joint arrays have shape (6,) in the order joint_1..joint_6; units SI, motor side for
    motor_* and torque_limit, load side for joint_*/load_*/te_amplitude/position_*/velocity_*.
    ``coulomb_velocity`` is the load-side joint speed [rad/s] of the tanh smoothing of both
    Coulomb terms (the motor side uses N times it, i.e. the same reducer speed).
    """
    joint_names: np.ndarray
    gear_ratio: np.ndarray
    motor_inertia: np.ndarray
    motor_damping: np.ndarray
    motor_coulomb: np.ndarray
    joint_stiffness: np.ndarray
    joint_damping: np.ndarray
    load_damping: np.ndarray
    load_coulomb: np.ndarray
    torque_limit: np.ndarray
    te_amplitude: np.ndarray
    te_harmonic: np.ndarray
    te_phase: np.ndarray
    encoder_counts: np.ndarray
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limit: np.ndarray
    coulomb_velocity: np.ndarray
    # kinematics (DESIGN.md section 4)
    base_height: float
    joint_origin_xyz: np.ndarray      # (6, 3)
    joint_axis: np.ndarray            # (6, 3)
    tool0_rpy: np.ndarray             # (3,) flange -> tool0
    links: dict                       # name -> LinkInertial
    payload: Payload
    imu: ImuParams
    gravity: float
    postures: dict                    # name -> (6,) load-side joint positions [rad]
    source_path: str = ''
    raw: dict = field(default_factory=dict, repr=False)

    def posture(self, name: str) -> np.ndarray:
        """A copy of the named posture; ValueError for an unknown name."""
        if name not in self.postures:
            raise ValueError(f'unknown posture {name!r}; known: {sorted(self.postures)}')
        return self.postures[name].copy()


def default_params_path() -> str:
    """This package's nominal parameter file (config/m16ib20_nominal.yaml): next to this module
    in a source tree, else the installed share directory (ament_index_python)."""
    return package_file('config', NOMINAL_FILE)


def package_file(*parts) -> str:
    """A data file of flexbot_description (``config/...``, ``urdf/...``) in the source tree or
    the installed share directory; ValueError naming both places when it is in neither."""
    here = os.path.dirname(os.path.realpath(__file__))
    candidate = os.path.join(os.path.dirname(here), *parts)
    if os.path.isfile(candidate):
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate2 = os.path.join(get_package_share_directory('flexbot_description'), *parts)
        if os.path.isfile(candidate2):
            return candidate2
    except Exception:  # noqa: BLE001 - not installed / no ament index: report below
        pass
    raise ValueError(f'{os.path.join(*parts)} not found (looked at {candidate} and the '
                     'flexbot_description share directory)')


def _get(d: dict, key: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise ValueError(f"parameter file: missing key '{where}{key}'")
    return d[key]


def _array(value, key: str, shape: tuple, positive: bool | None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'parameter {key!r}: not numeric ({exc})') from None
    if arr.shape != shape:
        raise ValueError(f'parameter {key!r}: expected shape {shape}, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'parameter {key!r}: non-finite value in {arr.tolist()}')
    if positive is True and not np.all(arr > 0):
        raise ValueError(f'parameter {key!r}: must be > 0, got {arr.tolist()}')
    if positive is False and not np.all(arr >= 0):
        raise ValueError(f'parameter {key!r}: must be >= 0, got {arr.tolist()}')
    return arr


def _scalar(value, key: str, positive: bool | None) -> float:
    return float(_array(value, key, (), positive))


def params_from_dict(raw: dict, source_path: str = '') -> RobotParams:
    """Validate a parsed parameter file and build :class:`RobotParams`."""
    if not isinstance(raw, dict):
        raise ValueError('parameter file: top level must be a mapping')
    names = _get(raw, 'joint_names', '')
    if list(names) != list(JOINT_NAMES):
        raise ValueError(f"parameter 'joint_names': expected {list(JOINT_NAMES)}, got {names}")
    joints = _get(raw, 'joints', '')
    values = {}
    for key, positive in _JOINT_KEYS_POSITIVE.items():
        values[key] = _array(_get(joints, key, 'joints.'), f'joints.{key}', (N_JOINTS,),
                             positive)
    if not np.all(values['position_lower'] < values['position_upper']):
        raise ValueError("parameter 'joints.position_lower/position_upper': lower must be "
                         'below upper for every joint')
    if not np.all(values['encoder_counts'] == np.round(values['encoder_counts'])):
        raise ValueError("parameter 'joints.encoder_counts': must be integers")
    if not np.all(values['te_harmonic'] == np.round(values['te_harmonic'])):
        raise ValueError("parameter 'joints.te_harmonic': must be integers")

    kin = _get(raw, 'kinematics', '')
    base_height = _scalar(_get(kin, 'base_height', 'kinematics.'), 'kinematics.base_height',
                          True)
    origins = _array(_get(kin, 'joint_origin_xyz', 'kinematics.'),
                     'kinematics.joint_origin_xyz', (N_JOINTS, 3), None)
    axes = _array(_get(kin, 'joint_axis', 'kinematics.'), 'kinematics.joint_axis',
                  (N_JOINTS, 3), None)
    if not np.allclose(np.linalg.norm(axes, axis=1), 1.0):
        raise ValueError("parameter 'kinematics.joint_axis': every axis must be a unit vector")
    tool_rpy_raw = _get(kin, 'tool0_rpy', 'kinematics.')
    tool_rpy = _array([_angle(v, 'kinematics.tool0_rpy') for v in tool_rpy_raw]
                      if isinstance(tool_rpy_raw, list) else tool_rpy_raw,
                      'kinematics.tool0_rpy', (3,), None)

    links_raw = _get(raw, 'links', '')
    links = {}
    for name in LINK_NAMES:
        lr = _get(links_raw, name, 'links.')
        mass = _scalar(_get(lr, 'mass', f'links.{name}.'), f'links.{name}.mass', True)
        com = _array(_get(lr, 'com', f'links.{name}.'), f'links.{name}.com', (3,), None)
        ivec = _array(_get(lr, 'inertia', f'links.{name}.'), f'links.{name}.inertia', (6,),
                      None)
        ixx, iyy, izz, ixy, ixz, iyz = ivec
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        eig = np.linalg.eigvalsh(inertia)
        if eig.min() <= 0 or (eig.sum() - 2 * eig.max()) < -1e-12:
            raise ValueError(f"parameter 'links.{name}.inertia': not a physical inertia "
                             f'(eigenvalues {eig.tolist()} must be > 0 and satisfy the '
                             'triangle inequality)')
        links[name] = LinkInertial(mass, com, inertia)

    pl = _get(raw, 'payload', '')
    payload = Payload(_scalar(_get(pl, 'mass', 'payload.'), 'payload.mass', False),
                      _array(_get(pl, 'com', 'payload.'), 'payload.com', (3,), None),
                      _scalar(_get(pl, 'radius_of_gyration', 'payload.'),
                              'payload.radius_of_gyration', False))

    im = _get(raw, 'imu', '')
    imu = ImuParams(*[_scalar(_get(im, k, 'imu.'), f'imu.{k}', p) for k, p in (
        ('gyro_noise_density', False), ('accel_noise_density', False), ('bandwidth_hz', True),
        ('gyro_bias_sigma', False), ('accel_bias_sigma', False))])

    gravity = _scalar(_get(raw, 'gravity', ''), 'gravity', True)

    postures_raw = _get(raw, 'postures', '')
    if not isinstance(postures_raw, dict) or not postures_raw:
        raise ValueError("parameter 'postures': must be a non-empty mapping name -> 6 angles")
    postures = {}
    for pname, pval in postures_raw.items():
        arr = _array(pval, f'postures.{pname}', (N_JOINTS,), None)
        bad = (arr < values['position_lower']) | (arr > values['position_upper'])
        if bad.any():
            raise ValueError(f"parameter 'postures.{pname}': outside the joint limits at "
                             f'{[JOINT_NAMES[i] for i in np.flatnonzero(bad)]}')
        postures[str(pname)] = arr
    for required in ('home', 'identification'):
        if required not in postures:
            raise ValueError(f"parameter file: missing key 'postures.{required}'")

    return RobotParams(joint_names=np.array(JOINT_NAMES), **values, base_height=base_height,
                       joint_origin_xyz=origins, joint_axis=axes, tool0_rpy=tool_rpy,
                       links=links, payload=payload, imu=imu, gravity=gravity,
                       postures=postures, source_path=source_path, raw=raw)


def _angle(v, key):
    """Angles in the file may be numbers or the strings 'pi', '-pi/2', ... (exact)."""
    if isinstance(v, str):
        s = v.replace(' ', '')
        table = {'pi': math.pi, '-pi': -math.pi, 'pi/2': math.pi / 2, '-pi/2': -math.pi / 2,
                 '0': 0.0}
        if s not in table:
            raise ValueError(f'parameter {key!r}: cannot read angle {v!r}')
        return table[s]
    return v


def load_robot_params(path: str | None = None) -> RobotParams:
    """Load and validate a robot parameter file (default: the NOMINAL model,
    config/m16ib20_nominal.yaml of this package)."""
    if path is None:
        path = default_params_path()
    if not os.path.isfile(path):
        raise ValueError(f'robot parameter file not found: {path}')
    with open(path, encoding='utf-8') as fh:
        try:
            raw = yaml.safe_load(fh)
        except yaml.YAMLError as exc:
            raise ValueError(f'robot parameter file {path}: invalid YAML ({exc})') from None
    return params_from_dict(raw, source_path=path)
