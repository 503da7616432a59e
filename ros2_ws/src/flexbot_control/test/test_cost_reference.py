"""iteration_metrics against a verbatim copy of its implementation before the speed-up of
issue 12 item 7 (flexbot_control/cost.py at commit cb097ce, the helpers renamed _ref_*): every
value it returns must be the same bits, as the README quotes costs to the last digit, and bad
input must give the same error.  Random series of the arc's size and of small sizes, with and
without the load side, the torque, the gear ratio; C- and F-ordered and strided inputs."""

import numpy as np
import pytest

from flexbot_control.cost import iteration_metrics

W1_DEFAULT = 1.0
W2_DEFAULT = 0.3


# ---------------------------------------------------------------- the reference, verbatim

def _ref_series(name, a, shape=None):
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a numeric array') from exc
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ValueError(f'{name} must have shape (T, n_joints) with T >= 1, got {arr.shape}')
    if shape is not None and arr.shape != shape:
        raise ValueError(f'{name} must have shape {shape} like theta_ref, got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        i, j = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f'{name} has a non-finite value at sample {i}, joint {j + 1}')
    return arr


def _ref_weights(name, w, n):
    arr = np.asarray(w, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f'{name} must be a non-negative scalar or {n} per-joint weights, got '
                         f'{w!r}')
    return arr


def _ref_limits(torque_limit, n):
    lim = np.asarray(torque_limit, dtype=float)
    if lim.ndim == 0:
        lim = np.full(n, float(lim))
    if lim.shape != (n,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
        raise ValueError(f'torque_limit must be > 0 (scalar or {n} per joint), got '
                         f'{torque_limit!r}')
    return lim


def _ref_iteration_cost(e_m, de_m, w1=W1_DEFAULT, w2=W2_DEFAULT):
    """(J, per-joint J) of eq 3.27 from error series e_m, de_m of shape (T, n)."""
    e_m = _ref_series('e_m', e_m)
    de_m = _ref_series('de_m', de_m, e_m.shape)
    n = e_m.shape[1]
    per_joint = _ref_weights('w1', w1, n) * np.einsum('tj,tj->j', e_m, e_m) + \
        _ref_weights('w2', w2, n) * np.einsum('tj,tj->j', de_m, de_m)
    return float(per_joint.sum()), per_joint


def ref_iteration_metrics(theta_ref, dtheta_ref, theta, dtheta, q_ref=None, q=None, tau=None,
                      torque_limit=np.inf, w1=W1_DEFAULT, w2=W2_DEFAULT, gear_ratio=None,
                      dt=None) -> dict:
    """Everything an iteration result reports, from the recorded series (all (T, n), SI units).

    theta_ref/dtheta_ref/theta/dtheta: motor side [rad, rad/s]; q_ref/q: load side [rad] (optional,
    the ground truth, for evaluation); tau: applied motor torque [N m] (optional); torque_limit per
    joint.  Returns a dict of floats and (n,) arrays:
    cost, cost_per_joint (eq 3.27, weights w1, w2), w1, w2, motor_rms, motor_max, motor_vel_rms,
    motor_vel_max, load_rms, load_max (NaN when no load side), load_cost and
    load_cost_per_joint (the load-side cost of the module docstring; NaN without the load side or
    without gear_ratio and dt), peak_torque, saturation_count (samples with |tau| >= limit; zeros
    when no tau), samples.
    """
    theta_ref = _ref_series('theta_ref', theta_ref)
    shape = theta_ref.shape
    n = shape[1]
    e = theta_ref - _ref_series('theta', theta, shape)
    de = _ref_series('dtheta_ref', dtheta_ref, shape) - _ref_series('dtheta', dtheta, shape)
    w1a, w2a = _ref_weights('w1', w1, n), _ref_weights('w2', w2, n)
    cost, per_joint = _ref_iteration_cost(e, de, w1a, w2a)
    out = {
        'cost': cost,
        'cost_per_joint': per_joint,
        'w1': w1a,
        'w2': w2a,
        'samples': shape[0],
        'motor_rms': np.sqrt(np.mean(e * e, axis=0)),
        'motor_max': np.max(np.abs(e), axis=0),
        'motor_vel_rms': np.sqrt(np.mean(de * de, axis=0)),
        'motor_vel_max': np.max(np.abs(de), axis=0),
    }
    if (q_ref is None) != (q is None):
        raise ValueError('give both q_ref and q (load side) or neither')
    if q_ref is not None:
        el = _ref_series('q_ref', q_ref, shape) - _ref_series('q', q, shape)
        out['load_rms'] = np.sqrt(np.mean(el * el, axis=0))
        out['load_max'] = np.max(np.abs(el), axis=0)
    else:
        out['load_rms'] = np.full(n, np.nan)
        out['load_max'] = np.full(n, np.nan)
    out['load_cost'] = float('nan')
    out['load_cost_per_joint'] = np.full(n, np.nan)
    if q_ref is not None and gear_ratio is not None and dt is not None:
        gr = np.asarray(gear_ratio, dtype=float)
        if gr.shape != (n,) or not np.all(np.isfinite(gr)) or np.any(gr <= 0):
            raise ValueError(f'gear_ratio must be {n} finite values > 0, got {gear_ratio!r}')
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f'dt must be finite and > 0, got {dt!r}')
        em = el * gr
        dem = np.gradient(em, dt, axis=0) if shape[0] > 1 else np.zeros_like(em)
        out['load_cost'], out['load_cost_per_joint'] = _ref_iteration_cost(em, dem, w1a, w2a)
    lim = _ref_limits(torque_limit, n)
    if tau is not None:
        tau = _ref_series('tau', tau, shape)
        a = np.abs(tau)
        out['peak_torque'] = np.max(a, axis=0)
        # a sample counts as saturated when it sits at the limit (relative tolerance for roundoff)
        out['saturation_count'] = np.count_nonzero(a >= lim * (1.0 - 1e-9), axis=0)
    else:
        out['peak_torque'] = np.full(n, np.nan)
        out['saturation_count'] = np.zeros(n, dtype=int)
    return out


# ---------------------------------------------------------------- the comparison

def assert_same_bits(got, ref):
    """Same keys in the same order; each value of the same type, dtype, shape and bytes (so
    -0.0 != 0.0 and NaN == NaN only as the same NaN)."""
    assert list(got) == list(ref)
    for key, r in ref.items():
        g = got[key]
        assert type(g) is type(r), key
        if isinstance(r, np.ndarray):
            assert g.dtype == r.dtype and g.shape == r.shape, key
            assert g.tobytes() == r.tobytes(), (key, g, r)
        else:
            assert np.float64(g).tobytes() == np.float64(r).tobytes(), (key, g, r)


def series(rng, T, n, scale=1e-3, order='C'):
    return np.asarray(rng.standard_normal((T, n)) * scale, order=order)


def case(rng, T=5001, n=6, order='C', load=True, torque=True, gear=True, w=(1.0, 0.3)):
    """Arguments like ServoCore.result's: references, the motor following them with small
    errors, the load side, torques some of which sit at the limit."""
    theta_ref = np.cumsum(series(rng, T, n, 1e-2), axis=0)
    dtheta_ref = series(rng, T, n, 1.0)
    args = [np.asarray(theta_ref, order=order), np.asarray(dtheta_ref, order=order),
            np.asarray(theta_ref + series(rng, T, n, 1e-4), order=order),
            np.asarray(dtheta_ref + series(rng, T, n, 1e-2), order=order)]
    kw = {'w1': w[0], 'w2': w[1]}
    if load:
        q_ref = theta_ref / 100.0
        kw['q_ref'] = np.asarray(q_ref, order=order)
        kw['q'] = np.asarray(q_ref + series(rng, T, n, 1e-6), order=order)
    if torque:
        lim = np.linspace(5.0, 30.0, n)
        tau = np.clip(series(rng, T, n, 10.0), -lim, lim)
        kw['tau'] = np.asarray(tau, order=order)
        kw['torque_limit'] = lim
    if gear:
        kw['gear_ratio'] = np.linspace(50.0, 120.0, n)
        kw['dt'] = 1e-3
    return args, kw


def compare(args, kw):
    assert_same_bits(iteration_metrics(*args, **kw), ref_iteration_metrics(*args, **kw))


@pytest.mark.parametrize('seed', range(4))
def test_arc_sized_series_give_the_same_bits(seed):
    rng = np.random.default_rng(seed)
    compare(*case(rng))
    compare(*case(rng, w=(np.linspace(0.5, 2.0, 6), np.linspace(0.0, 1.0, 6))))


@pytest.mark.parametrize('T', [1, 2, 3, 7, 17, 100, 1001])
@pytest.mark.parametrize('n', [1, 2, 6, 9])
def test_small_and_odd_sizes_give_the_same_bits(T, n):
    rng = np.random.default_rng(1000 * T + n)
    compare(*case(rng, T=T, n=n))
    compare(*case(rng, T=T, n=n, order='F'))


@pytest.mark.parametrize('parts', [dict(load=False), dict(torque=False), dict(gear=False),
                                   dict(load=False, torque=False, gear=False),
                                   dict(load=True, gear=False, torque=False)])
def test_without_load_torque_or_gear_the_same_bits(parts):
    rng = np.random.default_rng(7)
    compare(*case(rng, **parts))
    compare(*case(rng, T=33, n=2, **parts))


def test_other_memory_layouts_give_the_same_bits():
    rng = np.random.default_rng(11)
    args, kw = case(rng, T=4001)
    # strided views, a transposed copy's transpose, and a mix of layouts
    compare([a[::2] for a in args], {k: (v[::2] if k in ('q_ref', 'q', 'tau') else v)
                                     for k, v in kw.items()})
    compare([np.asfortranarray(a) if i % 2 else a for i, a in enumerate(args)],
            {k: (np.asfortranarray(v) if k == 'q' else v) for k, v in kw.items()})
    compare([a.tolist() for a in args[:2]] + args[2:], kw)        # lists as input
    compare(*case(rng, T=501, order='F'))


def test_ties_zeros_and_saturation_give_the_same_bits():
    T, n = 64, 6
    z = np.zeros((T, n))
    nz = -np.zeros((T, n))
    tau = np.zeros((T, n))
    tau[::3, 0] = 5.0
    tau[1::3, 0] = -5.0
    tau[:, 1] = 5.0 * (1.0 - 1e-10)
    lim = np.full(n, 5.0)
    compare([z, nz, nz, z], dict(q_ref=nz, q=z, tau=tau, torque_limit=lim,
                                 gear_ratio=np.ones(n), dt=1e-3))
    e = np.ones((T, n))
    compare([e, z, -e, z], dict(q_ref=e, q=-e, tau=-tau, torque_limit=5.0))


def test_overflowing_squares_pass_as_before():
    # finite series whose squares overflow: no error, the same infinite costs
    big = np.full((10, 6), 1e200)
    z = np.zeros((10, 6))
    with np.errstate(all='ignore'):
        compare([big, z, z, z], dict(q_ref=big, q=z, gear_ratio=np.full(6, 1e10), dt=1e-3))


def same_error(args, kw):
    errors = []
    for f in (iteration_metrics, ref_iteration_metrics):
        with pytest.raises(ValueError) as info, np.errstate(all='ignore'):
            f(*args, **kw)
        errors.append(str(info.value))
    assert errors[0] == errors[1]
    return errors[0]


def test_nan_and_bad_input_give_the_same_error():
    rng = np.random.default_rng(3)
    args, kw = case(rng, T=200)
    for key, (i, j) in (('q', (17, 2)), ('q', (0, 0)), ('q', (199, 5)), ('q_ref', (5, 1)),
                        ('tau', (3, 3))):
        bad = dict(kw)
        bad[key] = kw[key].copy()
        bad[key][i, j] = np.nan
        assert 'non-finite' in same_error(args, bad)
    for k in range(4):
        bad = list(args)
        bad[k] = args[k].copy()
        bad[k][9, 4] = -np.inf
        assert 'non-finite' in same_error(bad, kw)
    # two faults at once: the same one reported first
    bad = list(args)
    bad[0] = args[0].copy()
    bad[0][1, 1] = np.nan
    bad[3] = args[3][:, :5]
    same_error(bad, kw)
    bad = dict(kw, q=kw['q'].copy(), gear_ratio=[1.0])
    bad['q'][2, 2] = np.nan
    same_error(args, bad)
    # a difference that overflows (finite inputs, infinite error): e_m's error, as before
    huge = [np.full((5, 6), 1e308), np.zeros((5, 6)), np.full((5, 6), -1e308), np.zeros((5, 6))]
    assert 'e_m' in same_error(huge, {})
    huge = [np.zeros((5, 6)), np.full((5, 6), 1e308), np.zeros((5, 6)), np.full((5, 6), -1e308)]
    assert 'de_m' in same_error(huge, {})
    for bad_kw in (dict(kw, q=None), dict(kw, w1=-1.0), dict(kw, w2=[1.0, 2.0]),
                   dict(kw, gear_ratio=np.zeros(6)), dict(kw, dt=0.0), dict(kw, dt=np.nan),
                   dict(kw, torque_limit=0.0), dict(kw, torque_limit=[1.0] * 5),
                   dict(kw, tau=kw['tau'][:-1])):
        same_error(args, bad_kw)
    same_error([a[:0] for a in args], {})
    same_error([args[0][:, 0]] + args[1:], kw)
    same_error([[['x'] * 6] * 200] + args[1:], kw)
