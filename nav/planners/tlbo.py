"""TLBO over waypoint paths: the classical baseline (the paper's ICVTLBO comparison).

Teaching–learning-based optimisation (Rao, Savsani & Vakharia 2011) minimises a cost over a
box by improving a population of "learners" in two phases per iteration, each with greedy
acceptance (a learner is replaced only by a strictly better one):

- teacher phase: with the population mean M, the best learner T and a teaching factor
  T_F ∈ {1, 2} drawn per learner, X′ = X + r ⊙ (T − T_F·M), r ~ U(0, 1)^D;
- learner phase: with a random partner P ≠ X, X′ = X + r ⊙ (X − P) if X is better than P,
  else X′ = X + r ⊙ (P − X).

Candidates are clipped to the box. Because acceptance is greedy, the best cost never rises:
:attr:`TLBOResult.history` is non-increasing. :func:`tlbo_minimize` is the generic optimiser.

:func:`tlbo_plan` applies it to 3-D paths: ``n_waypoints`` intermediate points between a fixed
start and goal, continuous coordinates in grid units (cell (i, j, k) is the unit cube centred
on (i, j, k)). The cost is the path's Euclidean length plus ``collision_weight`` times the
length of path lying in blocked cells (sampled every ``sample_step`` cells). Two encodings:

- ``"cylindrical"`` (default) — the cylindrical-vector encoding of ICVTLBO: each segment is
  (ρ, θ, Δz), horizontal length, heading relative to the start→goal azimuth (|θ| ≤
  ``max_turn``) and climb, so w_k = w_{k−1} + (ρ cos(α + θ), ρ sin(α + θ), Δz), clipped to the
  grid. This searches over segment shapes, which keeps paths forward-going and smooth;
- ``"cartesian"`` — waypoints' (x, y, z) directly.

What differs from ICVTLBO (Sensors 25(8):2407, 2025): we implement the cylindrical-vector
encoding and the standard TLBO teacher and learner phases, but not that paper's "interactive"
modifications of the two phases, nor its cost terms for terrain and communication links —
our cost is length plus obstacle penalty, since the grid world has neither. Rao's duplicate-
elimination step is also omitted.

The continuous result is discretised onto the grid (:func:`discretise_path`: dense sampling,
rounding to cells, diagonal steps split into axis moves through free cells, loops cut) so that
its length in moves is comparable with A*'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from nav.planners.astar import Cell, _check_endpoints, as_grid, manhattan

Encoding = Literal["cylindrical", "cartesian"]


@dataclass
class TLBOResult:
    """Outcome of :func:`tlbo_minimize`."""

    x: np.ndarray  # best solution
    cost: float  # its cost
    history: np.ndarray  # best cost before iteration 1 (index 0) and after each iteration
    evaluations: int  # cost-function calls
    population: np.ndarray = field(repr=False)  # final population
    costs: np.ndarray = field(repr=False)  # final population's costs


def tlbo_minimize(
    cost: Callable[[np.ndarray], float],
    lower: np.ndarray | Sequence[float],
    upper: np.ndarray | Sequence[float],
    *,
    population: int = 30,
    iterations: int = 100,
    rng: np.random.Generator | None = None,
    initial: np.ndarray | None = None,
) -> TLBOResult:
    """Minimise ``cost`` over the box [lower, upper] by TLBO (see module doc).

    ``initial`` (P × D) optionally seeds some of the population's rows.

    >>> res = tlbo_minimize(lambda x: float(np.sum(x**2)), [-5] * 3, [5] * 3,
    ...                     iterations=50, rng=np.random.default_rng(0))
    >>> bool(res.cost < 1e-3), bool(np.all(np.diff(res.history) <= 0))
    (True, True)
    """
    lo = np.asarray(lower, dtype=float).reshape(-1)
    hi = np.asarray(upper, dtype=float).reshape(-1)
    if lo.shape != hi.shape or lo.size == 0:
        raise ValueError(
            f"lower and upper must be equal-length vectors, got {lo.shape}, {hi.shape}"
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        raise ValueError("bounds must be finite with upper >= lower")
    if population < 2:
        raise ValueError(f"population must be >= 2, got {population}")
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    rng = rng if rng is not None else np.random.default_rng()
    dim = lo.size
    pop = lo + rng.random((population, dim)) * (hi - lo)
    if initial is not None:
        init = np.clip(np.asarray(initial, dtype=float).reshape(-1, dim), lo, hi)
        pop[: len(init)] = init[:population]
    evals = 0

    def f(x: np.ndarray) -> float:
        nonlocal evals
        evals += 1
        value = float(cost(x))
        return value if math.isfinite(value) else math.inf

    fit = np.array([f(x) for x in pop])
    history = [float(fit.min())]
    for _ in range(iterations):
        # teacher phase
        mean = pop.mean(axis=0)
        teacher = pop[int(np.argmin(fit))].copy()
        for i in range(population):
            tf = int(rng.integers(1, 3))
            cand = np.clip(pop[i] + rng.random(dim) * (teacher - tf * mean), lo, hi)
            fc = f(cand)
            if fc < fit[i]:
                pop[i], fit[i] = cand, fc
        # learner phase
        for i in range(population):
            j = int(rng.integers(population - 1))
            j += j >= i
            step = pop[i] - pop[j] if fit[i] < fit[j] else pop[j] - pop[i]
            cand = np.clip(pop[i] + rng.random(dim) * step, lo, hi)
            fc = f(cand)
            if fc < fit[i]:
                pop[i], fit[i] = cand, fc
        history.append(float(fit.min()))
    best = int(np.argmin(fit))
    return TLBOResult(pop[best].copy(), float(fit[best]), np.array(history), evals, pop, fit)


# ---------------------------------------------------------------------------- path planning


@dataclass
class TLBOPlan:
    """Outcome of :func:`tlbo_plan`."""

    waypoints: np.ndarray  # (n_waypoints + 2, 3) continuous points, start and goal included
    cells: list[Cell]  # the discretised 6-connected grid path
    cost: float  # best cost (see PathCost)
    length: float  # Euclidean length of the continuous path, in cells
    collision_length: float  # length of the continuous path inside blocked cells
    grid_collisions: int  # blocked cells on the discretised path
    history: np.ndarray  # best cost per iteration (non-increasing)
    evaluations: int
    encoding: str

    @property
    def collision_free(self) -> bool:
        """True if neither the continuous nor the discretised path enters a blocked cell."""
        return self.collision_length == 0.0 and self.grid_collisions == 0

    @property
    def grid_length(self) -> int:
        """Length of the discretised path in moves (compare with A*)."""
        return len(self.cells) - 1


class PathEncoding:
    """Decodes a TLBO vector into waypoints, for one start/goal/grid and encoding."""

    def __init__(
        self,
        shape: tuple[int, int, int],
        start: Cell,
        goal: Cell,
        n_waypoints: int,
        encoding: Encoding,
        max_turn: float,
    ) -> None:
        self.shape = shape
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        self.n = n_waypoints
        self.encoding = encoding
        self.box_hi = np.asarray(shape, dtype=float) - 1.0
        n_seg = n_waypoints + 1
        if encoding == "cartesian":
            self.lower = np.zeros(3 * n_waypoints)
            self.upper = np.tile(self.box_hi, n_waypoints)
        elif encoding == "cylindrical":
            d = self.goal - self.start
            d_xy = float(np.hypot(d[0], d[1]))
            self.azimuth = math.atan2(d[1], d[0]) if d_xy > 0 else 0.0
            rho_max = max(2.0 * d_xy, float(max(shape[0], shape[1]))) / n_seg
            dz_max = max(1.0, 2.0 * max(abs(float(d[2])), shape[2] / 2.0) / n_seg)
            self.lower = np.tile([0.0, -max_turn, -dz_max], n_waypoints)
            self.upper = np.tile([rho_max, max_turn, dz_max], n_waypoints)
        else:
            raise ValueError(f"encoding must be 'cylindrical' or 'cartesian', got {encoding!r}")

    def decode(self, x: np.ndarray) -> np.ndarray:
        """Waypoints (n + 2, 3), start and goal included."""
        v = np.asarray(x, dtype=float).reshape(self.n, 3)
        if self.encoding == "cartesian":
            mid = np.clip(v, 0.0, self.box_hi)
        else:
            mid = np.empty((self.n, 3))
            prev = self.start
            for k, (rho, theta, dz) in enumerate(v):
                heading = self.azimuth + theta
                prev = np.clip(
                    prev + np.array([rho * math.cos(heading), rho * math.sin(heading), dz]),
                    0.0,
                    self.box_hi,
                )
                mid[k] = prev
        return np.vstack([self.start, mid, self.goal])


def sample_path(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points along the polyline ``points`` at spacing ≤ ``step`` and the length each stands
    for (the lengths sum to the polyline's length)."""
    pts = np.asarray(points, dtype=float)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    counts = np.maximum(1, np.ceil(seg_len / step).astype(int))
    # midpoints of equal sub-segments: each sample stands for seg_len / count of length
    which = np.repeat(np.arange(len(seg)), counts)
    offsets = np.concatenate([np.arange(c) for c in counts]) + 0.5
    frac = offsets / counts[which]
    samples = pts[which] + frac[:, None] * seg[which]
    weights = seg_len[which] / counts[which]
    return samples, weights


