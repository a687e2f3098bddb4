"""The command-line tools' shared helpers: one-line errors, and thread limits that the tools
(never the library objects) set and then restore."""

from __future__ import annotations

import pytest
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from memcosim.cli import limited_threads, run_cli


def _blas() -> set[int]:
    return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}


def test_run_cli_holds_threads_to_one_while_the_tool_runs_and_restores_them():
    seen: list[tuple[int, set[int]]] = []

    def main(argv):
        seen.append((torch.get_num_threads(), _blas()))
        return 0

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with threadpool_limits(2, user_api="blas"):
            assert run_cli(main, []) == 0
            assert seen == [(1, {1})]
            assert torch.get_num_threads() == 2 and _blas() == {2}
            assert run_cli(main, [], threads=None) == 0
            assert seen[1] == (2, {2})
    finally:
        torch.set_num_threads(before)


def test_limited_threads_restores_after_an_error():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(RuntimeError), limited_threads(1):
            assert torch.get_num_threads() == 1
            raise RuntimeError("boom")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_run_cli_turns_value_errors_into_one_line(capsys):
    def main(argv):
        raise ValueError("rows: must be >= 1, got 0")

    assert run_cli(main, []) == 2
    assert capsys.readouterr().err == "error: rows: must be >= 1, got 0\n"
