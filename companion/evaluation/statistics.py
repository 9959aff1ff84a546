"""Statistics over seeds: per-cell summaries with bootstrap intervals, and paired ratios.

Pure functions (numpy only, no I/O). A *cell* is one controller × case × wind level × airframe;
its sample is one figure per seed (flights that landed and were measured; NaN figures, such as
a rise time on a hover, are left out of that figure's sample).

- :func:`summarize`: n, mean, median, spread (sample std, quartiles and IQR) and a confidence
  interval of the mean.
- :func:`paired_ratio`: two controllers on the same seeds (same wind realisation, same
  everything but the controller): the **ratio of means** mean(a)/mean(b) over the seeds both
  flew, with its interval from resampling the *seeds* (pairs kept together), and how many seeds
  a was below b. The ratio of means is used rather than the median of per-seed ratios because
  the figures compared (RMS errors, offsets) can come close to zero on single seeds, where a
  per-seed ratio explodes; the ratio of means is the ratio of totals, stable and read as
  "a's figure is R times b's on average".
- Intervals are **BCa bootstrap** intervals (bias-corrected and accelerated; Efron 1987,
  Efron & Tibshirani 1993 ch. 14): percentiles of the bootstrap distribution shifted for its
  median bias (z0) and its skew (the acceleration a, from the jackknife). BCa is second-order
  accurate where the plain percentile interval is first-order, which matters for skewed
  figures (RMS, peaks) and for ratios; ``method="percentile"`` gives the plain one.
- The random draws come from a seeded generator, seeded per cell from (``seed``, the cell's
  label): the same table gives the same intervals, and adding a cell changes no other's.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

__all__ = ["CONFIDENCE", "RESAMPLES", "CELL_KEYS", "Summary", "PairedRatio", "Comparison",
           "rng_for", "bootstrap_ci", "mean_of", "ratio_of_means", "summarize", "paired_ratio",
           "cell_samples", "cell_summaries", "paired_comparisons"]

CONFIDENCE = 0.95
RESAMPLES = 10_000
"""Bootstrap resamples per interval: the resampling error of a 95 % end point is then about
1.5 % of the interval's half-width (the standard error of a 2.5 % quantile of 10,000 draws)."""
CELL_KEYS = ("case", "wind_level", "airframe", "controller")
"""The grid keys that make a cell (its sample runs over the seeds)."""
_CHUNK = 4_000_000
_NORMAL = NormalDist()


def rng_for(seed: int, label: str) -> np.random.Generator:
    """A generator seeded from ``seed`` and a label (a cell's name): reproducible per cell."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(label.encode())])


def mean_of(x: np.ndarray) -> np.ndarray:
    """Mean over the last axis (a statistic for :func:`bootstrap_ci`)."""
    return np.mean(x, axis=-1)


def ratio_of_means(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum(a) / sum(b) over the last axis (NaN where sum(b) is 0)."""
    num, den = np.sum(a, axis=-1), np.sum(b, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den != 0, num / np.where(den != 0, den, 1.0), np.nan)


def _jackknife(arrays: Sequence[np.ndarray], statistic: Callable[..., np.ndarray]) -> np.ndarray:
    n = arrays[0].shape[-1]
    keep = ~np.eye(n, dtype=bool)
    idx = np.nonzero(keep)[1].reshape(n, n - 1)
    return np.asarray(statistic(*(x[idx] for x in arrays)), float)


