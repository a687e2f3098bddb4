"""Shared fixtures of the report tests."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pytest

import reports.build as rb


def headings(html: str) -> list[str]:
    """The ids of a report page's sections, in order."""
    return re.findall(r"<h2 id=\"([^\"]+)\">", html)


@pytest.fixture
def report_with_sweep(tmp_path: Path) -> Callable[[Path], tuple[str, str, Path]]:
    """``build(folder)``: the report without producers, once plain and once with ``--sweep
    folder``; returns (plain page, page with the sweep, the latter's output folder), and
    checks that the sweep's one section sits just before the page's last one."""

    def build(folder: Path) -> tuple[str, str, Path]:
        empty = tmp_path / "empty"
        empty.mkdir(exist_ok=True)
        sizes = rb.Sizes(1, 1, 1, True, 60.0)
        rb.build(tmp_path / "plain", sizes, from_dir=empty, only=["host_times"])
        rb.build(tmp_path / "with", sizes, from_dir=empty, only=["host_times"], sweeps=[folder])
        plain = (tmp_path / "plain" / "report.html").read_text(encoding="utf-8")
        with_ = (tmp_path / "with" / "report.html").read_text(encoding="utf-8")
        added = [h for h in headings(with_) if h not in headings(plain)]
        assert len(added) == 1, added
        assert headings(with_) == [*headings(plain)[:-1], *added, headings(plain)[-1]]
        return plain, with_, tmp_path / "with"

    return build
