"""Few-seed aggregates: the interquartile mean (IQM) and its 95 % bootstrap confidence interval.

A mean +- std over ten seeds is swayed by one outlying seed and says nothing about the uncertainty of the
mean itself. The field's norm for such comparisons (Agarwal et al., 2021, "Deep RL at the edge of the
statistical precipice", and its library rliable) is the IQM, the mean of the middle 50 % of the runs,
with a percentile bootstrap interval over runs. With one task rliable's stratified bootstrap is the plain
bootstrap over runs, which is what this module computes with ``scipy.stats.bootstrap`` (rliable itself is
not a dependency: it pulls in arch, statsmodels, seaborn and pandas for these few lines). The IQM is
``scipy.stats.trim_mean(values, 0.25)``, rliable's definition: ``floor(n / 4)`` runs are cut at each end.

Host-side numpy only; a fixed seed makes every interval reproducible.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.stats

TRIM = 0.25  # cut a quarter of the runs at each end
N_RESAMPLES = 10_000
CONFIDENCE = 0.95


def _sample(values: Any, name: str = "values") -> np.ndarray:
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence of numbers, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite, got {x[~np.isfinite(x)][:3].tolist()} among them")
    return x


def _iqm_axis(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return scipy.stats.trim_mean(x, TRIM, axis=axis)


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean of the runs left after cutting ``floor(n / 4)`` at each end."""
    return float(_iqm_axis(_sample(values)))


def iqm_ci95(
    values: Sequence[float] | np.ndarray, seed: int = 0, n_resamples: int = N_RESAMPLES
) -> tuple[float, float]:
    """(low, high) of the 95 % percentile-bootstrap interval of the IQM, resampling runs with replacement.

    Reproducible for a given ``seed``. A sample without spread (one run, or all runs equal) has no
    sampling variability to resample: its interval is (IQM, IQM), returned without calling the bootstrap.
    """
    x = _sample(values)
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int | np.integer) or n_resamples < 1:
        raise ValueError(f"n_resamples must be an integer >= 1, got {n_resamples!r}")
    if np.ptp(x) == 0:
        centre = float(x[0])
        return centre, centre
    res = scipy.stats.bootstrap(
        (x,), _iqm_axis, n_resamples=int(n_resamples), vectorized=True, confidence_level=CONFIDENCE,
        method="percentile", rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return float(ci.low), float(ci.high)


def aggregate_fields(
    interactions: Sequence[float] | np.ndarray,
    success: Sequence[float] | np.ndarray,
    seed: int = 0,
    n_resamples: int = N_RESAMPLES,
) -> dict[str, float | list[float]]:
    """The IQM fields of a results row's ``aggregate``: ``interactions_iqm``, ``interactions_ci95``,
    ``success_iqm``, ``success_ci95`` (each interval a ``[low, high]`` list, JSON-ready).

    ``interactions`` and ``success`` hold one value per seed (interactions to converge, success rate of the
    final policy), in the same seed order.
    """
    inter, succ = _sample(interactions, "interactions"), _sample(success, "success")
    if inter.shape != succ.shape:
        raise ValueError(
            f"interactions and success must have one value per seed each, got {inter.size} and {succ.size}"
        )
    return {
        "interactions_iqm": iqm(inter),
        "interactions_ci95": list(iqm_ci95(inter, seed, n_resamples)),
        "success_iqm": iqm(succ),
        "success_ci95": list(iqm_ci95(succ, seed, n_resamples)),
    }


def format_iqm(centre: float, ci95: Sequence[float], scale: float = 1.0, digits: int = 2) -> str:
    """A table cell ``"IQM [low, high]"``, every number divided by ``scale`` (1e6 for interactions in e6)."""
    lo, hi = ci95
    return f"{centre / scale:.{digits}f} [{lo / scale:.{digits}f}, {hi / scale:.{digits}f}]"
