"""Argument types, error handling and thread limits shared by memcosim's command-line tools.

A user's mistake ends a command with exit status 2 and one line on stderr naming the
option, never a traceback. The types below check values as argparse parses them; model
constructors check the rest and raise ``ValueError`` naming the parameter, which
:func:`run_cli` turns into the same one-line exit.

Thread counts are a process-wide setting, so library objects never change them; the
command-line tools do, through :func:`run_cli`, which holds BLAS and torch to one thread
while the tool runs (:func:`limited_threads`). One thread is the faster choice for this
project's work: networks of a few hundred units, 128 × 128 tile solves, and several worker
processes side by side, where OpenBLAS's spin-waiting idle threads slow one another down.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Callable, Iterator, Sequence


def finite_float(text: str) -> float:
    """A finite float (rejects NaN and ±inf)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite float > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite float >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def unit_interval(text: str) -> float:
    """A finite float in [0, 1]."""
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are a single line and exit status 2."""

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        # Python 3.11's argparse drops the value of "--name=--" and stores [] without calling
        # the option's type; no option here takes "--" as a value.
        tokens = sys.argv[1:] if args is None else list(args)
        for token in tokens:
            name, sep, value = token.partition("=")
            if sep and name.startswith("-") and value == "--":
                self.error(f"argument {name}: expected a value, got '--'")
        return super().parse_known_args(tokens, namespace)

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


@contextlib.contextmanager
def limited_threads(threads: int | None) -> Iterator[None]:
    """Hold the BLAS and OpenMP pools (through threadpoolctl) and, when torch is loaded,
    torch's intra-op pool to ``threads`` for the ``with`` block, then restore them
    (``None``: leave them alone). Load torch before entering (import it at module level)
    for its pool to be held."""
    if threads is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        with threadpool_limits(threads):
            if torch is not None:
                torch.set_num_threads(threads)
            yield
    finally:
        if torch is not None and before is not None:
            torch.set_num_threads(before)


def run_cli(
    main: Callable[[Sequence[str] | None], int],
    argv: Sequence[str] | None = None,
    *,
    threads: int | None = 1,
) -> int:
    """Run ``main(argv)`` with :func:`limited_threads` ``(threads)``; a ``ValueError`` becomes
    one line on stderr and exit status 2, an interrupt exit status 130."""
    try:
        with limited_threads(threads):
            return main(argv)
    except ValueError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
