"""The censored-demand estimate: grows under persistent stock-outs, scale-free, forgets after a shift."""
import numpy as np
import pytest

from cogol_ros.inventory.demand_estimate import CensoredDemand, EstimateConfig, truncated_mean


@pytest.mark.parametrize("cap", [3.0, 40.0, 5000.0])
def test_grows_while_every_period_sells_out(cap):
    est = CensoredDemand(1)
    levels = []
    for _ in range(30):
        est.observe(np.array([cap]), np.array([True]))
        levels.append(est.level[0])
    assert np.all(np.diff(levels[1:]) > 0)  # censored data say demand is at least the sales: it must rise
    assert levels[-1] > 3 * cap


def test_an_empty_shelf_teaches_nothing():
    est = CensoredDemand(1, EstimateConfig(prior_mean=7.0))
    for _ in range(20):
        est.observe(np.array([0.0]), np.array([True]))
    assert est.level[0] == 7.0 and est.count[0] == 0


def test_scale_free():
    rng = np.random.default_rng(0)
    d = rng.gamma(4.0, 12.5, size=(3, 400))  # mean 50
    a, b = CensoredDemand(3), CensoredDemand(3)
    for t in range(d.shape[1]):
        a.observe(d[:, t], np.zeros(3, bool))
        b.observe(1024 * d[:, t], np.zeros(3, bool))  # a power of two: scaling is exact in floating point
    np.testing.assert_allclose(b.level, 1024 * a.level, rtol=1e-12)
    np.testing.assert_allclose(b.spread(), a.spread(), rtol=1e-12)
    np.testing.assert_array_equal(a.alarms, b.alarms)


@pytest.mark.parametrize("mean", [0.05, 1.0, 20.0, 5000.0])
def test_stationary_level_and_few_false_alarms(mean):
    rng = np.random.default_rng(1)
    d = rng.poisson(mean, (32, 2000)).astype(float)
    est = CensoredDemand(32)
    for t in range(2000):
        est.observe(d[:, t], np.zeros(32, bool))
    assert abs(np.mean(est.level) / mean - 1) < (0.2 if mean < 1 else 0.1)  # a slow mover: ~12 sales in memory
    assert est.alarms.sum() <= 16  # false alarms: at most 1 in 4000 periods


def test_level_shift_detected_and_forgotten():
    rng = np.random.default_rng(2)
    d = np.concatenate([rng.poisson(20, (32, 300)), rng.poisson(40, (32, 300))], 1).astype(float)
    est = CensoredDemand(32)
    first = np.full(32, -1)
    for t in range(330):
        est.observe(d[:, t], np.zeros(32, bool))
        first = np.where((first < 0) & (est.last_alarm >= 300), t, first)
    assert np.all((first >= 300) & (first <= 312))  # detected within 12 periods (20 -> 40: a 4.5 sd shift)
    assert np.all(np.abs(est.level / 40 - 1) < 0.2)


def test_weekly_profile():
    rng = np.random.default_rng(3)
    week = np.array([1.0, 1.0, 1.0, 1.0, 1.5, 2.0, 0.5])
    est = CensoredDemand(1, EstimateConfig(cycle=7))
    for t in range(700):
        est.observe(rng.poisson(30 * week[t % 7], 1).astype(float), np.zeros(1, bool), t % 7)
    np.testing.assert_allclose(est.profile[0], week / week.mean(), rtol=0.12)
    mean, var = est.lead_demand(5, 2)  # days 5, 6, 0
    assert mean[0] == pytest.approx(30 * (2.0 + 0.5 + 1.0) / week.mean() * week.mean(), rel=0.15)
    assert var[0] > 0


def test_truncated_mean_above_the_bound():
    m, s, x = np.array([10.0, 10.0, 10.0]), np.array([2.0, 2.0, 2.0]), np.array([0.0, 10.0, 30.0])
    out = truncated_mean(m, s, x)
    assert out[0] == pytest.approx(10.0, abs=1e-5)  # 5 sd below the mean: E[D | D >= x] = E[D]
    assert out[1] == pytest.approx(10.0 + 2.0 * np.sqrt(2 / np.pi), rel=1e-9)
    assert 30.0 < out[2] < 30.5


def test_bad_input_refused():
    est = CensoredDemand(2)
    with pytest.raises(ValueError, match="sales must be finite"):
        est.observe(np.array([1.0, np.nan]), np.zeros(2, bool))
    with pytest.raises(ValueError, match="invalid memory"):
        EstimateConfig(memory=0)
