"""The paired-bootstrap ratio of ``benchmarks/target_ratio.py``: known answers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "target_ratio.py"
_spec = importlib.util.spec_from_file_location("target_ratio", _SCRIPT)
target_ratio = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(target_ratio)


def test_a_row_exactly_twice_the_reference_has_ratio_two_with_no_spread():
    reference = np.array([0.1, 0.2, 0.05, 0.3])
    line = target_ratio.paired_ratio(2 * reference, reference, 2.0, 500, seed=0)
    assert line["windows"] == 4
    assert line["ratio"] == pytest.approx(2.0)
    assert line["ci95"] == pytest.approx([2.0, 2.0])
    assert line["bootstrap_se"] == pytest.approx(0.0, abs=1e-9)
    assert line["p_at_least"] == 1.0  # every resample reaches the target exactly


def test_the_ratio_is_of_means_over_the_windows_both_rows_have():
    reference = np.array([0.1, 0.3, np.nan, 0.2])
    row = np.array([0.3, 0.3, 0.9, np.nan])  # window 2: no reference; window 3: no row
    line = target_ratio.paired_ratio(row, reference, 2.0, 2000, seed=1)
    assert line["windows"] == 2
    assert line["ratio"] == pytest.approx(0.6 / 0.4, abs=1e-3)  # the mean of the ratio is not
    low, high = line["ci95"]
    assert 1.0 <= low <= line["ratio"] <= high <= 3.0  # resamples: (0.3/0.1, 0.3/0.3, 1.5)


def test_resampling_is_paired_so_a_shared_window_effect_cancels():
    rng = np.random.default_rng(0)
    hardness = rng.uniform(0.05, 0.5, size=30)  # some windows are easy for both rows
    paired = target_ratio.paired_ratio(1.8 * hardness, hardness, 2.0, 2000, seed=0)
    assert paired["ci95"][1] - paired["ci95"][0] < 1e-9  # the ratio is 1.8 in every window
    assert paired["p_at_least"] == 0.0


def test_too_few_windows_give_no_ratio():
    assert target_ratio.paired_ratio(np.array([0.2]), np.array([0.1]), 2.0, 100, 0)["ratio"] is None
    zero = np.zeros(3)
    assert target_ratio.paired_ratio(zero + 0.1, zero, 2.0, 100, 0)["ratio"] is None


def test_resamples_with_a_zero_reference_count_as_an_infinite_ratio():
    reference = np.array([0.0, 0.0, 0.1])
    row = np.array([0.1, 0.1, 0.1])
    line = target_ratio.paired_ratio(row, reference, 5.0, 4000, seed=0)
    # a resample of windows 0 and 1 only (2/3 ** 3 of them, 0.30) has an infinite ratio
    assert line["infinite_resamples"] / 4000 == pytest.approx((2 / 3) ** 3, abs=0.03)
    assert line["p_at_least"] >= line["infinite_resamples"] / 4000 - 1e-3  # (rounded)
    assert line["ci95"][1] == np.inf
