"""``memcosim SUBCOMMAND [ARGS...]``: the project's ``python -m`` entry points under one name.

``memcosim run static`` is exactly ``python -m cosim.run static``: the subcommand's module is
run as ``__main__`` (:func:`runpy.run_module`) with the remaining arguments, so options, exit
statuses, signal handling and messages are the module's own. The ``python -m`` forms stay.
"""

from __future__ import annotations

import runpy
import sys
from collections.abc import Sequence

#: Subcommand -> (module run as ``__main__``, one-line description).
COMMANDS: dict[str, tuple[str, str]] = {
    "characterise": ("accel.characterise", "device and array studies -> CSV/PNG"),
    "train": ("nav.train", "train a DQN / M-DQN navigation policy"),
    "experiments": ("nav.experiments", "Table 4 (reward ablation) and Table 9 (learning rate)"),
    "perception": ("nav.perception", "Table 3: the perception study of the sensing schemes"),
    "world": ("nav.world", "print a map, its static optimum and whether it meets a mover"),
    "run": ("cosim.run", "co-simulate a scenario: accelerator, environment and vehicle"),
    "sweep": ("cosim.sweep", "a sweep file or grid of co-simulations (Dask)"),
    "vehicle": ("cosim.vehicle", "the SITL-style vehicle as a MAVLink 2 endpoint"),
    "report": ("reports.build", "regenerate the paper's tables from our runs -> CSV + HTML"),
    "bench-page": ("reports.benchmarks", "the benchmark results page from benchmark --json files"),
}


def usage() -> str:
    """The help text: one line per subcommand."""
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "usage: memcosim SUBCOMMAND [ARGS...]  (memcosim SUBCOMMAND --help)\n\n" + "\n".join(
        lines
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the subcommand named by ``argv[0]`` with the rest of ``argv`` (default:
    ``sys.argv[1:]``); exit status 2 with one line for an unknown or missing subcommand."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print(usage(), file=sys.stderr)
        return 2
    if args[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"memcosim: unknown subcommand {name!r}; one of {', '.join(COMMANDS)}",
              file=sys.stderr)  # fmt: skip
        return 2
    module = COMMANDS[name][0]
    saved = sys.argv
    sys.argv = [module, *rest]  # runpy replaces argv[0] with the module's path
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as done:
        code = done.code
        if code is None or isinstance(code, int):
            return code or 0
        print(code, file=sys.stderr)
        return 1
    finally:
        sys.argv = saved
    return 0
