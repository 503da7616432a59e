"""The rest after a reset: the samples a holding servo spends, answered by the sim (no rclpy).

A task iteration starts a fixed number of samples after the sim's reset, with the servo
commanding one constant torque (the start's feedforward) to every sample meanwhile, so that
every iteration begins from the same state (flexbot_control.servo_node, ``settle_samples``).
Those samples carry no feedback: the torque does not depend on what the sensors read. The sim
steps them itself inside the reset (Reset.rest_samples) and publishes each as in lockstep,
without a round trip to the servo per sample (flexbot_sim.sim_node.SimNode.on_reset).

A tuning run resets to the same start under the same torque before every iteration, so the
rest repeats sample for sample; :class:`RestCache` keeps the state after it (:func:`snapshot`
of every array and scalar attribute of the robot and its sensors) with what its samples
published, and :func:`restore` puts the state back: the samples are sent again from the
record (~3 ms for 400 instead of ~18 ms of physics and sensor readings). Python has no generic
deep "state" copy that keeps the views between an object's arrays (the robot's q, dq, theta...
are views of one state vector), hence the copy attribute by attribute into the existing arrays,
written here.
"""
from __future__ import annotations

import copy
from collections import OrderedDict

import numpy as np

_SCALARS = (bool, int, float, complex, str, bytes, type(None), np.bool_, np.integer,
            np.floating)


def snapshot(obj) -> dict:
    """Copies of every array and scalar attribute of ``obj`` (and the state of a numpy
    Generator attribute): what :func:`restore` puts back."""
    out = {}
    for name, v in vars(obj).items():
        if isinstance(v, np.ndarray):
            out[name] = v.copy()
        elif isinstance(v, _SCALARS):
            out[name] = v
        elif isinstance(v, np.random.Generator):
            out[name] = _Rng(copy.deepcopy(v.bit_generator.state))
    return out


def restore(obj, state: dict) -> None:
    """Put a :func:`snapshot` back: arrays copied into the existing ones (views of them stay
    views), scalars set, a Generator's state set."""
    for name, v in state.items():
        cur = getattr(obj, name, None)
        if isinstance(v, _Rng):
            cur.bit_generator.state = copy.deepcopy(v.state)
        elif isinstance(v, np.ndarray):
            if (isinstance(cur, np.ndarray) and cur.shape == v.shape and cur.dtype == v.dtype
                    and cur.flags.writeable):
                np.copyto(cur, v)
            else:
                setattr(obj, name, v.copy())
        else:
            setattr(obj, name, v)


class _Rng:
    __slots__ = ('state',)

    def __init__(self, state):
        self.state = state


class RestCache:
    """The states after a reset and its rest, by the request that made them, each with what the
    rest published (least recently used first out). A key must name everything the state
    depends on (posture, torque, samples, seed, the robot's brakes, payload and switches: the
    sim node builds it)."""

    def __init__(self, size: int = 4):
        if int(size) < 1:
            raise ValueError(f'cache size must be >= 1, got {size}')
        self.size = int(size)
        self._entries: OrderedDict = OrderedDict()
        self.hits = self.misses = 0

    def lookup(self, key):
        """(states, record) stored for ``key``, or None."""
        entry = self._entries.get(key)
        if entry is None:
            self.misses += 1
            return None
        self._entries.move_to_end(key)
        self.hits += 1
        return entry

    @staticmethod
    def restore(entry, objs) -> None:
        """Put the states of a :meth:`lookup` entry back into ``objs`` (the objects they were
        taken from, in the same order)."""
        for obj, st in zip(objs, entry[0]):
            restore(obj, st)

    def put(self, key, objs, record=None) -> None:
        self._entries[key] = (tuple(snapshot(o) for o in objs), record)
        self._entries.move_to_end(key)
        while len(self._entries) > self.size:
            self._entries.popitem(last=False)

    def clear(self) -> None:
        self._entries.clear()
