"""Sweep files: a TOML schema naming a base scenario and the points to fly, and its validation.

A sweep file has a ``[sweep]`` table and up to four tables of dotted scenario fields
(``accelerator.stuck_on_rate``, ``world.sensing``, ``max_steps``: any field of
``cosim/scenario.py``, quoted or written as nested keys):

.. code-block:: toml

    [sweep]
    name = "stuck-at"             # default: the file's stem
    description = "one line"
    scenario = "faults"           # bundled scenario name, or a path (relative to this file)
    action = "fly"                # "fly"; "train_fly": train a policy, then fly it;
                                  # "evaluate": the chip in the environment, no vehicle
    seeds = [0, 1, 2]             # or {start = 0, count = 100}; default: the scenario's seed
    episodes = 1                  # optional: the scenario's episode count for every point

    [set]                         # fixed for every point
    "link.loss" = 0.0

    [grid]                        # Cartesian product of these values
    "accelerator.stuck_on_rate" = [0.0, 0.005, 0.01]

    [[list]]                      # explicit combinations, one table each
    "accelerator.adc_bits" = 4
    "accelerator.dac_bits" = 6

    [random]                      # seeded random samples
    samples = 20
    seed = 0
    "accelerator.read_noise" = {uniform = [0.0, 0.05]}
    "accelerator.d2d" = {loguniform = [0.001, 0.1]}
    "accelerator.adc_bits" = {integers = [4, 8]}     # both ends included
    "world.sensing" = {choice = ["single", "multi"]}

    [train]                       # only with action = "train_fly": TrainSpec options
    algo = "mdqn"
    episodes = 300

With ``action = "train_fly"`` a field ``train.NAME`` (``train.lr``) sets a training option
in any of the four tables (``[train]`` holds :class:`nav.training.spec.TrainSpec` options), and
each point first trains a policy (:func:`nav.training.runner.run_training`; its env, sensing
mode, sensor preset, GNSS receiver, control period (the scenario's decision period) and seed
follow the point's scenario and seed unless ``[train]`` sets them), then flies the scenario
with it.

With ``action = "evaluate"`` each point programs the scenario's chip for its seed exactly as
``fly`` would (same programming flow, faults, spares, permutation, repair: the same
conductances) and runs the scenario's episodes greedily in the navigation environment alone
(:func:`cosim.evaluate.evaluate`): no vehicle process, no MAVLink, each action one voxel.
It costs a chip's programming and little more, so it is the action for curves over many
chips. The fields it would ignore are refused (:data:`EVALUATE_IGNORES`): ``link.*``, the
sensing pipelines' ``sensors.*_latency_s`` (they only feed the decision latency) and
``vehicle.*`` except ``vehicle.decision_period_s`` and ``vehicle.cell_size_m`` (the step the
environment and movers advance by, and the path's scale); its scenario must be
``accelerator.mode = "memristive"``.

The points are seeds × grid × list entries × random samples (a table left out counts as one
empty factor), seeds varying slowest. Each seed draws its own world and its own chip
instance (programming spread, stuck devices, read noise), so ``seeds = {count = 100}`` is a
Monte-Carlo over 100 chips. A field may appear in one table only.

:func:`load_sweep` validates everything before anything runs: the file's own keys, every
value of every field against the scenario schema (a swept value with ``[set]`` applied, a
``[set]`` value with the other ``[set]`` values, so that a cross-field rule such as the
shortest decision period sees the vehicle every point flies), then every whole point
(cross-field checks). Problems are collected, one line per bad field, and raised as
:class:`cosim.scenario.ScenarioError`.

Examples
--------
>>> spec = parse_sweep('''
... [sweep]
... scenario = "ideal"
... seeds = [0, 1]
... [grid]
... accelerator.adc_bits = [4, 8]
... ''', "example.toml")
>>> [(p.seed, p.settings["accelerator.adc_bits"]) for p in spec.points]
[(0, 4), (0, 8), (1, 4), (1, 8)]
>>> try:
...     parse_sweep('[sweep]\\nscenario = "ideal"\\n[grid]\\n"accelerator.adc_bits" = [8, 99]')
... except ScenarioError as error:
...     print(*error.problems, sep="\\n")
grid.accelerator.adc_bits: accelerator.adc_bits: must be in [1, 16]; got 99
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import sys
from importlib import resources
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from cosim.scenario import BUNDLED, Scenario, ScenarioError, load_scenario, validate

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: What a point does: ``fly`` the scenario; ``train_fly``: train a policy
#: (:func:`nav.training.runner.run_training` with the ``[train]`` options and the point's
#: ``train.*`` fields) and fly the scenario with it; ``evaluate``: program the point's chip
#: and run the episodes in the environment without the vehicle (:mod:`cosim.evaluate`).
#: A chip instance is a seed.
ACTIONS = ("fly", "train_fly", "evaluate")
#: Field prefixes an ``evaluate`` point would ignore (no link, no vehicle dynamics, no
#: decision latency: the sensing pipelines' latencies only feed it), and the ``vehicle``
#: fields it reads all the same.
EVALUATE_IGNORES = (
    "link.",
    "vehicle.",
    *(f"sensors.{stage}_latency_s" for stage in ("lidar", "vision", "imu", "gps", "fusion")),
)
EVALUATE_READS = ("vehicle.decision_period_s", "vehicle.cell_size_m")
#: Distributions of ``[random]`` fields: name -> what its value is.
DISTRIBUTIONS = {
    "uniform": "[lo, hi]",
    "loguniform": "[lo, hi] with 0 < lo",
    "integers": "[lo, hi] integers, both included",
    "choice": "a non-empty array of values",
}
#: Keys of ``[sweep]``.
SWEEP_KEYS = ("name", "description", "scenario", "action", "seeds", "episodes")
#: Prefix of the dotted fields that set a training option (``train.lr``).
TRAIN = "train."
#: Largest number of points one sweep file may ask for.
MAX_POINTS = 100_000
#: Bundled sweep names (``cosim/sweeps/NAME.toml``).
BUNDLED_SWEEPS = (
    "mdqn-stuck-at",
    "mdqn-stuck-at-chips",
    "mdqn-stuck-at-chips-repair",
    "mdqn-stuck-at-chips-fi",
    "mdqn-stuck-at-small",
    "mdqn-mitigations-small",
    "mdqn-spread-adc-small",
    "mdqn-spread-adc-chips",
    "mdqn-spread-adc-chips-fi",
    "mdqn-spread-adc-chips-repair",
    "mdqn-spread-adc-chips-rungs",
    "mdqn-read-noise-chips",
    "mdqn-ir-drop-chips",
    "mdqn-ir-comp-chips",
    "mdqn-ir-repair-chips",
    "table9-lr",
    "sensing-modes",
    "sensing-modes-realistic",
    "sensing-modes-pose",
    "sensing-modes-degraded",
    "decision-period",
    "faults-flown",
)


@dataclasses.dataclass(frozen=True)
class Point:
    """One run of a sweep: its index, seed, settings (dotted field -> value) and scenario."""

    index: int
    seed: int
    settings: dict[str, Any]
    scenario: Scenario | None = None
    train: dict[str, Any] | None = None
    """``nav.training.spec.TrainSpec`` options of a ``train_fly`` point (None: fly only)."""
    action: str = "fly"

    @property
    def id(self) -> str:
        """12 hex digits of a hash of the point's whole scenario, training options and action
        (other than ``fly``, so that fly points keep the ids they had before actions): its
        folder's name, stable when points are added to or removed from the sweep. A field
        added to the scenario schema changes every id (the scenario is hashed whole), so a
        folder written before it reruns its points."""
        data = dataclasses.asdict(self.scenario) if self.scenario is not None else {}
        text = json.dumps([self.seed, self.settings, data], sort_keys=True, default=str)
        if self.train is not None:
            text += json.dumps(self.train, sort_keys=True, default=str)
        if self.action != "fly":
            text += json.dumps(self.action)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: what it flies and its points in order."""

    name: str
    description: str
    scenario: str
    action: str
    fields: tuple[str, ...]
    """The swept fields (grid, list and random), in the order of the table's columns."""
    points: tuple[Point, ...]


