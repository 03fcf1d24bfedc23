"""Atomic writes: a failed write never replaces a good file, finished files get normal modes."""

from __future__ import annotations

import stat

import pytest

from topnav.files import atomic_write_bytes, atomic_write_files


def test_written_file_has_the_mode_open_would_give(tmp_path):
    atomic_write_bytes(tmp_path / "sub" / "a.bin", b"abc")
    plain = tmp_path / "plain.bin"
    plain.write_bytes(b"abc")
    path = tmp_path / "sub" / "a.bin"
    assert path.read_bytes() == b"abc"
    assert stat.S_IMODE(path.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)


def test_no_file_is_replaced_unless_all_were_written(tmp_path):
    good, other = tmp_path / "good.json", tmp_path / "other.npz"
    good.write_bytes(b"old")
    with pytest.raises(TypeError):
        atomic_write_files({good: b"new", other: "not bytes"})  # the second write fails
    assert good.read_bytes() == b"old" and not other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.json"]  # no temp files left
    atomic_write_files({good: b"new", other: b"x"})
    assert good.read_bytes() == b"new" and other.read_bytes() == b"x"


def test_atomic_output_renames_only_a_finished_file(tmp_path) -> None:
    from topnav.files import atomic_output

    out = tmp_path / "run.mp4"
    out.write_bytes(b"the good one")
    with pytest.raises(RuntimeError), atomic_output(out) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".mp4" and tmp != out
        tmp.write_bytes(b"half")
        raise RuntimeError("the writer failed")
    assert out.read_bytes() == b"the good one" and sorted(tmp_path.iterdir()) == [out]
    with atomic_output(out) as tmp:
        tmp.write_bytes(b"the new one")
    assert out.read_bytes() == b"the new one" and sorted(tmp_path.iterdir()) == [out]
