"""Shared fixtures of the report tests."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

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


def _t_interval(values: np.ndarray) -> tuple[float, float, int]:
    values = values[np.isfinite(values)]
    n = len(values)
    if n < 2:
        return (float(values.mean()) if n else math.nan), math.nan, n
    if np.all(values == values[0]):
        return float(values[0]), 0.0, n
    half = stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n)
    return float(values.mean()), float(half), n


@pytest.fixture
def t_interval() -> Callable[[np.ndarray], tuple[float, float, int]]:
    """The independent reference of the sections' means: ``(mean, 95 % Student-t half-width
    t_{0.975, n-1}·s/√n from scipy, n)`` of the finite values (half-width NaN below two
    values, 0 when all are equal)."""
    return _t_interval