def _plain(value: Any) -> Any:
    """A scenario as ``dataclasses.asdict`` gives it, in the shape TOML parses to."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def apply_settings(base: Scenario, seed: int | None, settings: dict[str, Any]) -> Scenario:
    """``base`` with ``seed`` and the dotted-field ``settings``, validated.

    Raises ``ScenarioError`` (one line per problem) for unknown fields or bad values.
    """
    data = _plain(dataclasses.asdict(base))
    if seed is not None:
        data["seed"] = seed
    for field, value in settings.items():
        *tables, key = field.split(".")
        table = data
        for name in tables:
            table = table.get(name)
            if not isinstance(table, dict):
                raise ScenarioError([f"{field}: {name!r} is not a table of the scenario"])
        table[key] = value
    return validate(data)


def _flatten(
    table: dict[str, Any], prefix: str = "", *, stop_at_distribution: bool = False
) -> dict[str, Any]:
    """Nested TOML keys -> dotted fields (``{"a": {"b": 1}}`` -> ``{"a.b": 1}``)."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        is_distribution = (
            stop_at_distribution and isinstance(value, dict) and set(value) <= set(DISTRIBUTIONS)
        )
        if isinstance(value, dict) and value and not is_distribution:
            flat.update(_flatten(value, f"{path}.", stop_at_distribution=stop_at_distribution))
        else:
            flat[path] = value
    return flat


