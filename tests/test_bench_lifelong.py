"""`topnav bench lifelong`: its figures per day, its plot and its one-line errors (a full run
is a benchmark; tests/test_views.py drives a map that learns through the operator graph)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from topnav.bench.lifelong import day_summary, describe, flawless, plot


def row(success: bool, low: int = 0, similarity: float = 0.9, learned: dict | None = None
        ) -> dict:
    return {"success": success, "goal_distance_m": 0.03 if success else 1.2,
            "low_similarity_recoveries": low, "similarity_median": similarity,
            "inliers_median": 200.0, "learned_views_used": 1, "learned": learned}


def test_a_days_figures_sum_and_take_medians() -> None:
    rows = [row(True, 0, 0.9, {"run": 1, "added": 2, "learned_views": 2}),
            row(False, 3, 0.8, {"run": None, "reason": "the run did not finish"}),
            row(True, 1, 0.95, {"run": 2, "added": 1, "learned_views": 3})]
    day = day_summary(rows)
    assert day["success"] == 2 and day["success_rate"] == pytest.approx(0.6667)
    assert day["low_similarity_recoveries"] == 4
    assert day["similarity_median"] == 0.9 and day["goal_distance_median_m"] == 0.03
    assert day["views_added"] == 3 and day["learned_views"] == 3
    assert not flawless({"static": day})
    assert flawless({"static": day_summary([row(True), row(True)])})


def report(days: int = 3) -> dict:
    per_day = [{"day": d, "static": day_summary([row(True), row(d < 3, 1)]),
                "lifelong": day_summary([row(True, 0, 0.95, {"added": 1, "learned_views": d})])}
               for d in range(1, days + 1)]
    return {"scene": "room", "seed": 0, "tasks_per_day": 2, "days": days,
            "map": {"nodes": 40, "edges": 90, "eps_visual": 0.9}, "per_day": per_day,
            "lifelong_views_ratio": 1.075}


def test_the_report_reads_as_words_and_plots(tmp_path: Path) -> None:
    text = describe(report())
    assert "day  3: static 1/2, 1 low-similarity recoveries" in text
    assert "lifelong 1/1" in text and "1.075x the teach map's views" in text
    assert "{" not in text
    plot(report(), tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, says", [
    (["--days", "0"], "--days 0: expected at least 1"),
    (["--tasks", "0"], "--tasks 0: expected at least 1"),
    (["--scene", "garden"], "--scene: invalid choice: 'garden'"),
])
def test_a_bad_argument_is_one_line(args: list[str], says: str) -> None:
    out = subprocess.run([sys.executable, "-m", "topnav", "bench", "lifelong", *args],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and says in out.stderr
    assert out.stderr.strip().count("\n") == 0


def test_the_benchmarks_page_has_a_row_per_day() -> None:
    from topnav.bench.report import render_lifelong

    lines = render_lifelong(report(3))
    rows = [line for line in lines if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == 3 and rows[2].startswith("| 3 | 1/2 | 1/1 | 1 | 0 |")
    assert "1.075x the teach map's views" in lines[0]
