"""The ``/flexbot/tuning/check_dob`` computation (flexbot_msgs/srv/CheckDob), no rclpy.

:func:`check_dob` is the request -> reply logic as a plain function; :func:`fill_response` puts
its reply (or the reason of a refusal) into a CheckDob response, so a node's callback is one
line (the tuner node hosts the service; ``ros2 run flexbot_tuning dob_range --serve`` serves it
alone).

What it answers: is the DOB framework of Fig 4.3 (eq 4.3) with the joint's fixed controller C
(eq 4.9), the tuned C_t (eq 4.10) and Q of eq 4.11 guaranteed stable by the small-gain analysis
of sec 4.3 (flexbot_tuning.dob_analysis.analyze_dob: C stabilises G, Q stable, eq 4.6, C_t^-1
stable, eq 4.7; eq 4.8 informational), in continuous time and sampled as the servo runs it?

* The plant G (u -> dtheta_m): an identified model of the joint when the caller has one
  (``plant``: a continuous python-control transfer function, e.g. the fifth-order fit of sec 4.4
  from flexbot_tuning.fitting), else the NOMINAL two-mass model of eq 2.7
  (flexbot_description, DESIGN.md sec 7) at the identification posture
  [0, 0.6, 0.6, 0, -pi/2, 0] rad with the file's 2 kg payload (``posture`` overrides it).  The
  reply's message names which.
* C: ``baseline_gains`` unless all three are zero; then the gains the servo runs now
  (``servo_gains``, what servo/get_gains returned, given by the caller), else Table 3.1's
  initial gains (said so in the message).
* The sampled evaluation uses the lockstep loop (zero-order hold, no extra delay:
  ``delay_samples`` 0), as the servo's own set_gains check does.  A real drive adds delay (the
  truth's current loop and 0.25 ms transport delay): pass ``delay_samples`` to see its effect.

Bad input (unknown joint, non-finite or negative gains, a Q bandwidth <= 0 (other than the 0 that
means 20 Hz) or above a quarter of the sample rate, a malformed plant) raises ValueError with
the reason; :func:`fill_response` turns it into success=false.  Kv_t = 0 is no bad input but a
verdict: C_t^-1 improper, not guaranteed (``ct_minimum_phase`` false).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import dob_analysis as da

JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))
IDENTIFICATION_POSTURE = 'identification'

__all__ = ['CheckDobReply', 'check_dob', 'fill_response', 'request_to_kwargs']


@dataclass
class CheckDobReply:
    """The fields of CheckDob's response (success is True for a reply; see fill_response)."""
    message: str
    guaranteed: bool
    guaranteed_continuous: bool
    guaranteed_sampled: bool
    failed_condition: str
    condition_4_6: float
    condition_4_7: float
    condition_4_8: float
    sampled_condition_4_6: float
    sampled_condition_4_7: float
    ct_minimum_phase: bool
    c_stabilises_g: bool
    q_stable: bool
    c_gains: tuple = ()
    ct_gains: tuple = ()
    q_bandwidth_hz: float = da.Q_BANDWIDTH_HZ
    analysis: object = field(default=None, repr=False)


def _joint(joint) -> int:
    if not isinstance(joint, str) or joint not in JOINT_NAMES:
        raise ValueError(f'unknown joint {joint!r}; known: {list(JOINT_NAMES)}')
    return JOINT_NAMES.index(joint)


def _triple(name, gains):
    """(kp, kv, ki) from a JointGains-like object, a dict or a 3-sequence: finite, >= 0."""
    if hasattr(gains, 'kp') and hasattr(gains, 'kv') and hasattr(gains, 'ki'):
        vals = (gains.kp, gains.kv, gains.ki)
    elif isinstance(gains, dict):
        try:
            vals = (gains['kp'], gains['kv'], gains['ki'])
        except KeyError as exc:
            raise ValueError(f'{name} needs kp, kv, ki, got {sorted(gains)}') from exc
    else:
        try:
            vals = tuple(gains)
        except TypeError as exc:
            raise ValueError(f'{name} must be three gains (kp, kv, ki), got {gains!r}') from exc
        if len(vals) != 3:
            raise ValueError(f'{name} must be three gains (kp, kv, ki), got {gains!r}')
    out = []
    for k, v in zip(('kp', 'kv', 'ki'), vals):
        try:
            f = float(v)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{name} {k} must be a number, got {v!r}') from exc
        if not math.isfinite(f):
            raise ValueError(f'{name} {k} must be finite, got {v!r}')
        if f < 0.0:
            raise ValueError(f'{name} {k} must be >= 0 (motor-side gains of eq 2.12), got {f:g}')
        out.append(f)
    return tuple(out)


def _q_bandwidth(q, dt):
    try:
        f = float(q)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'q_bandwidth must be a number of Hz, got {q!r}') from exc
    if f == 0.0:
        return da.Q_BANDWIDTH_HZ
    if not math.isfinite(f) or f <= 0.0 or f > 0.25 / dt:
        raise ValueError(f'q_bandwidth must be in (0, {0.25 / dt:g}] Hz (a quarter of the '
                         f'{1 / dt:g} Hz sample rate; 0 = {da.Q_BANDWIDTH_HZ:g} Hz), got {q!r}')
    return f