def _is_int(value: Any) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> TypeGuard[int | float]:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _parse_seeds(value: Any, problems: list[str]) -> list[int] | None:
    if value is None:
        return None
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"start", "count"})
        start, count = value.get("start", 0), value.get("count")
        if unknown or not _is_int(start) or start < 0 or not _is_int(count) or count < 1:
            problems.append(
                "sweep.seeds: {start, count} must be integers with start >= 0 and count >= 1; "
                f"got {value!r}"
            )
            return None
        return list(range(start, start + count))
    if (
        not isinstance(value, list)
        or not value
        or not all(_is_int(s) and s >= 0 for s in value)
        or len(set(value)) != len(value)
    ):
        problems.append(
            "sweep.seeds: must be a non-empty array of distinct integers >= 0, "
            f"or {{start, count}}; got {value!r}"
        )
        return None
    return list(value)


def _check_values(
    base: Scenario,
    where: str,
    field: str,
    values: list[Any],
    problems: list[str],
    train_base: dict[str, Any] | None = None,
) -> None:
    """One line for ``field`` if any of ``values`` is not allowed (the first bad one named)."""
    bad: list[str] = []
    for value in values:
        if field.startswith(TRAIN):
            found = check_train(
                train_defaults(base, 0, {**(train_base or {}), field[len(TRAIN) :]: value})
            )
            bad.extend([found] if found else [])
            continue
        try:
            apply_settings(base, None, {field: value})
        except ScenarioError as error:
            bad.append(error.problems[0])
    if bad:
        more = f" ({len(bad)} of {len(values)} values bad)" if len(bad) > 1 else ""
        problems.append(f"{where}: {bad[0]}{more}")


def _shared(base: Scenario, settings: dict[str, Any]) -> Scenario:
    """``base`` with the fixed ``settings`` every point shares (``[set]``, ``sweep.episodes``),
    the context a swept value is checked in (a cross-field rule such as the shortest decision
    period may hold only with them); ``base`` itself when they are not valid together (then
    their own checks report it)."""
    try:
        return apply_settings(base, None, settings)
    except ScenarioError:
        return base


