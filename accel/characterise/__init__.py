"""``python -m accel.characterise STUDY ...``: device and array characterisation studies.

Each study writes into ``--out DIR`` a CSV with a header row, a PNG and a ``summary.json``.
Every study module exposes ``add_parsers(subparsers, common)``, which adds its subcommands
with ``set_defaults(run=...)``; ``run(args) -> dict`` does the work and returns the summary.

Studies: ``iv``, ``pulse``, ``disturb``, ``program`` (:mod:`.device_studies`); ``mvm``,
``variability`` (:mod:`.array_studies`).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

import torch  # noqa: F401  (loaded before run_cli, which then holds its pool to one thread)

from accel.device import IntegrationError
from memcosim.cli import OneLineParser, nonnegative_int, run_cli
from memcosim.outputs import output_folder, write_json

#: Modules that contribute subcommands, in the order they appear in ``--help``.
STUDY_MODULES = ("accel.characterise.device_studies", "accel.characterise.array_studies")


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--out", required=True, help="output folder (created if absent)")
    common.add_argument("--seed", type=nonnegative_int, default=0, help="random seed [default 0]")
    common.add_argument("--quiet", action="store_true", help="no progress bar or final message")
    return common


def build_parser() -> argparse.ArgumentParser:
    """The ``accel.characterise`` parser with every study's subcommand."""
    parser = OneLineParser(prog="python -m accel.characterise", description=__doc__.split("\n")[0])
    subparsers = parser.add_subparsers(dest="study", required=True, parser_class=OneLineParser)
    common = _common_options()
    for name in STUDY_MODULES:
        importlib.import_module(name).add_parsers(subparsers, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, run the study, write ``summary.json``; return the exit status."""
    args = build_parser().parse_args(argv)
    with output_folder(args.out) as out:
        try:
            summary = args.run(args, out)
        except IntegrationError as exc:  # a runtime failure, not bad input: exit status 1
            sys.stderr.write(f"error: the ODE solver failed: {exc}\n")
            return 1
        write_json(out / "summary.json", {"study": args.study, "seed": args.seed, **summary})
    if not args.quiet:
        print(f"{args.study}: wrote {', '.join(sorted(p.name for p in out.iterdir()))} to {out}")
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """Entry point: :func:`main` with one-line errors and exit status 2 on bad input."""
    return run_cli(main, argv)
