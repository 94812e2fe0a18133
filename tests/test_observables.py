"""Exact observables on signals with known answers, and smooth versions against exact ones."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stickjax.analysis import observables as ob


def _trapezoid_wave(period_ms, flex_share, lo=45.0, hi=110.0, n_cycles=8, dt=1.0):
    """Piecewise-linear γ: rises for flex_share of each period, falls for the rest."""
    t = np.arange(0.0, n_cycles * period_ms, dt)
    phase = (t % period_ms) / period_ms
    up = phase < flex_share
    x = np.where(up, lo + (hi - lo) * phase / flex_share, hi - (hi - lo) * (phase - flex_share) / (1 - flex_share))
    v = np.where(up, (hi - lo) / (flex_share * period_ms), -(hi - lo) / ((1 - flex_share) * period_ms)) * 1000.0
    return t, x, v


@settings(max_examples=25, deadline=None)
@given(period=st.floats(300.0, 700.0), share=st.floats(0.3, 0.7))
def test_exact_observables_recover_a_known_wave(period, share):
    t, x, v = _trapezoid_wave(period, share)
    assert ob.step_period_ms(t, x) == pytest.approx(period, rel=1e-3)
    assert ob.flexion_fraction(t, x, v) == pytest.approx(share, abs=0.01)
    mins, maxs = ob.cycle_extrema_deg(t, x)
    assert np.all(np.abs(mins - 45.0) < 1.0) and np.all(np.abs(maxs - 110.0) < 1.0)


@settings(max_examples=25, deadline=None)
@given(period=st.floats(300.0, 700.0), share=st.floats(0.3, 0.7))
def test_smooth_observables_track_exact_ones(period, share):
    t, x, v = _trapezoid_wave(period, share)
    mask = jnp.ones_like(jnp.asarray(t))
    lo, hi = ob.smooth_range_deg(jnp.asarray(x), mask)
    # tolerances: the soft extremes lie within the temperature (0.5°) times a few of the exact ones
    assert float(lo) == pytest.approx(45.0, abs=1.5) and float(hi) == pytest.approx(110.0, abs=1.5)
    assert float(ob.smooth_flexion_time_fraction(jnp.asarray(v), mask)) == pytest.approx(share, abs=0.01)
    assert float(ob.smooth_period_ms(jnp.asarray(x), jnp.asarray(v), mask, 1.0)) == pytest.approx(period, rel=0.05)


def test_stationary_joint_has_no_cycles():
    t = np.arange(0.0, 1000.0)
    assert np.isnan(ob.step_period_ms(t, np.full_like(t, 80.0)))
    assert ob.cycle_onsets_ms(t, 80.0 + 0.1 * np.sin(t)).size == 0


def test_burst_onsets_group_spikes():
    t = np.arange(0.0, 1000.0, 0.1)
    v = np.full_like(t, -60.0)
    for start in (100.0, 600.0):  # two bursts of 5 spikes, 20 ms apart
        for k in range(5):
            v[(t >= start + 20 * k) & (t < start + 20 * k + 1)] = 20.0
    np.testing.assert_allclose(ob.burst_onsets_ms(t, v), [100.0, 600.0], atol=0.2)
    assert ob.spike_times_ms(t, v).size == 10


def test_the_flexion_time_fraction_counts_every_masked_sample_and_whole_cycles_are_t3s():
    """The sweeps' measure: the share of the window's samples with γ̇ > 0, holds counted; the
    smooth version tends to it; T3's flexion_fraction counts whole cycles only, so a window cut
    inside a flexion differs."""
    t, x, v = _trapezoid_wave(500.0, 0.4, n_cycles=4)
    mask = jnp.asarray(t < 1700.0, float)  # 3 whole cycles and 0.4 of the 4th (all flexing)
    exact = float(ob.flexion_time_fraction(jnp.asarray(v), mask))
    assert exact == pytest.approx((3 * 200.0 + 200.0) / 1700.0, abs=2e-3)
    smooth = float(ob.smooth_flexion_time_fraction(jnp.asarray(v), mask, 1e-3))
    assert smooth == pytest.approx(exact, abs=1e-9)
    keep = t < 1700.0
    assert ob.flexion_fraction(t[keep], x[keep], v[keep]) == pytest.approx(0.4, abs=0.01)