def _cells_of(samples: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    hi = np.asarray(shape) - 1
    return np.clip(np.floor(samples + 0.5).astype(np.int64), 0, hi)


class PathCost(NamedTuple):
    """The terms of a continuous path's cost on a grid."""

    cost: float  # length + collision_weight · (collision_length + grid_collisions)
    length: float  # Euclidean length, in cells
    collision_length: float  # length of the continuous path inside blocked cells
    grid_collisions: int  # blocked cells on the discretised path
    cells: list[Cell]  # the discretised path


def path_cost(
    points: np.ndarray,
    grid: np.ndarray,
    *,
    collision_weight: float = 50.0,
    sample_step: float = 0.25,
) -> PathCost:
    """Cost of the continuous path ``points`` on ``grid`` (see :class:`PathCost`).

    Collisions are counted both along the continuous path and on its discretisation, so a
    path that clears an obstacle corner only diagonally — and would cut through it as a
    6-connected cell path — is penalised too.
    """
    samples, weights = sample_path(points, sample_step)
    cells = _cells_of(samples, grid.shape)
    blocked = grid[cells[:, 0], cells[:, 1], cells[:, 2]]
    length = float(weights.sum())
    hit = float(weights[blocked].sum())
    path = discretise_path(points, grid)
    grid_hits = int(sum(bool(grid[c]) for c in path))
    return PathCost(length + collision_weight * (hit + grid_hits), length, hit, grid_hits, path)


def discretise_path(points: np.ndarray, occupancy: np.ndarray, *, step: float = 0.1) -> list[Cell]:
    """A 6-connected cell path following the continuous polyline ``points``.

    Samples every ``step`` cells are rounded to cells; where consecutive cells differ along
    more than one axis the move is split into axis moves, preferring free intermediate cells;
    loops (revisited cells) are cut out. The first and last cells are those of the first and
    last points.
    """
    grid = as_grid(occupancy)
    pts = np.asarray(points, dtype=float)
    samples, _ = sample_path(pts, step)
    raw = _cells_of(np.vstack([pts[:1], samples, pts[-1:]]), grid.shape)
    keep = np.ones(len(raw), dtype=bool)
    keep[1:] = np.any(raw[1:] != raw[:-1], axis=1)
    cells: list[Cell] = []
    for c in map(tuple, raw[keep].tolist()):
        if cells:
            cur = list(cells[-1])
            while manhattan(cur, c) > 1:
                options = []
                for axis in range(3):
                    if cur[axis] != c[axis]:
                        nxt = cur.copy()
                        nxt[axis] += 1 if c[axis] > cur[axis] else -1
                        options.append(tuple(nxt))
                free = [o for o in options if not grid[o]]
                cur = list((free or options)[0])
                cells.append((cur[0], cur[1], cur[2]))
        cells.append((int(c[0]), int(c[1]), int(c[2])))
    # cut loops: when a cell comes back, drop everything since its first visit
    out: list[Cell] = []
    index: dict[Cell, int] = {}
    for c in cells:
        if c in index:
            for dropped in out[index[c] + 1 :]:
                index.pop(dropped, None)
            del out[index[c] + 1 :]
        else:
            index[c] = len(out)
            out.append(c)
    return out


def tlbo_plan(
    occupancy: np.ndarray,
    start: Sequence[int],
    goal: Sequence[int],
    *,
    n_waypoints: int = 4,
    population: int = 30,
    iterations: int = 100,
    encoding: Encoding = "cylindrical",
    max_turn: float = math.pi / 2,
    collision_weight: float = 50.0,
    sample_step: float = 0.25,
    seed: int | None = 0,
) -> TLBOPlan:
    """Plan a path from ``start`` to ``goal`` with TLBO over ``n_waypoints`` waypoints.

    The population is initialised uniformly in the encoding's box (one learner is the
    straight line, so the result is never worse than it). Returns a :class:`TLBOPlan`; check
    :attr:`TLBOPlan.collision_free` — TLBO is a heuristic and may end inside an obstacle.
    """
    grid = as_grid(occupancy)
    s, g = _check_endpoints(grid, start, goal)
    if n_waypoints < 1:
        raise ValueError(f"n_waypoints must be >= 1, got {n_waypoints}")
    if not 0.0 < max_turn <= math.pi:
        raise ValueError(f"max_turn must be in (0, pi], got {max_turn}")
    if collision_weight < 0 or sample_step <= 0:
        raise ValueError("collision_weight must be >= 0 and sample_step > 0")
    enc = PathEncoding(grid.shape, s, g, n_waypoints, encoding, max_turn)

    def cost(x: np.ndarray) -> float:
        return path_cost(
            enc.decode(x), grid, collision_weight=collision_weight, sample_step=sample_step
        ).cost

    straight = _straight_line(enc)
    res = tlbo_minimize(
        cost,
        enc.lower,
        enc.upper,
        population=population,
        iterations=iterations,
        rng=np.random.default_rng(seed),
        initial=straight[None, :],
    )
    pts = enc.decode(res.x)
    final = path_cost(pts, grid, collision_weight=collision_weight, sample_step=sample_step)
    return TLBOPlan(
        waypoints=pts,
        cells=final.cells,
        cost=final.cost,
        length=final.length,
        collision_length=final.collision_length,
        grid_collisions=final.grid_collisions,
        history=res.history,
        evaluations=res.evaluations,
        encoding=encoding,
    )


def _straight_line(enc: PathEncoding) -> np.ndarray:
    """The encoding of evenly spaced waypoints on the start–goal segment."""
    n_seg = enc.n + 1
    d = (enc.goal - enc.start) / n_seg
    if enc.encoding == "cartesian":
        return np.concatenate([enc.start + d * (k + 1) for k in range(enc.n)])
    rho = float(np.hypot(d[0], d[1]))
    return np.tile([rho, 0.0, d[2]], enc.n)