def bootstrap_ci(samples: Sequence[Sequence[float] | np.ndarray],
                 statistic: Callable[..., np.ndarray] = mean_of, *,
                 confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
                 rng: np.random.Generator | int = 0,
                 method: str = "bca") -> tuple[float, float]:
    """A two-sided ``confidence`` interval of ``statistic(*samples)`` by the bootstrap.

    ``samples`` are equally long 1-D arrays resampled *together* (the same indices in each:
    paired data); ``statistic`` takes arrays of shape (..., n) and reduces the last axis.
    ``method`` ``"bca"`` (default) or ``"percentile"``. (NaN, NaN) with fewer than 2
    observations; a degenerate sample (every resample the same) gives (θ, θ).
    """
    if method not in ("bca", "percentile"):
        raise ValueError(f"method must be 'bca' or 'percentile', got {method!r}")
    if not 0.0 < confidence < 1.0 or resamples < 100:
        raise ValueError("need 0 < confidence < 1 and resamples >= 100")
    arrays = [np.asarray(s, float) for s in samples]
    n = arrays[0].size
    if any(x.ndim != 1 or x.size != n for x in arrays):
        raise ValueError("samples must be 1-D arrays of one length")
    if n < 2:
        return math.nan, math.nan
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    theta = float(statistic(*arrays))
    boot = np.empty(resamples)
    step = max(1, _CHUNK // n)
    for start in range(0, resamples, step):
        stop = min(resamples, start + step)
        idx = gen.integers(0, n, size=(stop - start, n))
        boot[start:stop] = statistic(*(x[idx] for x in arrays))
    boot = boot[np.isfinite(boot)]
    if not math.isfinite(theta) or boot.size < resamples // 2:
        return math.nan, math.nan
    if np.all(boot == boot[0]):
        return theta, theta
    alpha = (1.0 - confidence) / 2.0
    quantiles = np.array([alpha, 1.0 - alpha])
    if method == "bca":
        below = (np.sum(boot < theta) + 0.5 * np.sum(boot == theta)) / boot.size
        z0 = _NORMAL.inv_cdf(min(max(below, 0.5 / boot.size), 1.0 - 0.5 / boot.size))
        jack = _jackknife(arrays, statistic)
        d = np.mean(jack) - jack
        ss = float(np.sum(d ** 2))
        accel = float(np.sum(d ** 3)) / (6.0 * ss ** 1.5) if ss > 0 else 0.0
        adjusted = []
        for q in quantiles:
            z = z0 + _NORMAL.inv_cdf(float(q))
            adjusted.append(_NORMAL.cdf(z0 + z / (1.0 - accel * z)))
        quantiles = np.array(adjusted)
    low, high = np.quantile(boot, quantiles)
    return float(low), float(high)


@dataclass(frozen=True)
class Summary:
    """A figure over the seeds of one cell (units of the figure)."""

    n: int
    mean: float
    median: float
    std: float
    """Sample standard deviation (n − 1); NaN for n < 2."""
    q1: float
    q3: float
    iqr: float
    """q3 − q1 (quartiles linearly interpolated, numpy's default)."""
    ci_low: float
    """Confidence interval of the mean (BCa bootstrap over seeds); NaN for n < 2."""
    ci_high: float
    minimum: float
    maximum: float


def summarize(values: Sequence[float] | np.ndarray, *, confidence: float = CONFIDENCE,
              resamples: int = RESAMPLES, rng: np.random.Generator | int = 0,
              method: str = "bca") -> Summary:
    """The :class:`Summary` of the finite values in ``values``."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    nan = math.nan
    if x.size == 0:
        return Summary(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    q1, q3 = (float(v) for v in np.quantile(x, [0.25, 0.75]))
    low, high = bootstrap_ci([x], mean_of, confidence=confidence, resamples=resamples, rng=rng,
                             method=method)
    return Summary(int(x.size), float(np.mean(x)), float(np.median(x)),
                   float(np.std(x, ddof=1)) if x.size > 1 else nan, q1, q3, q3 - q1, low, high,
                   float(np.min(x)), float(np.max(x)))


@dataclass(frozen=True)
class PairedRatio:
    """mean(a) / mean(b) over the seeds both flew, with its bootstrap interval."""

    n: int
    """Seeds in both samples (with finite figures)."""
    mean_a: float
    mean_b: float
    ratio: float
    ci_low: float
    ci_high: float
    a_lower: int
    """Seeds on which a's figure was below b's."""


def paired_ratio(a: Mapping[int, float], b: Mapping[int, float], *,
                 confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
                 rng: np.random.Generator | int = 0, method: str = "bca") -> PairedRatio:
    """The ratio of means of ``a`` over ``b`` (seed → figure) on their common seeds, with a
    bootstrap interval that resamples seeds (each seed's pair together)."""
    seeds = sorted(s for s in set(a) & set(b)
                   if math.isfinite(a[s]) and math.isfinite(b[s]))
    x = np.array([a[s] for s in seeds], float)
    y = np.array([b[s] for s in seeds], float)
    nan = math.nan
    if not seeds:
        return PairedRatio(0, nan, nan, nan, nan, nan, 0)
    ratio = float(ratio_of_means(x, y))
    low, high = bootstrap_ci([x, y], ratio_of_means, confidence=confidence,
                             resamples=resamples, rng=rng, method=method)
    return PairedRatio(len(seeds), float(np.mean(x)), float(np.mean(y)), ratio, low, high,
                       int(np.sum(x < y)))


# --- over a campaign table's rows (dicts of the CSV's text) -------------------------------------


def _float(text: object) -> float:
    try:
        return float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def cell_samples(rows: Iterable[Mapping[str, str]], metric: str
                 ) -> dict[tuple[str, ...], dict[int, float]]:
    """Cell (CELL_KEYS values) → seed → figure, over the rows with status ok and a finite
    figure (a later row of the same cell and seed wins)."""
    out: dict[tuple[str, ...], dict[int, float]] = {}
    for row in rows:
        if row.get("status") != "ok":
            continue
        value = _float(row.get(metric))
        if not math.isfinite(value):
            continue
        cell = tuple(str(row.get(k, "")) for k in CELL_KEYS)
        out.setdefault(cell, {})[int(_float(row.get("seed")))] = value
    return out


def cell_summaries(rows: Iterable[Mapping[str, str]], metric: str, *,
                   confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = 0,
                   method: str = "bca") -> dict[tuple[str, ...], Summary]:
    """:func:`summarize` of ``metric`` in every cell of ``rows``."""
    return {cell: summarize(list(values.values()), confidence=confidence, resamples=resamples,
                            rng=rng_for(seed, f"{metric}|{'|'.join(cell)}"), method=method)
            for cell, values in cell_samples(rows, metric).items()}


@dataclass(frozen=True)
class Comparison:
    """One controller against the baseline in one case × wind level × airframe."""

    case: str
    wind_level: str
    airframe: str
    controller: str
    baseline: str
    result: PairedRatio


def paired_comparisons(rows: Iterable[Mapping[str, str]], metric: str, baseline: str, *,
                       confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
                       seed: int = 0, method: str = "bca") -> list[Comparison]:
    """Every other controller against ``baseline`` on the same seeds, per case × wind level ×
    airframe where both flew."""
    samples = cell_samples(rows, metric)
    out = []
    for (case, level, airframe, controller), values in samples.items():
        if controller == baseline:
            continue
        base = samples.get((case, level, airframe, baseline))
        if base is None:
            continue
        label = f"{metric}|{case}|{level}|{airframe}|{controller}/{baseline}"
        out.append(Comparison(case, level, airframe, controller, baseline, paired_ratio(
            values, base, confidence=confidence, resamples=resamples,
            rng=rng_for(seed, label), method=method)))
    return out
