"""accel.outputs: atomic writes and output folders that a failed run does not leave behind."""

from __future__ import annotations

import pytest

from accel.outputs import atomic_write, output_folder


def test_a_failed_run_removes_the_folders_it_created(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "kept").mkdir()
    for out in ("new/deeper/run", "kept/new", "other/../x/y"):
        with pytest.raises(RuntimeError), output_folder(out):
            raise RuntimeError("the run failed before writing anything")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept"]
    assert list((tmp_path / "kept").iterdir()) == []


def test_a_run_that_wrote_keeps_its_folder_and_an_existing_one_stays(tmp_path):
    with output_folder(tmp_path / "a" / "b") as out:
        atomic_write(out / "result.txt", lambda tmp: tmp.write_text("done"))
    assert (tmp_path / "a" / "b" / "result.txt").read_text() == "done"
    with output_folder(tmp_path):
        pass
    assert tmp_path.is_dir()


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path):
    target = tmp_path / "summary.json"
    target.write_text("old")

    def failing(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(target, failing)
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == [target.name]