def train_defaults(base: Scenario, seed: int, options: dict[str, Any]) -> dict[str, Any]:
    """TrainSpec options of a point: the env, sensing mode, sensor preset, GNSS receiver,
    control period and seed follow the scenario and the point unless ``options`` set them.

    The control period ``step_s`` is the scenario's ``vehicle.decision_period_s``, so the
    policy trains on the per-step sensor noise it flies with (the IMU's and GNSS's per-step
    sigma and correlation depend on it; :class:`nav.training.spec.TrainSpec`). The receiver
    and the period are left out when they are TrainSpec's defaults, so that the points of
    sweeps written before them keep their ids."""
    from nav.sensors import DEFAULT_GNSS
    from nav.world import DEFAULT_STEP_S

    envs = {"table7": "dynamic", "crossing": "crossing-random"}
    scenario = envs.get(base.world.dynamic, "static")
    period = base.vehicle.decision_period_s
    return {
        "scenario": scenario,
        "sensing": base.world.sensing,
        "sensor_preset": base.sensors.preset,
        **({"gnss": base.sensors.gnss} if base.sensors.gnss != DEFAULT_GNSS else {}),
        **({"step_s": period} if period != DEFAULT_STEP_S else {}),
        "seed": seed,
        **options,
    }


def check_train(options: dict[str, Any]) -> str | None:
    """None if ``nav.training.spec.TrainSpec(**options)`` builds, else its one-line complaint."""
    from nav.training.spec import TrainSpec

    known = {f.name for f in dataclasses.fields(TrainSpec)}
    unknown = sorted(set(options) - known)
    if unknown:
        return f"{unknown[0]}: unknown training option (allowed: {', '.join(sorted(known))})"
    try:
        TrainSpec(**options)
    except (ValueError, TypeError) as exc:
        return str(exc).splitlines()[0]
    return None


def _parse_random(
    base: Scenario, table: Any, problems: list[str], train_base: dict[str, Any]
) -> tuple[dict[str, dict[str, Any]], int, int]:
    """The ``[random]`` fields with their distributions, the sample count and seed."""
    if not isinstance(table, dict):
        problems.append(f"random: must be a table; got {table!r}")
        return {}, 0, 0
    samples, seed = table.get("samples", 1), table.get("seed", 0)
    if not _is_int(samples) or not 1 <= samples <= MAX_POINTS:
        problems.append(f"random.samples: must be an integer in [1, {MAX_POINTS}]; got {samples!r}")
        samples = 0
    if not _is_int(seed) or seed < 0:
        problems.append(f"random.seed: must be an integer >= 0; got {seed!r}")
        seed = 0
    rest = {k: v for k, v in table.items() if k not in ("samples", "seed")}
    if not rest:
        problems.append("random: give at least one field with its distribution")
    fields: dict[str, dict[str, Any]] = {}
    allowed = ", ".join(f"{{{name} = {what}}}" for name, what in DISTRIBUTIONS.items())
    for field, dist in _flatten(rest, stop_at_distribution=True).items():
        where = f"random.{field}"
        if not isinstance(dist, dict) or len(dist) != 1:
            problems.append(f"{where}: must be one of {allowed}; got {dist!r}")
            continue
        ((kind, arg),) = dist.items()
        ok = isinstance(arg, list) and bool(arg)
        if kind != "choice":
            ok = ok and len(arg) == 2 and all(_is_number(a) for a in arg) and arg[0] <= arg[1]
            ok = ok and (kind != "loguniform" or arg[0] > 0)
            ok = ok and (kind != "integers" or all(_is_int(a) for a in arg))
        if not ok:
            problems.append(f"{where}: {{{kind} = ...}} must be {DISTRIBUTIONS[kind]}; got {arg!r}")
            continue
        _check_values(base, where, field, list(arg), problems, train_base)
        fields[field] = dist
    return fields, samples, seed


