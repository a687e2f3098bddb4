"""``python -m nav.train``: train a DQN / Double DQN / M-DQN navigation policy.

The command line of :func:`nav.training.runner.run_training`: the options set the fields of
:class:`nav.training.spec.TrainSpec` (``--env`` is its ``scenario``; options not given take
its defaults), and the run writes to ``--out DIR`` the files listed in
:mod:`nav.training.runner` (``episodes.csv``, ``learning_curve.png``, ``best.pt`` /
``last.pt`` with sidecars, ``summary.json``).

``--resume DIR/last.pt`` continues that run as the uninterrupted run would (same episodes,
same weights; :mod:`nav.training.resume`). A resumed run takes the checkpoint's options; of
those given again, only ``--episodes`` (how many more), ``--eval-every`` and
``--eval-episodes`` may differ from the checkpoint's.

``--init CKPT`` (a bundled policy name such as ``dynamic``, or a checkpoint path) starts a new
run whose networks begin from that checkpoint's weights, with this command's options, a fresh
optimizer and replay buffer, and ε from the schedule's start: a fine-tune
(:mod:`nav.training.finetune`; e.g. of a trained policy with faults injected). The
checkpoint's observation length, actions and ``--hidden`` widths must be the run's; the
spec records ``init`` as given. Not with ``--resume``.

``--stuck-on-rate R`` and ``--stuck-off-rate R`` (fractions in [0, 1], default 0) train
``--algo mdqn`` with stuck-at faults injected, a new faulty chip per minibatch
(:class:`nav.mdqn.NoiseModel`), ``--fault-aware`` for a chip whose pairs are programmed
around their known stuck devices; the ex-situ evaluation then runs on a chip with those
faults. They go into the spec's ``mdqn`` (``{"hardware": {...}}``) and need ``--algo mdqn``.

``--objective distill`` (with ``--init TEACHER --algo mdqn`` and fault options) fine-tunes the
teacher by fault-injection distillation rather than TD learning: a student fitted to the
teacher's advantages on a new faulty chip per minibatch, on states the student meets on drawn
chips (:mod:`nav.training.distill`; ``--episodes`` student episodes, a round of fitting every
``--eval-every``, greedy evaluation on ``--eval-episodes`` drawn chips). Not with
``--resume``.

A progress bar (episodes, last return and success) is shown on a terminal unless ``--quiet``.
Bad options exit with status 2 and one line naming the option.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from memcosim.cli import (
    OneLineParser,
    nonnegative_int,
    positive_float,
    positive_int,
    run_cli,
    unit_interval,
)
from nav.sensors import GNSS_RECEIVERS, SENSOR_PRESETS
from nav.training.resume import resume_spec
from nav.training.runner import run_training
from nav.training.spec import (
    ALGOS,
    CLI_FIELDS,
    FUSION,
    OBJECTIVES,
    REWARD_DESIGNS,
    SCENARIOS,
    SENSING,
    TrainSpec,
)


def build_parser(*, defaults: bool = True) -> OneLineParser:
    """The command-line interface (see the module doc); ``defaults=False`` leaves every option
    that is not given as ``None`` (how :func:`main` tells which ones a resumed run sets)."""
    p = OneLineParser(prog="python -m nav.train", description=__doc__.splitlines()[0])
    p.add_argument("--env", dest="scenario", choices=tuple(SCENARIOS))
    p.add_argument("--reward", choices=REWARD_DESIGNS)
    p.add_argument("--algo", choices=ALGOS)
    p.add_argument("--sensing", choices=SENSING)
    p.add_argument("--fusion", choices=FUSION)
    p.add_argument("--sensor-preset", dest="sensor_preset", choices=SENSOR_PRESETS)
    p.add_argument("--gnss", choices=GNSS_RECEIVERS, help="realistic preset's GNSS receiver")
    p.add_argument("--episodes", type=positive_int)
    p.add_argument("--lr", type=positive_float)
    p.add_argument("--seed", type=nonnegative_int)
    p.add_argument("--hidden", type=_widths, help="e.g. 128,128")
    p.add_argument("--epsilon-episodes", type=positive_int)
    p.add_argument("--train-max-steps", type=positive_int)
    p.add_argument("--eval-every", type=positive_int)
    p.add_argument("--eval-episodes", type=positive_int)
    p.add_argument("--height-map", metavar="MAP", help="map name or file")
    p.add_argument("--step-s", type=positive_float, help="control period [s] (default 0.2)")
    p.add_argument(
        "--objective", choices=OBJECTIVES, help="td (default) or distill (needs --init, mdqn)"
    )
    p.add_argument("--stuck-on-rate", type=unit_interval, help="mdqn: devices stuck at 1/Ron [-]")
    p.add_argument("--stuck-off-rate", type=unit_interval, help="mdqn: devices stuck at 1/Roff [-]")
    p.add_argument(
        "--fault-aware",
        action="store_true",
        default=None,
        help="mdqn: pairs programmed around their stuck devices",
    )
    p.add_argument(
        "--resume", metavar="CKPT", help="continue this checkpoint (its options by default)"
    )
    p.add_argument(
        "--init", metavar="CKPT", help="start a new run from this policy's or checkpoint's weights"
    )
    p.add_argument("--out", metavar="DIR", required=True)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    if defaults:
        d = TrainSpec()
        p.set_defaults(**{name: getattr(d, name) for name in CLI_FIELDS})
    return p


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(positive_int(part) for part in text.split(","))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers >= 1, got {text!r}"
        ) from None


#: Options of ``--algo mdqn``'s fault injection, as :class:`nav.mdqn.MDQNHardware` fields.
_FAULT_OPTIONS = ("stuck_on_rate", "stuck_off_rate", "fault_aware")


def _fault_hardware(args: argparse.Namespace) -> dict[str, Any]:
    """The ``hardware`` fields of the fault options given (empty if none); raises ValueError
    naming the option when they cannot be used."""
    given = {
        name: getattr(args, name) for name in _FAULT_OPTIONS if getattr(args, name) is not None
    }
    if not given:
        return {}
    option = "--" + next(iter(given)).replace("_", "-")
    if args.resume is not None:
        raise ValueError(f"{option}: not with --resume (the checkpoint's faults are used)")
    if args.algo != "mdqn":
        raise ValueError(f"{option}: needs --algo mdqn, got --algo {args.algo}")
    on, off = given.get("stuck_on_rate", 0.0), given.get("stuck_off_rate", 0.0)
    if on + off > 1.0:
        raise ValueError(f"--stuck-on-rate + --stuck-off-rate must be <= 1, got {on} + {off}")
    return given


def spec_from_args(args: argparse.Namespace) -> TrainSpec:
    """The :class:`TrainSpec` of parsed command-line arguments."""
    spec = replace(TrainSpec(), **{name: getattr(args, name) for name in CLI_FIELDS})
    hardware = _fault_hardware(args)
    return replace(spec, mdqn={**spec.mdqn, "hardware": hardware}) if hardware else spec


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m nav.train``."""
    args = build_parser().parse_args(argv)
    if args.init is not None and args.resume is not None:
        raise ValueError("--init: not with --resume (a resumed run continues its own weights)")
    _fault_hardware(args)  # rejects misplaced fault options before anything runs
    if args.resume is None:
        spec = spec_from_args(args)
    elif not Path(args.resume).exists():
        raise ValueError(f"--resume: checkpoint {args.resume!r} not found")
    else:
        given = vars(build_parser(defaults=False).parse_args(argv))
        spec = resume_spec(args.resume, {k: given[k] for k in CLI_FIELDS if given[k] is not None})
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = shlex.join(["python", "-m", "nav.train", *argv_list])
    result = run_training(
        spec, args.out, resume=args.resume, progress=not args.quiet, command=command
    )
    s = result.summary
    print(
        f"greedy success {s['greedy_success']:.2f}, path {s['greedy_path_length']} "
        f"(A* {s['optimal_path_length']}), convergence episode {s['convergence_episode']}, "
        f"{s['env_steps_per_s']:.0f} env steps/s -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
