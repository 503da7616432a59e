"""Joint and link names of the arm, defined once (DESIGN.md section 3: `joint_1` ... `joint_6`).

Every package takes the names from here: the simulator's state order, the servo's gains and
commands, the tuners' goals. No rclpy here.
"""
import numpy as np

N_JOINTS = 6
JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, N_JOINTS + 1))
LINK_NAMES = ('base_link',) + tuple(f'link_{i}' for i in range(1, N_JOINTS + 1))


def joint_index(joint) -> int:
    """0-based index of a joint given as 0..5 or 'joint_1'..'joint_6'; ValueError otherwise."""
    if isinstance(joint, str):
        if joint not in JOINT_NAMES:
            raise ValueError(f'unknown joint {joint!r}; known: {list(JOINT_NAMES)}')
        return JOINT_NAMES.index(joint)
    if isinstance(joint, (bool, np.bool_)) or not isinstance(joint, (int, np.integer)):
        raise ValueError(f'joint must be an index 0..5 or a joint name, got {joint!r}')
    if not 0 <= int(joint) < N_JOINTS:
        raise ValueError(f'joint index {joint} out of range 0..{N_JOINTS - 1}')
    return int(joint)
