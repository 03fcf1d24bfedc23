"""Progress on stderr (topnav.progress): lines always, bars on a terminal only, nothing with
quiet; and the status a running task's bar shows (topnav.tasks.run_status)."""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np

from topnav.progress import Progress, advance
from topnav.tasks import run_status


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_only_the_lines_are_written() -> None:
    out = io.StringIO()
    progress = Progress(stream=out)
    with progress.bar("navigate room", unit="step") as bar:
        advance(bar, 5, node=3)
        progress("step 5  edge 4 -> 9 removed (obstacle)")
    assert out.getvalue() == "step 5  edge 4 -> 9 removed (obstacle)\n"


def test_on_a_terminal_a_bar_shows_its_fields_and_quiet_shows_nothing() -> None:
    term = Terminal()
    progress = Progress(stream=term)
    with progress.bar("navigate room", total=10, unit="step") as bar:
        advance(bar, 4, node=7, goal=None, recoveries=1)
        bar.refresh()  # tqdm redraws at most every 0.1 s by itself
    assert "navigate room" in term.getvalue() and "node=7" in term.getvalue()
    assert "recoveries=1" in term.getvalue() and "goal" not in term.getvalue()
    silent = Terminal()
    quiet = Progress(quiet=True, stream=silent)
    quiet("a line")
    with quiet.bar("a bar", total=2) as bar:
        advance(bar, 2)
    assert silent.getvalue() == ""


def test_run_status_follows_the_plan_the_goal_and_the_recoveries() -> None:
    traj = SimpleNamespace(poses={0: np.array([0.0, 0.0, 0.0]), 1: np.array([1.0, 0.0, 0.0])})
    events = [
        {"event": "localized", "detail": {"keyframe": 3, "path": [3, 4, 5, 6]}},
        {"event": "keyframe", "detail": {"keyframe": 4, "index": 1}},
        {"event": "recovery", "detail": {"cause": "obstacle", "action": "replan"}},
        {"event": "replanned", "detail": {"keyframe": 8, "path": [3, 8, 6]}},
    ]
    assert run_status(events, traj, np.array([4.0, 4.0])) == {
        "node": 8, "path": "1/3", "goal": "5.00 m", "recoveries": 1}
    assert run_status(events[:2], traj) == {"node": 4, "path": "1/4", "goal": None,
                                            "recoveries": 0}
    assert run_status([], traj)["node"] is None