def _draw(fields: dict[str, dict[str, Any]], samples: int, seed: int) -> list[dict[str, Any]]:
    """``samples`` settings drawn from the distributions, field by field, in file order."""
    rng = np.random.default_rng(seed)
    columns: dict[str, list[Any]] = {}
    for field, dist in fields.items():
        ((kind, arg),) = dist.items()
        if kind == "uniform":
            columns[field] = [float(v) for v in rng.uniform(arg[0], arg[1], samples)]
        elif kind == "loguniform":
            logs = rng.uniform(np.log(arg[0]), np.log(arg[1]), samples)
            columns[field] = [float(v) for v in np.exp(logs)]
        elif kind == "integers":
            columns[field] = [int(v) for v in rng.integers(arg[0], arg[1], samples, endpoint=True)]
        else:
            columns[field] = [arg[int(i)] for i in rng.integers(0, len(arg), samples)]
    return [{f: columns[f][k] for f in fields} for k in range(samples)]


def _resolve_scenario(name: Any, source: str) -> str:
    if not isinstance(name, str) or not name:
        raise ScenarioError(
            [f"sweep.scenario: must name a bundled scenario or a file; got {name!r}"]
        )
    if name in BUNDLED:
        return name
    path = Path(name)
    if not path.is_absolute() and Path(source).parent.joinpath(path).is_file():
        return str(Path(source).parent / path)
    return name


