"""companion.evaluation.statistics against answers built another way: the t-interval, scipy's
own BCa bootstrap, the coverage of the interval on known distributions, and paired ratios on
constructed data whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from companion.evaluation.statistics import (bootstrap_ci, cell_summaries, mean_of,
                                             paired_comparisons, paired_ratio, ratio_of_means,
                                             rng_for, summarize)


def t_interval(x: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    se = np.std(x, ddof=1) / math.sqrt(x.size)
    q = sps.t.ppf(0.5 + confidence / 2, x.size - 1)
    return float(np.mean(x) - q * se), float(np.mean(x) + q * se)


@pytest.mark.parametrize("method", ["bca", "percentile"])
def test_bootstrap_interval_of_a_normal_mean_is_the_t_interval(method):
    # For the mean of n normal samples the bootstrap's distribution is normal with sd
    # s·sqrt((n-1)/n)/sqrt(n): its 95 % interval is the t-interval within (t vs z) and the
    # (n-1)/n factor, under 1 % of the half-width at n = 400, plus the resampling error.
    x = np.random.default_rng(7).normal(3.0, 2.0, 400)
    low, high = bootstrap_ci([x], mean_of, resamples=20_000, rng=1, method=method)
    t_low, t_high = t_interval(x)
    half = (t_high - t_low) / 2
    assert abs(low - t_low) < 0.04 * half and abs(high - t_high) < 0.04 * half


def test_bca_matches_scipys_bca_on_a_skewed_sample():
    # Exponential data: BCa moves the interval right of the percentile one; scipy's
    # implementation (another code base) must agree within the resampling error.
    y = np.random.default_rng(3).exponential(1.0, 30)
    ours = bootstrap_ci([y], mean_of, resamples=40_000, rng=5)
    ref = sps.bootstrap((y,), np.mean, method="BCa", n_resamples=40_000,
                        random_state=11).confidence_interval
    half = (ref.high - ref.low) / 2
    assert abs(ours[0] - ref.low) < 0.03 * half and abs(ours[1] - ref.high) < 0.03 * half
    pct = bootstrap_ci([y], mean_of, resamples=40_000, rng=5, method="percentile")
    assert ours[0] > pct[0] and ours[1] > pct[1]  # the skew correction goes the right way


@pytest.mark.parametrize("confidence", [0.95, 0.68])
def test_coverage_on_a_known_distribution(confidence):
    # 1000 samples of n = 25 from N(0, 1): the interval must contain the true mean about
    # `confidence` of the time. The bootstrap under-covers a little at this n (like a
    # z-interval with the (n-1)/n variance: 2·F_t24(z·sqrt(24/25)) − 1, 0.933 for 95 %);
    # the binomial error of 1000 trials is 0.008 (95 %) / 0.015 (68 %).
    rng = np.random.default_rng(2024)
    n, trials = 25, 1000
    hits = 0
    for i in range(trials):
        x = rng.normal(0.0, 1.0, n)
        low, high = bootstrap_ci([x], mean_of, confidence=confidence, resamples=1000, rng=i)
        hits += low <= 0.0 <= high
    z = sps.norm.ppf(0.5 + confidence / 2)
    expected = 2 * sps.t.cdf(z * math.sqrt((n - 1) / n), n - 1) - 1
    se = math.sqrt(expected * (1 - expected) / trials)
    assert abs(hits / trials - expected) < 4 * se + 0.01, (hits / trials, expected)


def test_summary_figures_by_hand():
    s = summarize([1, 2, 3, 4, 5, 6, 7, 8, 9, float("nan")], resamples=2000)
    assert s.n == 9 and s.mean == 5.0 and s.median == 5.0
    assert s.q1 == 3.0 and s.q3 == 7.0 and s.iqr == 4.0  # linear interpolation (type 7)
    assert s.std == pytest.approx(math.sqrt(7.5))        # sum of squares 60 over n − 1 = 8
    assert s.minimum == 1.0 and s.maximum == 9.0
    assert s.ci_low < 5.0 < s.ci_high
    one = summarize([4.2])
    assert one.n == 1 and one.mean == 4.2 and math.isnan(one.std) and math.isnan(one.ci_low)
    assert summarize([]).n == 0
    flat = summarize([2.0, 2.0, 2.0])
    assert (flat.ci_low, flat.ci_high) == (2.0, 2.0)


def test_same_seed_same_interval_other_seed_other_draws():
    x = np.random.default_rng(0).gamma(2.0, 1.0, 20)
    assert bootstrap_ci([x], rng=rng_for(0, "cell")) == bootstrap_ci([x], rng=rng_for(0, "cell"))
    assert bootstrap_ci([x], rng=rng_for(0, "cell")) != bootstrap_ci([x], rng=rng_for(1, "cell"))
    assert bootstrap_ci([x], rng=rng_for(0, "a")) != bootstrap_ci([x], rng=rng_for(0, "b"))


def test_paired_ratio_of_an_exact_multiple():
    b = {s: v for s, v in enumerate([0.3, 1.7, 0.02, 5.0, 0.9])}
    a = {s: 2.0 * v for s, v in b.items()}
    r = paired_ratio(a, b, resamples=2000)
    assert r.n == 5 and r.ratio == pytest.approx(2.0)
    assert r.ci_low == pytest.approx(2.0) and r.ci_high == pytest.approx(2.0)
    assert r.a_lower == 0


def test_paired_ratio_uses_the_pairs():
    # Seeds differ by a factor of up to 50 (the wind realisation), the controller by 1.5 ± 2 %:
    # pairing sees the 1.5 sharply; resampling the two columns separately would not.
    rng = np.random.default_rng(9)
    seed_effect = rng.lognormal(0.0, 1.0, 30)
    b = dict(enumerate(seed_effect))
    a = {s: 1.5 * v * (1 + 0.02 * rng.standard_normal()) for s, v in b.items()}
    r = paired_ratio(a, b)
    assert r.ci_low < 1.5 < r.ci_high
    assert r.ci_high - r.ci_low < 0.05
    x, y = np.array(list(a.values())), np.array(list(b.values()))
    assert r.ratio == pytest.approx(x.sum() / y.sum())
    unpaired = bootstrap_ci([x], mean_of, rng=1)[1] / bootstrap_ci([y], mean_of, rng=2)[0]
    assert unpaired > r.ci_high + 0.2  # what ignoring the pairing would claim is far wider


def test_paired_ratio_coverage_of_a_known_population_ratio():
    # a = 0.6·b + noise, b ~ exponential: the population ratio of means is 0.6 exactly.
    rng = np.random.default_rng(77)
    hits, trials = 0, 400
    for i in range(trials):
        b = rng.exponential(1.0, 40) + 0.1
        a = 0.6 * b + rng.normal(0.0, 0.05, 40)
        r = paired_ratio(dict(enumerate(a)), dict(enumerate(b)), resamples=1000, rng=i)
        hits += r.ci_low <= 0.6 <= r.ci_high
    assert 0.90 <= hits / trials <= 0.985, hits / trials


def test_paired_ratio_only_on_common_finite_seeds():
    a = {0: 1.0, 1: 2.0, 2: float("nan"), 3: 4.0}
    b = {0: 2.0, 1: 2.0, 2: 1.0, 5: 9.0}
    r = paired_ratio(a, b, resamples=500)
    assert r.n == 2 and r.ratio == pytest.approx(3.0 / 4.0) and r.a_lower == 1
    assert paired_ratio({}, b).n == 0 and math.isnan(paired_ratio({}, b).ratio)


def test_ratio_of_means_with_a_zero_denominator_is_nan():
    assert math.isnan(float(ratio_of_means(np.array([1.0]), np.array([0.0]))))


def _rows():
    rows = []
    for seed in range(6):
        for ctl, scale in (("pid", 1.0), ("mpc", 0.5)):
            rows.append({"case": "c", "wind_level": "1", "airframe": "default",
                         "controller": ctl, "seed": str(seed), "status": "ok",
                         "hold_rms_3d_m": str(scale * (1 + seed))})
    rows.append({"case": "c", "wind_level": "1", "airframe": "default", "controller": "mpc",
                 "seed": "6", "status": "failed", "hold_rms_3d_m": "99"})
    rows.append({"case": "c", "wind_level": "1", "airframe": "default", "controller": "mpc",
                 "seed": "7", "status": "ok", "hold_rms_3d_m": "nan"})
    return rows


def test_cells_and_comparisons_from_table_rows():
    rows = _rows()
    cells = cell_summaries(rows, "hold_rms_3d_m", resamples=1000)
    mpc = cells[("c", "1", "default", "mpc")]
    assert mpc.n == 6 and mpc.mean == pytest.approx(0.5 * 3.5)  # failed and NaN rows left out
    (comp,) = paired_comparisons(rows, "hold_rms_3d_m", "pid", resamples=1000)
    assert (comp.controller, comp.baseline) == ("mpc", "pid")
    assert comp.result.n == 6 and comp.result.ratio == pytest.approx(0.5)
    assert comp.result.a_lower == 6
