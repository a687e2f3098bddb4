"""memcosim.outputs: atomic writes and output folders that a failed run does not leave behind."""

from __future__ import annotations

import pytest

from memcosim.outputs import atomic_write, output_folder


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


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_outputs_get_the_mode_the_umask_gives(tmp_path, umask):
    import os
    import stat

    import pandas as pd

    from memcosim.outputs import write_csv, write_json

    previous = os.umask(umask)
    try:
        written = [
            write_csv(tmp_path / "steps.csv", pd.DataFrame({"a": [1]})),
            write_json(tmp_path / "summary.json", {"a": 1}),
            atomic_write(tmp_path / "report.html", lambda tmp: tmp.write_text("<p>")),
        ]
    finally:
        os.umask(previous)
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask, path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)
