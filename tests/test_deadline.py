"""The planner's deadline that follows its inputs' latency (topnav.navigation.deadline)."""

from __future__ import annotations

import math

import pytest

from topnav.navigation.deadline import MIN_SAMPLES, LatencyDeadline


def test_before_any_sample_the_first_allowance_then_the_ceiling_until_enough() -> None:
    d = LatencyDeadline(factor=3.0, floor_s=0.5, ceiling_s=1.2, first_s=10.0)
    assert d.deadline_s == 10.0 and d.median_s is None and d.samples == 0
    for k in range(1, MIN_SAMPLES):
        d.observe(0.1)  # fast, but too few to trust: start-up is not judged by them
        assert d.deadline_s == 1.2 and d.samples == k
    d.observe(0.1)
    assert d.samples == MIN_SAMPLES and d.deadline_s == 0.5  # 3 x 0.1 s, raised to the floor


def test_a_slow_input_is_given_factor_times_its_median_within_the_ceiling() -> None:
    d = LatencyDeadline(factor=2.0, floor_s=0.5, ceiling_s=1.2, window=15)
    for latency in (0.40, 0.45, 0.38, 0.42, 0.41):
        d.observe(latency)
    assert math.isclose(d.median_s, 0.41) and math.isclose(d.deadline_s, 0.82)
    for _ in range(15):  # DISK + LightGlue on two busy cores
        d.observe(0.9)
    assert d.deadline_s == 1.2  # 1.8 s would let a stall go unreported that long


def test_one_stall_in_the_window_leaves_the_deadline_where_it_was() -> None:
    d = LatencyDeadline(factor=3.0, floor_s=0.2, ceiling_s=5.0, window=15)
    for _ in range(14):
        d.observe(0.3)
    before = d.deadline_s
    d.observe(12.0)  # a registration restarted: its first answer took 12 s
    assert d.deadline_s == before == pytest.approx(0.9)


def test_the_window_forgets_the_oldest_so_a_slower_operator_is_learnt() -> None:
    d = LatencyDeadline(factor=3.0, floor_s=0.1, ceiling_s=5.0, window=5)
    for _ in range(5):
        d.observe(0.1)
    assert d.deadline_s == pytest.approx(0.3)
    for _ in range(3):  # most of the window now says 1 s
        d.observe(1.0)
    assert d.median_s == 1.0 and d.deadline_s == 3.0
    for _ in range(5):
        d.observe(0.2)
    assert d.median_s == 0.2 and d.samples == 5


def test_a_short_window_trusts_its_median_once_full() -> None:
    d = LatencyDeadline(factor=3.0, floor_s=0.1, ceiling_s=5.0, first_s=7.0, window=2)
    assert d.deadline_s == 7.0
    d.observe(0.2)
    assert d.deadline_s == 5.0
    d.observe(0.4)
    assert d.deadline_s == pytest.approx(0.9)


@pytest.mark.parametrize("options", [
    {"factor": 0.0}, {"factor": math.nan}, {"floor_s": 0.0}, {"floor_s": 2.0, "ceiling_s": 1.0},
    {"ceiling_s": math.inf}, {"first_s": -1.0}, {"window": 0}, {"window": 3, "min_samples": 4},
    {"min_samples": 0},
])
def test_settings_no_deadline_can_have_are_refused(options: dict) -> None:
    with pytest.raises(ValueError, match="expected"):
        LatencyDeadline(**options)


@pytest.mark.parametrize("latency", [-0.1, math.nan, math.inf])
def test_a_latency_that_is_no_duration_is_refused(latency: float) -> None:
    d = LatencyDeadline()
    with pytest.raises(ValueError, match="latency"):
        d.observe(latency)
    assert d.samples == 0
