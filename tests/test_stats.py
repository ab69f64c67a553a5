"""IQM and its bootstrap interval on small tables whose answers are known by hand."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from lsts_jax import stats

# ten seeds of one row: interactions to converge (one seed never converged and spent the 2e6 budget)
INTERACTIONS = [410_000, 380_000, 450_000, 2_000_000, 395_000, 420_000, 405_000, 430_000, 390_000, 415_000]
SUCCESS = [1.0, 0.98, 1.0, 0.0, 0.99, 1.0, 0.97, 1.0, 1.0, 0.96]


def test_iqm_cuts_a_quarter_at_each_end():
    # n = 10: floor(10 / 4) = 2 cut at each end, the mean of the middle six
    middle = sorted(INTERACTIONS)[2:8]  # 395k, 405k, 410k, 415k, 420k, 430k
    assert stats.iqm(INTERACTIONS) == pytest.approx(2_475_000 / 6)
    assert stats.iqm(INTERACTIONS) == pytest.approx(np.mean(middle))
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(4.5)  # (3 + 4 + 5 + 6) / 4
    assert stats.iqm([3.0]) == 3.0
    # robust where the mean is not: the unconverged seed moves the mean by ~40 %, the IQM not at all
    assert np.mean(INTERACTIONS) > 1.3 * stats.iqm(INTERACTIONS)


def test_ci_contains_the_iqm_and_is_reproducible():
    lo, hi = stats.iqm_ci95(INTERACTIONS, seed=0, n_resamples=2000)
    assert lo < stats.iqm(INTERACTIONS) < hi
    assert min(INTERACTIONS) <= lo and hi <= max(INTERACTIONS)
    assert stats.iqm_ci95(INTERACTIONS, seed=0, n_resamples=2000) == (lo, hi)
    assert stats.iqm_ci95(INTERACTIONS, seed=1, n_resamples=2000) != (lo, hi)


def test_ci_matches_a_hand_written_percentile_bootstrap():
    x = np.asarray(INTERACTIONS, float)
    rng = np.random.default_rng(123)
    boots = [stats.iqm(x[rng.integers(0, x.size, x.size)]) for _ in range(4000)]
    ref_lo, ref_hi = np.percentile(boots, [2.5, 97.5])
    lo, hi = stats.iqm_ci95(x, seed=0, n_resamples=4000)
    spread = ref_hi - ref_lo
    assert abs(lo - ref_lo) < 0.1 * spread and abs(hi - ref_hi) < 0.1 * spread


def test_constant_sample_gives_a_degenerate_interval_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert stats.iqm_ci95([1.0] * 10) == (1.0, 1.0)
        assert stats.iqm_ci95([0.5]) == (0.5, 0.5)
        fields = stats.aggregate_fields([2e6] * 3, [0.0] * 3)
    assert fields["interactions_ci95"] == [2e6, 2e6] and fields["success_ci95"] == [0.0, 0.0]


def test_aggregate_fields_of_a_row():
    fields = stats.aggregate_fields(INTERACTIONS, SUCCESS, n_resamples=2000)
    assert set(fields) == {"interactions_iqm", "interactions_ci95", "success_iqm", "success_ci95"}
    assert fields["success_iqm"] == pytest.approx(np.mean(sorted(SUCCESS)[2:8]))
    lo, hi = fields["success_ci95"]
    assert lo <= fields["success_iqm"] <= hi <= 1.0
    assert json.loads(json.dumps(fields)) == fields
    assert stats.format_iqm(fields["interactions_iqm"], fields["interactions_ci95"], scale=1e6, digits=3).startswith(
        "0.412 ["
    )


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: stats.iqm([]), "non-empty"),
        (lambda: stats.iqm([[1.0, 2.0]]), "1-D"),
        (lambda: stats.iqm([1.0, float("nan")]), "finite"),
        (lambda: stats.iqm_ci95([1.0, 2.0], n_resamples=0), "n_resamples"),
        (lambda: stats.aggregate_fields([1.0, 2.0], [1.0]), "one value per seed"),
    ],
)
def test_bad_input_is_a_one_line_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
