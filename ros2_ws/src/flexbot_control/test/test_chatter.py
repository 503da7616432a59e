"""flexbot_control.chatter on synthetic signals: a sustained oscillation is chatter, a decaying
one, a slow motion and quantisation-level noise are not; the per-sample detector and the
offline function agree sample for sample; the hot path allocates nothing."""
import tracemalloc

import numpy as np
import pytest

from flexbot_control.chatter import LEVEL, ChatterDetector, detect, tail_level

DT = 5e-4
LIMIT = np.array([40.0, 40.0, 20.0, 5.0, 5.0, 2.5])


def signals(T=4000, seed=1):
    """Per channel: 0 quiet motion, 1 sustained 300 Hz at 3 % of the limit from 0.5 s,
    2 decaying 300 Hz ring (tau 20 ms) of 20 % of the limit, 3 slow full-range motion (1 Hz),
    4 white noise at 0.1 % (quantisation-like), 5 sustained 150 Hz at 5 % from 1.0 s."""
    t = np.arange(T) * DT
    rng = np.random.default_rng(seed)
    x = np.zeros((T, 6))
    x[:, 0] = 0.3 * LIMIT[0] * np.sin(2 * np.pi * 0.5 * t)
    x[:, 1] = np.where(t > 0.5, 0.03 * LIMIT[1] * np.sin(2 * np.pi * 300 * t), 0.0)
    x[:, 2] = 0.2 * LIMIT[2] * np.exp(-t / 0.02) * np.sin(2 * np.pi * 300 * t)
    x[:, 3] = LIMIT[3] * np.sin(2 * np.pi * 1.0 * t)
    x[:, 4] = 0.001 * LIMIT[4] * rng.standard_normal(T)
    x[:, 5] = np.where(t > 1.0, 0.05 * LIMIT[5] * np.sin(2 * np.pi * 150 * t), 0.0)
    return t, x


def test_sustained_oscillation_is_chatter_decaying_is_not():
    t, x = signals()
    chat, first, levels = detect(x, DT, LIMIT)
    assert list(chat) == [False, True, False, False, False, True]
    # the verdict comes 0.1 s (the hold) after the onset, within a block
    assert 0.6 <= first[1] * DT <= 0.6 + 0.011
    assert 1.1 <= first[5] * DT <= 1.1 + 0.011
    # the level of a sustained sine is sqrt(2) A sin(pi f dt) of the scale (analytic)
    expect = np.sqrt(2) * 0.03 * np.sin(np.pi * 300 * DT)
    assert levels[-1, 1] == pytest.approx(expect, rel=0.02)
    # the decaying ring exceeded the level at first: only its sustained part is refused
    assert levels[0, 2] > LEVEL


def test_threshold_is_where_the_definition_says():
    """A sine of level just above / below LEVEL at 300 Hz: chatter / not."""
    t = np.arange(4000) * DT
    a_thr = LEVEL / (np.sqrt(2) * np.sin(np.pi * 300 * DT))
    for factor, expected in ((1.1, True), (0.9, False)):
        x = factor * a_thr * np.sin(2 * np.pi * 300 * t)
        assert bool(detect(x, DT, 1.0)[0][0]) is expected, factor


def test_detector_agrees_with_detect_sample_for_sample():
    t, x = signals()
    det = ChatterDetector(LIMIT, DT)
    det.reset(x[0])
    verdict_at = None
    for k in range(1, len(x)):
        if det.update(x[k]) and verdict_at is None:
            verdict_at = k
    chat, first, levels = detect(x, DT, LIMIT)
    assert det.chattering
    assert verdict_at == first[chat].min()
    assert det.channel == int(np.argmin(np.where(chat, first, 1 << 40)))
    np.testing.assert_allclose(det.levels, levels[-1], rtol=1e-9)
    np.testing.assert_allclose(det.peak, levels.max(axis=0), rtol=1e-9)
    assert 'chatters' in det.message([f'joint_{i + 1}' for i in range(6)])
    det.reset(x[0])
    assert not det.chattering and det.message() == 'no chatter'


def test_update_allocates_nothing():
    """No array is allocated per sample or per block: the traced peak stays below one (6,)
    float temporary (144 bytes) beyond the few Python scalars of the call itself (measured
    here: <= 96 bytes per sample, 128 per block: the bool returned, the counters, the dot's
    scalar).  Only the verdict, once per run, builds a few more scalars."""
    det = ChatterDetector(LIMIT, DT)
    _, x = signals(T=2000)
    x[:, [1, 5]] = 0.0                      # no verdict inside the measured samples
    rows = [np.ascontiguousarray(r) for r in x]
    det.reset(rows[0])
    for r in rows[:300]:
        det.update(r)
    inside = rows[300:300 + det.nb - 2]     # samples that do not end a block
    det._k = 0
    tracemalloc.start()
    tracemalloc.reset_peak()
    for r in inside:
        det.update(r)
    _, per_sample = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    det._end_block()
    _, per_block = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert per_sample < 140, per_sample
    assert per_block < 200, per_block


def test_tail_level_and_frequency():
    t, x = signals()
    lv, f = tail_level(x, DT, LIMIT, start=len(x) - 800)
    assert f[1] == pytest.approx(300.0, abs=2.6)
    assert f[5] == pytest.approx(150.0, abs=2.6)
    assert lv[1] > LEVEL and lv[5] > LEVEL and lv[2] < 1e-6 and lv[3] < LEVEL


def test_bad_input():
    with pytest.raises(ValueError, match='scale'):
        ChatterDetector([1.0, 0.0], DT)
    with pytest.raises(ValueError, match='dt'):
        ChatterDetector(1.0, 0.0)
    with pytest.raises(ValueError, match='level'):
        ChatterDetector(1.0, DT, level=-1)
    with pytest.raises(ValueError, match='shape'):
        detect(np.zeros((3, 3, 3)), DT, 1.0)