def build_spec(data: dict[str, Any], source: str = "<string>") -> SweepSpec:
    """Validate a parsed sweep file and expand its points (see the module doc)."""
    problems: list[str] = []
    for key in sorted(set(data) - {"sweep", "set", "grid", "list", "random", "train"}):
        problems.append(f"{key}: unknown table (allowed: grid, list, random, set, sweep, train)")
    head = data.get("sweep")
    if not isinstance(head, dict):
        raise ScenarioError([*problems, "sweep: the [sweep] table with its scenario is required"])
    for key in sorted(set(head) - set(SWEEP_KEYS)):
        problems.append(f"sweep.{key}: unknown key (allowed: {', '.join(sorted(SWEEP_KEYS))})")
    try:
        scenario_name = _resolve_scenario(head.get("scenario"), source)
        base = load_scenario(scenario_name)
    except ScenarioError as error:
        raise ScenarioError(
            [*problems, *(f"sweep.scenario: {p}" for p in error.problems)]
        ) from None
    name = head.get("name", Path(source).stem)
    description = head.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            problems.append(f"sweep.{key}: must be a string; got {value!r}")
    action = head.get("action", "fly")
    if action not in ACTIONS:
        allowed = ", ".join(repr(a) for a in ACTIONS)
        problems.append(f"sweep.action: must be one of {allowed}; got {action!r}")
    seeds = _parse_seeds(head.get("seeds"), problems) or [base.seed]
    fixed: dict[str, Any] = {}
    if "episodes" in head:
        fixed["episodes"] = head["episodes"]
        _check_values(base, "sweep.episodes", "episodes", [head["episodes"]], problems)

    train_base: dict[str, Any] = {}
    train_table = data.get("train", {})
    if not isinstance(train_table, dict):
        problems.append(f"train: must be a table; got {train_table!r}")
        train_table = {}
    if train_table and action != "train_fly":
        problems.append("train: training options need sweep.action = 'train_fly'")
    for key, value in train_table.items():
        found = check_train(train_defaults(base, 0, {key: value}))
        if found:
            problems.append(f"train.{key}: {found}")
        else:
            train_base[key] = value

    def check(where: str, field: str, values: list[Any], context: Scenario | None = None) -> None:
        if field.startswith(TRAIN) and action != "train_fly":
            problems.append(f"{where}: training options need sweep.action = 'train_fly'")
            return
        _check_values(context or base, where, field, values, problems, train_base)

    seen: dict[str, str] = {"episodes": "sweep.episodes"} if "episodes" in head else {}

    def claim(field: str, where: str) -> bool:
        if field in seen:
            problems.append(f"{where}: {field} is also given in {seen[field]} (one table each)")
            return False
        if field == "seed":
            problems.append(f"{where}: the seed is swept by sweep.seeds, not as a field")
            return False
        ignored = field.startswith(EVALUATE_IGNORES) and field not in EVALUATE_READS
        if action == "evaluate" and ignored:
            problems.append(
                f"{where}: action 'evaluate' flies no vehicle and no link, so {field} "
                "would change nothing (use action = 'fly')"
            )
            return False
        table = where.split(".")[0]
        seen[field] = "list" if table.startswith("list") else table
        return True

    set_table = data.get("set", {})
    if not isinstance(set_table, dict):
        problems.append(f"set: must be a table; got {set_table!r}")
        set_table = {}
    set_values = {f: v for f, v in _flatten(set_table).items() if claim(f, f"set.{f}")}

    grid_table = data.get("grid", {})
    if not isinstance(grid_table, dict):
        problems.append(f"grid: must be a table; got {grid_table!r}")
        grid_table = {}
    grid_fields: dict[str, list[Any]] = {}
    for field, values in _flatten(grid_table).items():
        where = f"grid.{field}"
        if not isinstance(values, list) or not values:
            problems.append(f"{where}: must be a non-empty array of values; got {values!r}")
            continue
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            problems.append(f"{where}: repeats a value; got {values!r}")
            continue
        if claim(field, where):
            grid_fields[field] = values

    # Each [set] value in the context of the others and of the grid's first point (a value
    # such as a speed may be valid only with the swept periods, not with the base's), or of
    # the others alone where that point is not valid without this value.
    first = {f: values[0] for f, values in grid_fields.items()}
    for field, value in set_values.items():
        others = {f: v for f, v in {**fixed, **set_values}.items() if f != field}
        context = _shared(base, {**others, **first})
        if context is base:
            context = _shared(base, others)
        check(f"set.{field}", field, [value], context)
    fixed.update(set_values)
    shared = _shared(base, fixed)  # what every point has: the context of swept values
    listed = data.get("list", [])
    tables = [*(listed if isinstance(listed, list) else []), data.get("random", {})]
    mode_swept = "accelerator.mode" in grid_fields or any(
        isinstance(table, dict) and "accelerator.mode" in table for table in tables
    )  # then each point is checked below
    if action == "evaluate" and shared.accelerator.mode != "memristive" and not mode_swept:
        where = "set.accelerator.mode" if "accelerator.mode" in set_values else "sweep.scenario"
        problems.append(
            f"{where}: action 'evaluate' programs a chip, so accelerator.mode must be "
            f"'memristive'; got {shared.accelerator.mode!r}"
        )
    for field, values in grid_fields.items():  # with its own first value where [set] needs one
        own = _shared(base, {**fixed, field: values[0]})
        check(f"grid.{field}", field, values, shared if own is base else own)

    list_rows = data.get("list", [])
    if not isinstance(list_rows, list) or not all(isinstance(r, dict) for r in list_rows):
        problems.append(f"list: must be an array of tables ([[list]]); got {list_rows!r}")
        list_rows = []
    list_fields: list[str] = []
    rows: list[dict[str, Any]] = []
    for k, row in enumerate(list_rows):
        flat = _flatten(row)
        rows.append(flat)
        for field, value in flat.items():
            where = f"list[{k}].{field}"
            if field not in list_fields:
                if not claim(field, where):
                    continue
                list_fields.append(field)
            # In the context of the row's other values: a row is applied whole, so a
            # cross-field rule (spares need fault-aware pairs) holds or fails per row.
            others = {f: v for f, v in flat.items() if f != field}
            check(where, field, [value], _shared(shared, others) if others else shared)
    missing = [
        f"list[{k}]: must give every field of the list ({', '.join(list_fields)})"
        for k, row in enumerate(rows)
        if set(row) != set(list_fields)
    ]
    problems.extend(missing)

    random_fields: dict[str, dict[str, Any]] = {}
    samples = seed = 0
    if "random" in data:
        random_fields, samples, seed = _parse_random(shared, data["random"], problems, train_base)
        for field in list(random_fields):
            if not claim(field, f"random.{field}"):
                del random_fields[field]
            elif field.startswith(TRAIN) and action != "train_fly":
                check(f"random.{field}", field, [])

    if problems:
        raise ScenarioError(problems)
    factors: list[list[dict[str, Any]]] = [
        [
            dict(zip(grid_fields, combo, strict=True))
            for combo in itertools.product(*grid_fields.values())
        ],
        rows or [{}],
        _draw(random_fields, samples, seed) if random_fields else [{}],
    ]
    total = len(seeds) * np.prod([len(f) for f in factors], dtype=float)
    if total > MAX_POINTS:
        raise ScenarioError([f"sweep: {total:.0f} points; at most {MAX_POINTS} in one sweep"])
    points: list[Point] = []
    not_chips: list[int] = []  # evaluate points without a memristive chip
    for index, (s, *parts) in enumerate(itertools.product(seeds, *factors)):
        settings = {k: v for part in parts for k, v in part.items()}
        both = {**fixed, **settings}
        ours = {k: v for k, v in both.items() if not k.startswith(TRAIN)}
        train = None
        shown = ", ".join(f"{k}={v!r}" for k, v in settings.items())
        try:
            scenario = apply_settings(base, s, ours)
            if action == "evaluate" and scenario.accelerator.mode != "memristive":
                not_chips.append(index)
                continue
            if action == "train_fly":
                given = {k[len(TRAIN) :]: v for k, v in both.items() if k.startswith(TRAIN)}
                train = train_defaults(scenario, s, {**train_base, **given})
                found = check_train(train)
                if found:
                    raise ScenarioError([f"train: {found}"])
        except ScenarioError as error:
            problems.extend(f"point {index} (seed {s}; {shown}): {p}" for p in error.problems)
            if len(problems) >= 10:
                break
            continue
        points.append(Point(index, s, settings, scenario, train, action))
    if not_chips:
        problems.append(
            "accelerator.mode: action 'evaluate' programs a chip, so the mode must be "
            f"'memristive' ({len(not_chips)} of the points are 'digital', the first point "
            f"{not_chips[0]})"
        )
    if problems:
        raise ScenarioError(problems)
    ids: dict[str, int] = {}
    for p in points:
        if p.id in ids:
            raise ScenarioError([f"sweep: points {ids[p.id]} and {p.index} fly the same scenario"])
        ids[p.id] = p.index
    fields = (*grid_fields, *list_fields, *random_fields)
    return SweepSpec(str(name), str(description), scenario_name, action, fields, tuple(points))


