"""``table9_lr_sweep.csv``: the paper's Table 9 from the ``table9-lr`` sweep.

Drawn from ``python -m cosim.sweep`` folders that sweep the training's learning rate
``train.lr`` with a ``train_fly`` action (the bundled ``table9-lr`` sweep, on the maps
``world.dynamic`` = ``none``, the static map, and ``table7``, the dynamic one): each point
trains M-DQN with its seed and α on its map, then flies the trained policy on the sweep's
chip for ``episodes_flown`` episodes. Per (map, α), over the points whose status is ``ok``,
with the seed as the unit that varies (each seed is one trained policy):

* flown success [%]: mean over seeds of each seed's success rate flown on the chip ±
  the Student-t 95 % half-width over seeds (:func:`accel.stats.mean_ci95`);
* ex-situ success [%] (the trained policy's greedy success evaluated on the memristive
  network at the end of training, ``train_mdqn_success``) and greedy success in software
  [%] (``train_greedy_success``), mean ± CI over seeds;
* convergence episode: mean ± CI over the seeds that converged, and how many did;
* inference energy [µJ], modelled (the sweep's ledger): per step, and per flown episode
  (``inference_energy_j / episodes_flown``), mean ± CI over seeds.

Rows are keyed as :data:`reports.paper.TABLE9` (``static/lr=0.01``); the paper's values sit
beside ours in its ``paper_*`` columns. Failed or missing points are counted, not averaged.
The same point found in two folders is counted once (:func:`reports.sweeps.unique_points`).
Without such a folder the table says so in one line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from accel.stats import mean_ci95, mean_difference_p
from reports.paper import TABLE9
from reports.sweeps import read_sweep_csv, unique_points
from reports.tables import NOT_AVAILABLE, Table, assemble, lr_energy_note

MAP = "world.dynamic"
LR = "train.lr"
#: ``world.dynamic`` -> Table 9's environment.
MAPS = {"none": "static", "table7": "dynamic"}
REQUIRED = ("seed", "status", MAP, LR, "episodes_flown", "success_rate")
#: Figures read when the sweep has them (a column absent is read as not recorded).
OPTIONAL = (
    "train_mdqn_success",
    "train_greedy_success",
    "train_convergence_episode",
    "train_episodes",
    "inference_energy_per_step_j",
    "inference_energy_j",
)
#: The one line of the table when no table9-lr sweep was given.
NO_SWEEP = (
    f"{NOT_AVAILABLE}no table9-lr sweep given (python -m cosim.sweep table9-lr --out DIR, "
    "then python -m reports.build --sweep DIR)"
)
#: The table's heading beside the paper's caption in report.html.
SUBTITLE = "ours trained, then flown on the chip (cosim.sweep table9-lr)"
LR_SWEEP_COLUMNS = {
    "ours_seeds": "seeds (trained policies) averaged: points of the row whose status is ok [-]",
    "ours_points_not_ok": "points of the row failed or not run, left out [-]",
    "ours_success_rate_pct": "success flown on the chip, mean over seeds of each seed's "
    "success rate [%]",
    "ours_success_rate_pct_ci95": "half-width of its 95 % Student-t interval over seeds [%]",
    "ours_exsitu_success_rate_pct": "greedy success of the trained policy on the memristive "
    "network at the end of training (ex situ), mean over seeds [%]",
    "ours_exsitu_success_rate_pct_ci95": "half-width of its 95 % Student-t interval [%]",
    "ours_greedy_success_rate_pct": "greedy success of the software policy at the end of "
    "training, mean over seeds [%]",
    "ours_greedy_success_rate_pct_ci95": "half-width of its 95 % Student-t interval [%]",
    "ours_convergence_episodes": "convergence episode, mean over the seeds that converged "
    "[episodes]",
    "ours_convergence_episodes_ci95": "half-width of its 95 % Student-t interval [episodes]",
    "ours_converged_seeds": "seeds that converged [-]",
    "ours_inference_energy_per_step_uj_modelled": "inference energy per step flown on the "
    "chip (ledger), mean over seeds [µJ]",
    "ours_inference_energy_per_step_uj_modelled_ci95": "half-width of its 95 % Student-t "
    "interval [µJ]",
    "ours_inference_energy_per_episode_uj_modelled": "inference energy per flown episode, "
    "per seed inference_energy_j / episodes_flown, mean over seeds [µJ]",
    "ours_inference_energy_per_episode_uj_modelled_ci95": "half-width of its 95 % Student-t "
    "interval [µJ]",
}


def _per_episode_uj(ok: pd.DataFrame) -> pd.Series:
    """Per seed: inference energy per flown episode [µJ] (NaN where none was flown)."""
    return 1e6 * ok["inference_energy_j"] / ok["episodes_flown"].where(ok["episodes_flown"] > 0)


#: Per-seed figures averaged over seeds: (ours_* column, its samples from the ok rows).
_PER_SEED: tuple[tuple[str, Callable[[pd.DataFrame], pd.Series]], ...] = (
    ("ours_success_rate_pct", lambda ok: 100.0 * ok["success_rate"]),
    ("ours_exsitu_success_rate_pct", lambda ok: 100.0 * ok["train_mdqn_success"]),
    ("ours_greedy_success_rate_pct", lambda ok: 100.0 * ok["train_greedy_success"]),
    ("ours_convergence_episodes", lambda ok: ok["train_convergence_episode"]),
    (
        "ours_inference_energy_per_step_uj_modelled",
        lambda ok: 1e6 * ok["inference_energy_per_step_j"],
    ),
    ("ours_inference_energy_per_episode_uj_modelled", _per_episode_uj),
)


def setting(dynamic: str, lr: float) -> str:
    """Table 9's row key of a point on map ``dynamic`` (``world.dynamic``) with rate ``lr``.

    >>> setting("none", 0.01), setting("table7", 0.1)
    ('static/lr=0.01', 'dynamic/lr=0.1')
    """
    return f"{MAPS[dynamic]}/lr={float(lr):g}"


def read_lr_sweeps(folders: Sequence[str | os.PathLike[str]]) -> pd.DataFrame:
    """The rows of every folder's ``sweep.csv`` with their ``setting`` (one line naming
    ``--sweep`` on a missing file or column, or on a map Table 9 does not have)."""
    table = pd.concat([read_sweep_csv(f, REQUIRED) for f in folders], ignore_index=True)
    for column in OPTIONAL:
        if column not in table.columns:
            table[column] = math.nan
        table[column] = pd.to_numeric(table[column], errors="coerce")
    for column in ("success_rate", "episodes_flown", LR):
        table[column] = pd.to_numeric(table[column], errors="coerce")
    table = unique_points(table)
    unknown = sorted(set(table[MAP].astype(str)) - set(MAPS))
    if unknown:
        known = ", ".join(f"{k} ({v})" for k, v in MAPS.items())
        raise ValueError(f"--sweep: {MAP}: Table 9 has the maps {known}; got {', '.join(unknown)}")
    if table[LR].isna().any():
        raise ValueError(f"--sweep: {LR}: every point needs a numeric learning rate")
    table["setting"] = [setting(m, lr) for m, lr in zip(table[MAP], table[LR], strict=True)]
    return table


def _budget(ok: pd.DataFrame) -> str:
    """``"S seeds, E training episodes, F flown episodes per seed"`` of the ok rows."""

    def spread(column: str, unit: str) -> str:
        values = sorted({int(v) for v in ok[column].dropna()})
        if not values:
            return f"{unit} not recorded"
        shown = str(values[0]) if len(values) == 1 else f"{values[0]}–{values[-1]}"
        return f"{shown} {unit}"

    per_row = sorted(set(ok.groupby("setting")["seed"].nunique()))
    seeds = "no" if not per_row else str(per_row[0]) if len(per_row) == 1 else (
        f"{per_row[0]}–{per_row[-1]}"
    )  # fmt: skip
    return (
        f"Budget of this sweep: {seeds} seed(s) per row, "
        f"{spread('train_episodes', 'training episodes')} and "
        f"{spread('episodes_flown', 'flown episodes')} per seed."
    )


#: Significance level of :func:`separation_note`'s test [-].
ALPHA = 0.05


def separation_note(finished: pd.DataFrame) -> str:
    """Per map, whether the flown success of its best α differs from each other α's: the
    exact permutation test of the difference of their mean success over seeds
    (:func:`accel.stats.mean_difference_p`, two-sided, the seed the unit that varies the
    trained policy) at level :data:`ALPHA`, each comparison on its own (uncorrected), on the
    finished points' rows (``setting``, ``success_rate``).

    The test stays valid where every seed of a rate agrees (a t interval of width 0 bounds
    nothing there): five seeds at 100 % against five at 0 % give p = 0.008, a difference.
    Where a rate has one seed, or even complete separation could not reach the level (the
    smallest p is 2/C(n_a + n_b, n_a): 0.33 for two seeds against two, 0.1 for three against
    three), the note says there are too few seeds to tell.
    """
    parts = []
    for env in MAPS.values():
        rates = {
            key.split("/")[1]: part["success_rate"].dropna().to_numpy(float)
            for key, part in finished.groupby("setting")
            if key.startswith(f"{env}/")
        }
        rates = {k: v for k, v in rates.items() if v.size}
        if len(rates) < 2:
            parts.append(f"{env}: fewer than two rates flown, nothing to compare")
            continue
        best = max(rates, key=lambda k: rates[k].mean())
        verdicts = [_verdict(rates[best], rates[other], other) for other in rates if other != best]
        parts.append(f"{env}: {best} (best) against " + ", ".join(verdicts))
    return (
        "Flown success of each map's best α against the others, exact permutation test over "
        "seeds (uncorrected): " + "; ".join(parts) + "."
    )


def _verdict(best: np.ndarray, other: np.ndarray, name: str) -> str:
    """``"NAME: better (p = P, N and M seeds)"``, ``"... no difference resolved ..."`` or
    ``"... too few seeds to tell ..."`` (:func:`separation_note`)."""
    seeds = f"{best.size} and {other.size} seeds"
    if min(best.size, other.size) < 2 or 2 / math.comb(best.size + other.size, best.size) >= ALPHA:
        return f"{name}: too few seeds to tell ({seeds})"
    p = mean_difference_p(best, other)
    outcome = "better" if p < ALPHA else "no difference resolved"
    return f"{name}: {outcome} (p = {p:.2g}, {seeds})"


def lr_sweep_table(table: pd.DataFrame | None) -> Table:
    """Table 9 from the rows of :func:`read_lr_sweeps` (None: no sweep given, every row
    says so in one line)."""
    keys = [row["setting"] for row in TABLE9.rows]
    columns = {**LR_SWEEP_COLUMNS, **TABLE9.columns}
    if table is None:
        frame = assemble(TABLE9, {}, LR_SWEEP_COLUMNS, dict.fromkeys(keys, NO_SWEEP))
        return Table("table9_lr_sweep", TABLE9, frame, columns, subtitle=SUBTITLE)
    ours: dict[str, dict[str, Any]] = {}
    notes: dict[str, str] = {}
    settings = [*keys, *sorted(set(table["setting"]) - set(keys))]
    for key in settings:
        part = table[table["setting"] == key]
        ok = part[part["status"] == "ok"]
        not_ok = len(part) - len(ok)
        if ok.empty:
            why = "no point of this row in the sweep" if part.empty else "no point finished"
            notes[key] = f"{NOT_AVAILABLE}{why}"
            continue
        row: dict[str, Any] = {"ours_seeds": ok["seed"].nunique(), "ours_points_not_ok": not_ok}
        for name, samples in _PER_SEED:
            m = mean_ci95(samples(ok))
            row[name], row[f"{name}_ci95"] = m.mean, m.ci95
            if name == "ours_convergence_episodes":
                row["ours_converged_seeds"] = m.n
        ours[key] = row
        if not_ok:
            notes[key] = f"{not_ok} point(s) failed or not run, left out"
    frame = assemble(TABLE9, ours, LR_SWEEP_COLUMNS, notes, tuple(ours))
    finished = table[table["status"] == "ok"]
    return Table(
        "table9_lr_sweep",
        TABLE9,
        frame,
        columns,
        (
            "Ours: the table9-lr sweep (python -m cosim.sweep table9-lr): each point trains "
            "M-DQN (hardware-aware) with its seed and α on its map, then flies the trained "
            "policy on the chip in the co-simulation. Success is the flown success, mean over "
            "seeds ± 95 % Student-t interval over seeds (the seed varies the trained policy); "
            "N = seeds per row.",
            _budget(finished),
            separation_note(finished),
            lr_energy_note(ours),
        ),
        subtitle=SUBTITLE,
    )
