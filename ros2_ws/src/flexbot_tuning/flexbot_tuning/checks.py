"""Argument checks shared by the shaping modules (ILC, trajectory modification): a bad value
raises ``ValueError`` naming the argument and what was wrong, before anything is computed, so
a service handler can hand the message back unchanged (README: bad input changes nothing).

No rclpy here.
"""
from __future__ import annotations

import numpy as np

__all__ = ['positive', 'finite', 'signal']


def finite(name, v) -> float:
    """``v`` as a finite float."""
    try:
        v = float(v)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a number, got {v!r}') from exc
    if not np.isfinite(v):
        raise ValueError(f'{name} must be finite, got {v!r}')
    return v


def positive(name, v) -> float:
    """``v`` as a finite float > 0."""
    try:
        v = float(v)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a number, got {v!r}') from exc
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f'{name} must be finite and > 0, got {v!r}')
    return v


def signal(name, x, n=None) -> np.ndarray:
    """``x`` as a 1-D float array of one joint's samples over time: at least 2 samples,
    exactly ``n`` if given, all finite (the first bad sample is named)."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a numeric array') from exc
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D (one joint, samples over time), got shape '
                         f'{arr.shape}')
    if arr.size < 2:
        raise ValueError(f'{name} needs at least 2 samples, got {arr.size}')
    if n is not None and arr.size != n:
        raise ValueError(f'{name} has {arr.size} samples, expected {n}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} has a non-finite value at sample '
                         f'{int(np.flatnonzero(~np.isfinite(arr))[0])}')
    return arr
