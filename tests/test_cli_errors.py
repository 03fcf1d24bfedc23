"""Every command given a bad file prints one line naming it and what is wrong, exits 2, and
shows no traceback (real files: random bytes, a non-UTF-8 dataflow, an empty folder)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bad")
    rng = __import__("numpy").random.default_rng(0)
    (root / "junk.mcap").write_bytes(rng.bytes(3000))
    (root / "junk.csv").write_bytes(rng.bytes(500))
    (root / "latin1.yaml").write_bytes("robot: r\u00e9\n".encode("latin-1"))
    (root / "empty").mkdir()
    return root


CASES = {
    "repeat, no memory": (["repeat", "--env", "room", "--memory", "{empty}"], "{empty}"),
    "retrace, no memory": (["retrace", "--env", "room", "--memory", "{empty}", "--out",
                            "{root}/r.csv"], "{empty}"),
    "memory build, junk": (["memory", "build", "{root}/junk.mcap", "--out", "{root}/m"],
                           "junk.mcap"),
    "map build, junk": (["map", "build", "{root}/junk.mcap", "--out", "{root}/mp"],
                        "junk.mcap"),
    "map info, no map": (["map", "info", "{empty}"], "{empty}"),
    "navigate, no map": (["navigate", "--map", "{empty}", "--env", "room", "--start",
                          "0,0,0", "--goal", "1"], "{empty}"),
    "info, junk": (["info", "{root}/junk.mcap"], "junk.mcap"),
    "play, junk": (["play", "{root}/junk.mcap"], "junk.mcap"),
    "replay, junk": (["replay", "{root}/junk.mcap"], "junk.mcap"),
    "replay, none": (["replay", "{root}/none.mcap"], "none.mcap"),
    "run, not UTF-8": (["run", "{root}/latin1.yaml"], "latin1.yaml"),
    "video, junk": (["video", "{root}/junk.mcap", "--out", "{root}/v.mp4"], "junk.mcap"),
    "video, none": (["video", "{root}/none.mcap"], "none.mcap"),
    "video, not an mp4": (["video", "{root}/junk.mcap", "--out", "{root}/v.avi"], "v.avi"),
    "train, junk": (["train", "{root}/junk.csv", "--out", "{root}/x.npz", "--report",
                     "{root}/x.json"], "junk.csv"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_file_gets_one_line_and_exit_2(bad: Path, case: str) -> None:
    argv, named = CASES[case]
    fill = {"root": str(bad), "empty": str(bad / "empty")}
    out = subprocess.run([sys.executable, "-m", "topnav", *(a.format(**fill) for a in argv)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert named.format(**fill) in lines[0]
    assert not (bad / "m").exists() and not (bad / "mp").exists()  # nothing half-written
    assert not list(bad.glob("*.mp4")) and not list(bad.glob(".v.mp4*"))


def test_version_and_the_command_list():
    """`topnav --version` prints the package's version; the command list names every bench
    of the bench table."""
    from topnav import __version__
    from topnav.cli.bench import BENCHES

    out = subprocess.run([sys.executable, "-m", "topnav", "--version"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == f"topnav {__version__}"
    usage = subprocess.run([sys.executable, "-m", "topnav"], capture_output=True, text=True,
                           timeout=60).stdout
    bench_line = next(line for line in usage.splitlines() if line.strip().startswith("bench "))
    assert all(name in bench_line for name in BENCHES)
    # Every bench module (one with a main, but the report) is in the table.
    import topnav.bench

    folder = Path(topnav.bench.__file__).parent
    modules = {p.stem for p in folder.glob("*.py") if "\ndef main(" in p.read_text()}
    assert modules - {"report"} == set(BENCHES)