def _baseline(j, baseline_gains, servo_gains):
    """C and a phrase saying where it came from."""
    if baseline_gains is not None:
        c = _triple('baseline_gains', baseline_gains)
        if any(c):
            return c, 'C as given'
    if servo_gains is not None:
        name = JOINT_NAMES[j]
        if isinstance(servo_gains, dict) and name in servo_gains:
            return _triple(f'servo gains of {name}', servo_gains[name]), "C = the servo's gains"
        if isinstance(servo_gains, dict) and 'kp' in servo_gains:
            g = {k: np.asarray(servo_gains[k], float)[j] for k in ('kp', 'kv', 'ki')}
            return _triple(f'servo gains of {name}', g), "C = the servo's gains"
        for item in servo_gains:
            if getattr(item, 'name', None) == name:
                return _triple(f'servo gains of {name}', item), "C = the servo's gains"
        raise ValueError(f'the servo gains given have no entry for {name}')
    from flexbot_control.cascade import TABLE_3_1_INITIAL as t
    return ((float(t['kp'][j]), float(t['kv'][j]), float(t['ki'][j])),
            "C = Table 3.1 initial gains (the servo's were not available)")


def check_dob(joint, tuned_gains, baseline_gains=None, q_bandwidth=0.0, *, servo_gains=None,
              plant=None, params=None, posture=None, dt=da.SAMPLE_TIME,
              delay_samples=0) -> CheckDobReply:
    """The CheckDob request -> reply (module docstring).  ValueError on bad input."""
    j = _joint(joint)
    ct = _triple('tuned_gains', tuned_gains)
    dt = da._dt(dt)
    fq = _q_bandwidth(q_bandwidth, dt)
    c, c_from = _baseline(j, baseline_gains, servo_gains)
    if min(c) <= 0.0:
        raise ValueError(f'the fixed controller C (eq 4.9) needs Kp, Kv, Ki > 0, got '
                         f'kp={c[0]:g}, kv={c[1]:g}, ki={c[2]:g} ({c_from})')
    if plant is not None:
        g = da._tf('plant', plant, continuous=True)
        g_from = 'G = the identified plant given'
    else:
        g = da.nominal_joint_plant(joint, posture, params)
        where = 'the identification posture [0, 0.6, 0.6, 0, -pi/2, 0]' if posture is None \
            else f'posture {posture!r}'
        g_from = f'G = the nominal two-mass model (eq 2.7) at {where}'
    head = (f'{joint}: C_t (Kp {ct[0]:g}, Kv {ct[1]:g}, Ki {ct[2]:g}), {c_from} '
            f'(Kp {c[0]:g}, Kv {c[1]:g}, Ki {c[2]:g}), Q {fq:g} Hz, {g_from}, sampled at '
            f'{dt:g} s with {int(delay_samples)} samples of delay')
    if ct[1] == 0.0:       # a verdict, not an error: C_t^-1 improper
        why = ('C_t^-1 stable fails: Kv_t = 0 makes C_t = Ki (s + Kp)/s^2 of relative degree '
               '1, its inverse improper (sec 4.3 limitation 1)')
        nan = float('nan')
        return CheckDobReply(f'{head}: NOT guaranteed ({why})', False, False, False, why,
                             nan, nan, nan, nan, nan, False, True, True, c, ct, fq)
    a = da.analyze_dob(g, c, ct, fq, dt, delay_samples)
    cont, samp = a.continuous, a.sampled

    def check(ev, name):
        return next(x for x in ev.checks if x.name == name).ok
    verdict = 'GUARANTEED STABLE' if a.guaranteed else 'NOT guaranteed'
    msg = f'{head}: {verdict}' + ('' if a.guaranteed else f' ({a.failed})')
    return CheckDobReply(
        message=msg, guaranteed=a.guaranteed, guaranteed_continuous=cont.guaranteed,
        guaranteed_sampled=samp.guaranteed, failed_condition=a.failed or '',
        condition_4_6=cont.margins['eq 4.6'].norm, condition_4_7=cont.margins['eq 4.7'].norm,
        condition_4_8=cont.margins['eq 4.8'].norm,
        sampled_condition_4_6=samp.margins['eq 4.6'].norm,
        sampled_condition_4_7=samp.margins['eq 4.7'].norm,
        ct_minimum_phase=check(cont, 'C_t^-1 stable') and check(samp, 'C_t^-1 stable'),
        c_stabilises_g=check(cont, 'C stabilises G') and check(samp, 'C stabilises G'),
        q_stable=check(cont, 'Q stable') and check(samp, 'Q stable'),
        c_gains=c, ct_gains=ct, q_bandwidth_hz=fq, analysis=a)


def request_to_kwargs(request) -> dict:
    """The arguments of :func:`check_dob` from a CheckDob request."""
    return {'joint': request.joint, 'tuned_gains': request.tuned_gains,
            'baseline_gains': request.baseline_gains, 'q_bandwidth': request.q_bandwidth}


_FIELDS = ('message', 'guaranteed', 'guaranteed_continuous', 'guaranteed_sampled',
           'failed_condition', 'condition_4_6', 'condition_4_7', 'condition_4_8',
           'sampled_condition_4_6', 'sampled_condition_4_7', 'ct_minimum_phase',
           'c_stabilises_g', 'q_stable')


def fill_response(request, response, **kwargs):
    """Answer a CheckDob request into ``response`` (returned): success true with every field,
    or success false with the reason (bad input; every other field left at its default).
    ``kwargs`` go to :func:`check_dob` (servo_gains, plant, params, posture, dt,
    delay_samples)."""
    try:
        reply = check_dob(**request_to_kwargs(request), **kwargs)
    except ValueError as exc:
        response.success = False
        response.message = f'check_dob refused: {exc}'
        return response
    response.success = True
    for f in _FIELDS:
        setattr(response, f, getattr(reply, f))
    return response
