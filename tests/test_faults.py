"""A stalled operator is told from a slow one (the planner's adaptive deadline,
topnav.navigation.deadline), through real processes: `topnav bench faults` teaches the demo's
room map, navigates it with SIFT registration (the fastest backend) over Zenoh on a free
loopback port, and SIGSTOPs the registration operator for 3 s mid-run."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAUSE_S = 3.0


def test_a_stalled_registration_is_stale_at_once_holds_the_robot_and_the_run_finishes(
        tmp_path: Path, capsys) -> None:
    from topnav.bench.faults import main as bench_faults

    # The bench's own bound: its navigation gives up after 900 s (about 50 s here).
    code = bench_faults(["--faults", "pause registration", "--pause-s", str(PAUSE_S),
                         "--at-step", "10", "--out", str(tmp_path), "--json", "--quiet",
                         "--dataflow", str(ROOT / "dataflow.yaml"),
                         "--set", "registration.backend=sift",
                         "--set", f"policy.model={ROOT / 'models' / 'navigator.npz'}"])
    assert code == 0
    [row] = json.loads(capsys.readouterr().out)["faults"]
    assert row["fault"] == "pause registration"
    # Reported within 1.5 s of the SIGSTOP (SIFT's deadline is the 0.5 s floor) ...
    assert row["stale_after_s"] is not None and row["stale_after_s"] <= 1.5, row
    # ... no forward command while it was stopped, nor while the loop was stale ...
    assert row["forward_cmds_while_paused"] == 0 and row["forward_cmds_while_stale"] == 0, row
    # ... the next frame's command only once it was back (SIGCONT after PAUSE_S) ...
    assert row["recovered_after_s"] is not None and row["recovered_after_s"] >= PAUSE_S, row
    # ... and the run goes on to the goal.
    assert row["finished"] and row["stale_events"] >= 1, row
    assert row["steps"] > 10 and row["messages_lost_in_recording"] == 0, row
