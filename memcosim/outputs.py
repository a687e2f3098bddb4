"""Atomic writing of run outputs: CSV, JSON, figures and benchmark records.

Every file is written to a temporary sibling and renamed into place, so an interrupted run
never leaves a half-written file behind: what it finished stays readable, the rest is absent.
Files get the mode any new file gets (0666 less the umask).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from memcosim.provenance import benchmark_record


def prepare_out_dir(path: str | os.PathLike[str]) -> Path:
    """Create ``path`` (and parents) and check that it is writable.

    Raises
    ------
    ValueError
        If the folder cannot be created or written, naming the path.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out: cannot create {str(out)!r}: {exc.strerror}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"--out: folder {str(out)!r} is not writable")
    return out


@contextlib.contextmanager
def output_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """:func:`prepare_out_dir` for the span of a run: the folders it creates (``path`` and any
    missing parents) are removed again if the run leaves them empty, so that a run that fails
    before writing anything leaves no trace; a folder that existed is never removed."""
    out = Path(os.path.normpath(path))  # 'a/../b' is b: no folder a is made on the way
    absolute = Path(os.path.abspath(out))
    created = [folder for folder in (absolute, *absolute.parents) if not folder.exists()]
    prepare_out_dir(out)
    try:
        yield out
    finally:
        for folder in created:  # the deepest first
            if any(folder.iterdir()):
                break
            folder.rmdir()


def _new_sibling(path: Path) -> Path:
    """Create an empty, hidden, uniquely named file beside ``path`` (same suffix), with the
    mode any new file gets (0666 less the umask), unlike ``tempfile.mkstemp``'s 0600."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}{path.suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name beside {str(path)!r}")


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path`` (same suffix), then rename it to
    ``path``; on any error the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    tmp = _new_sibling(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_csv(path: str | os.PathLike[str], frame: pd.DataFrame) -> Path:
    """Write ``frame`` as CSV (header row, no index, floats round-tripping exactly), atomically."""
    return atomic_write(path, lambda tmp: frame.to_csv(tmp, index=False))


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays to plain Python; non-finite floats become ``None``."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | os.PathLike[str], data: Mapping[str, Any]) -> Path:
    """Write ``data`` as indented JSON, atomically (numpy values converted, NaN → null)."""
    text = json.dumps(_jsonable(data), indent=2, sort_keys=True) + "\n"
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_benchmark_json(
    path: str | os.PathLike[str], benchmark: str, figures: Mapping[str, Any]
) -> Path:
    """Write a benchmark's ``--json`` record (:func:`memcosim.provenance.benchmark_record`:
    its figures with name, date, commit, CPU, load and versions), creating the folder."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_json(path, benchmark_record(benchmark, figures))


def write_figure(path: str | os.PathLike[str], figure: Any, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG, atomically, and close it."""
    import matplotlib.pyplot as plt

    try:
        return atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=dpi, format="png"))
    finally:
        plt.close(figure)
