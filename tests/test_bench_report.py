"""`topnav bench --save` and `topnav bench report`: result files in, the benchmarks page out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from topnav.bench.report import number, render
from topnav.bench.results import SCHEMA, load_results, result_name

EPYC = {"cpu": "AMD EPYC", "cores": 2, "isa": ["avx2", "fma"]}
XEON = {"cpu": "Intel Xeon Platinum 8480+", "cores": 2, "isa": ["avx512f", "avx512_bf16",
                                                                "amx_bf16"]}


def topnav(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "topnav", *args], cwd=cwd, text=True,
                          capture_output=True, timeout=120, check=False)


def paper_task(number: int, env: str, goal_m: float, recovery: str) -> dict:
    return {"task": number, "env": env, "eps_select": 0.9, "eps_visual": 0.86, "eps_nav": 0.75,
            "keyframes": 120, "auto_steps": 300, "recovery": recovery, "goal_distance_m": goal_m,
            "trajectory_m": 30.5, "finished": True, "success": True, "seed": 0, "reason": ""}


def record(bench: str, command: str, machine: dict, result: dict, date: str) -> dict:
    return {"schema": SCHEMA, "bench": bench, "command": command, "commit": "0123456789abcdef",
            "dirty": False, "started": f"{date}T10:00:00Z", "finished": f"{date}T10:09:00Z",
            "date": date, "machine": machine, "source": "run", "result": result}


def small_results(folder: Path) -> None:
    folder.mkdir(parents=True)
    tasks = [paper_task(1, "apartment", 0.0163, "none"), paper_task(5, "room", 0.0512,
                                                                     "obstacle")]
    nav = {"seed": 0, "thresholds": "chosen", "tasks": tasks, "table": "out/table.md",
           "summary": {"finished": 2, "count": 2, "mean_goal_distance_m": 0.0338,
                       "median_goal_distance_m": 0.0338, "max_goal_distance_m": 0.0512,
                       "total_trajectory_m": 61.0}}
    (folder / "nav-suite-paper.avx2.json").write_text(json.dumps(record(
        "nav", "topnav bench nav --suite paper --json", EPYC, nav, "2026-12-25")))
    localize = {"keyframes": 640, "top_k": {"k": 6, "agreement": 0.975},
                "all": {"ms_median": 812.4}}
    (folder / "localize.amx.json").write_text(json.dumps(record(
        "localize", "topnav bench localize --json", XEON, localize, "2026-11-02")))


def test_report_renders_each_result_with_its_machine_and_the_papers_figures(tmp_path):
    small_results(tmp_path / "results")
    page = render(load_results(tmp_path / "results"))
    # Each table is headed by the machine, date, commit and command it came from.
    assert ("*AMD EPYC, 2 cores (avx2, fma); 2026-12-25; commit 0123456; "
            "`topnav bench nav --suite paper --json`*") in page
    assert ("*Intel Xeon Platinum 8480+, 2 cores (avx512f, avx512_bf16, amx_bf16); "
            "2026-11-02") in page
    # The measured figures, and the paper's Table 2 beside them (task 5: 0.01 m, obstacle).
    row5 = next(line for line in page.splitlines() if line.startswith("| 5 | room"))
    assert "| 0.0512 |" in row5 and row5.endswith("| 0.01 | 5.7 | obstacle |")
    assert "2 of 2 finished; goal distance mean 0.0338 m" in page
    # A bench without a renderer of its own still shows every figure, by name.
    assert "| keyframes | 640 |" in page
    assert "| top_k.agreement | 0.975 |" in page
    assert page.index("## Topological navigation") < page.index("## Localization against")


def test_report_writes_the_page_and_check_says_when_it_drifted(tmp_path):
    small_results(tmp_path / "results")
    out = tmp_path / "benchmarks.md"
    args = ("bench", "report", "--results", str(tmp_path / "results"), "--out", str(out))
    done = topnav(*args, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert out.read_text() == render(load_results(tmp_path / "results"))
    assert topnav(*args, "--check", cwd=tmp_path).returncode == 0
    out.write_text(out.read_text().replace("0.0512", "0.05"))
    drifted = topnav(*args, "--check", cwd=tmp_path)
    assert drifted.returncode == 1 and "is not what" in drifted.stderr


@pytest.mark.parametrize(("content", "expected"), [
    ("{not json", "expected a JSON result file"),
    ('{"schema": "other"}', "expected a result file of schema"),
    (json.dumps({"schema": SCHEMA, "bench": "nav"}), "expected the fields command, date"),
])
def test_a_bad_result_file_is_one_line_naming_it(tmp_path, content, expected):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "bad.json").write_text(content)
    done = topnav("bench", "report", "--results", str(tmp_path / "results"), "--out",
                  str(tmp_path / "page.md"), cwd=tmp_path)
    assert done.returncode == 2 and not (tmp_path / "page.md").exists()
    assert len(done.stderr.strip().splitlines()) == 1
    assert "bad.json" in done.stderr and expected in done.stderr


def test_a_result_lacking_its_benchs_figures_is_named(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "nav.json").write_text(json.dumps(record(
        "nav", "topnav bench nav --json", EPYC, {"tasks": []}, "2026-12-25")))
    done = topnav("bench", "report", "--results", str(tmp_path / "results"), "--out",
                  str(tmp_path / "page.md"), cwd=tmp_path)
    assert done.returncode == 2 and "nav.json" in done.stderr and "nav" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_save_keeps_a_real_benchs_json_with_its_command_commit_and_machine(tmp_path):
    done = topnav("bench", "sim", "--env", "room", "--save=" + str(tmp_path / "kept"),
                  cwd=ROOT)
    assert done.returncode == 0, done.stderr
    printed = json.loads(done.stdout)  # still clean JSON on stdout
    [kept] = load_results(tmp_path / "kept")
    assert kept["file"] == result_name("sim", ["--env", "room", "--json"], printed["machine"])
    assert kept["command"] == "topnav bench sim --env room --json"
    assert kept["machine"] == printed["machine"] and kept["bench"] == "sim"
    assert kept["result"]["scenes"]["room"] == printed["scenes"]["room"]
    assert len(kept["commit"] or "") in (0, 40) and kept["date"] == kept["finished"][:10]
    page = render([kept])
    routes = printed["scenes"]["room"]["routes"]
    assert "`topnav bench sim --env room --json`" in page
    assert f"| room | 5 | {number(sum(r['length_m'] for r in routes.values()))} | " \
        f"{printed['scenes']['room']['frames']} |" in page


def test_the_result_name_leaves_out_where_a_run_writes():
    name = result_name("nav", ["--suite", "paper", "--out", "out/x", "--resume", "--json"], EPYC)
    assert name == "nav-suite-paper.avx2.json"
    assert result_name("recorder", [], XEON) == "recorder.amx.json"
    real = result_name("real", ["../shared/data/tum/fr1_rpy", "--frames", "200-281"], EPYC)
    assert real == "real-fr1-rpy-frames-200-281.avx2.json"


def test_docs_benchmarks_is_what_the_kept_results_give():
    """The page cannot drift from its data: docs/benchmarks.md is rendered from
    benchmarks/results/ byte for byte."""
    page = render(load_results(ROOT / "benchmarks" / "results"))
    assert (ROOT / "docs" / "benchmarks.md").read_text() == page


def test_the_test_bench_reads_each_pytest_summary_line():
    from topnav.bench.tests import suite_summaries

    output = ("....\n= 720 passed, 3 skipped, 2 warnings in 358.12s (0:05:58) =\n"
              "[setup] installing into .venv-ros2\n14 passed in 70.01s (0:01:10)\n"
              "1 failed, 9 passed in 3.50s\n")
    assert suite_summaries(output) == [
        {"passed": 720, "skipped": 3, "warnings": 2, "seconds": 358.12},
        {"passed": 14, "seconds": 70.01}, {"failed": 1, "passed": 9, "seconds": 3.5}]