def parse_sweep(text: str, source: str = "<string>") -> SweepSpec:
    """Parse and validate sweep TOML ``text``; TOML syntax errors become ScenarioError."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{source}: not valid TOML: {exc}"]) from None
    return build_spec(data, source)


def bundled_sweep_text(name: str) -> str:
    """The text of the bundled sweep file ``cosim/sweeps/NAME.toml``."""
    return resources.files("cosim.sweeps").joinpath(f"{name}.toml").read_text("utf-8")


def is_sweep_file(name: str) -> bool:
    """Whether ``name`` is a bundled sweep or a TOML file with a ``[sweep]`` table."""
    if name in BUNDLED_SWEEPS:
        return True
    path = Path(name)
    if name in BUNDLED or not path.is_file():
        return False
    try:
        return "sweep" in tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def load_sweep(name_or_path: str) -> SweepSpec:
    """A bundled sweep by name (see :data:`BUNDLED_SWEEPS`) or a sweep file by path."""
    if name_or_path in BUNDLED_SWEEPS:
        return parse_sweep(bundled_sweep_text(name_or_path), f"{name_or_path}.toml")
    try:
        text = Path(name_or_path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([f"sweep: cannot read {name_or_path!r}: {exc}"]) from None
    return parse_sweep(text, name_or_path)
