"""The 3-D voxel grid world: static map, dynamic obstacles, the drone's moves, collisions, bounds.

Frame and indices
    Voxel ``(x, y, z)`` with ``0 <= x < nx`` (east), ``0 <= y < ny`` (north), ``0 <= z < nz`` (up);
    every array of the world is indexed in that order, ``occupancy[x, y, z]``. Voxel ``(x, y, z)``
    spans ``[x, x+1) x [y, y+1) x [z, z+1)`` cells, i.e. its centre is at ``(x+0.5, y+0.5, z+0.5)``
    cell sizes from the grid's south-west ground corner. The ground lies below ``z = 0``; leaving
    the box (including below the ground or above the top level) is a boundary violation.

The truth
    :class:`World` holds what does not change in an episode (static occupancy, start, goal, the
    dynamic obstacles' rule) and a :class:`WorldState` holds what does (step count ``t``, drone
    voxel, dynamic obstacles' cells). :meth:`World.step` is a pure function ``(state, action) ->
    (state, events)``, so planners and reward functions can run it on copies.

Dynamic obstacles
    Each occupies a whole column (every level of its plan cell: the drone cannot overfly a moving
    vehicle) and moves along its direction at ``rate`` r cells per step, an exact fraction with
    0 < r <= 1 (Table 7's movers: r = 1). Fractional progress is carried and a move happens
    when a whole cell is covered: by step ``t`` an obstacle has made n(t) = floor(t·r) moves,
    so it moves during the step from ``t`` to ``t + 1`` exactly when
    floor((t + 1)·r) > floor(t·r) (r = 1/k: one cell every k-th step, the k-th, 2k-th, ...).
    A co-simulation gives the speed in m/s, r = v·Δt / cell (:func:`mover_rate`).
    **Reversal rule**: the move is
    decided from the obstacle's cell and direction at the start of the step; if the cell ahead is
    outside the plan or holds a static obstacle of any height, the direction is reversed and the
    obstacle moves one cell the other way in the same step; if that cell is blocked too it stays
    put (with the reversed direction). Dynamic obstacles ignore one another (they may overlap) and
    ignore the drone. The defaults are the paper's Table 7 (:data:`TABLE7_OBSTACLES`).

Crossing movers
    :class:`CrossingMovers` places movers that cross the static optimum (A*) at the times a
    drone flying it passes: each picks a step ``k`` of the path (one per equal share of it,
    seeded), a line across the path's direction there, and a start on that line whose motion
    under the reversal rule puts it in the path's plan cell at step ``k + phase``. Drawn once
    from its seed (the ``crossing`` scenario), or afresh each episode from the env's generator
    with ``redraw`` (random movers for training, phases jittered).

Collisions (all end the episode)
    - static: the drone's new voxel is a static obstacle voxel;
    - dynamic: after the step the drone is in a dynamic obstacle's column, or the drone and an
      obstacle swapped plan cells in the step (they passed through each other).

Command line
    ``python -m nav.world [--map NAME_OR_PATH] [--json]`` prints the map's size, start, goal and
    optimal path length, computed by a breadth-first search on the 6-connected grid of free
    static voxels (:func:`bfs_path_length`).
    ``python -m nav.world --scenario NAME_OR_PATH`` takes the map and the moving obstacles of a
    co-simulation scenario (a bundled name of ``cosim/scenarios`` or a TOML file; only its
    ``[world]`` ``map``, ``dynamic``, ``crossing_*`` and ``mover_speed_mps`` with the
    ``[vehicle]`` ``decision_period_s`` and ``cell_size_m`` are read), prints the plan at the
    flight level with the static optimum (A*, :func:`nav.planners.astar`) and a line ``static
    optimum: N steps; meets a moving obstacle: yes (first at step k)`` or ``...: no``, the path
    flown move by move through :meth:`World.step` (:func:`static_optimum_meets`).

Examples
--------
>>> world = World()                      # the bundled default map, no dynamic obstacles
>>> world.shape, world.start, world.goal
((32, 32, 6), (0, 31, 2), (31, 0, 2))
>>> state = world.initial_state()
>>> state, events = world.step(state, Action.RIGHT)
>>> state.pos, events.collision, events.boundary
((1, 31, 2), False, False)
>>> _, events = world.step(state, Action.FORWARD)   # y = 32 is outside: stay, flag it
>>> events.boundary
True
"""

from __future__ import annotations

import copy
import itertools
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum
from fractions import Fraction
from typing import Any, NamedTuple, TypedDict

import numpy as np

from nav.mapfile import HeightMap, load_map


class Action(IntEnum):
    """The six discrete actions, one voxel each, in the world frame (x east, y north, z up)."""

    FORWARD = 0  #: +y (north)
    BACKWARD = 1  #: -y (south)
    LEFT = 2  #: -x (west)
    RIGHT = 3  #: +x (east)
    ASCEND = 4  #: +z (up)
    DESCEND = 5  #: -z (down)


#: Voxel displacement ``(dx, dy, dz)`` of each :class:`Action`, indexed by the action's value.
ACTION_DELTAS: tuple[tuple[int, int, int], ...] = (
    (0, 1, 0),
    (0, -1, 0),
    (-1, 0, 0),
    (1, 0, 0),
    (0, 0, 1),
    (0, 0, -1),
)

#: Default control period [s] (assumption: a 5 Hz setpoint rate, so a 1 m cell per step is a
#: 5 m/s cruise; the paper states steps, not seconds).
DEFAULT_STEP_S = 0.2


@dataclass(frozen=True)
class DynamicObstacle:
    """A moving obstacle: a column that moves ``rate`` plan cells per step (module docstring).

    Attributes
    ----------
    name : str
        Label used in messages and renderings.
    start : tuple of int (x, y)
        Plan cell at ``t = 0``.
    direction : tuple of int (dx, dy)
        Unit step along one axis, or ``(0, 0)`` for a parked obstacle.
    rate : int or fractions.Fraction
        Speed [cells/step], exact, 0 < rate <= 1 (at most one cell per step, so that the swap
        rule sees every passage); ``Fraction(1, 3)``: one cell every third step.
    """

    name: str
    start: tuple[int, int]
    direction: tuple[int, int]
    rate: Fraction = Fraction(1)


def check_rate(rate: object, name: str) -> Fraction:
    """``rate`` [cells/step] as a :class:`~fractions.Fraction` if it is an exact number
    (int or Fraction) with 0 < rate <= 1; else ``ValueError`` naming ``name``.

    >>> check_rate(Fraction(2, 25), "rate")
    Fraction(2, 25)
    """
    if isinstance(rate, (int, Fraction)) and not isinstance(rate, bool) and 0 < rate <= 1:
        return Fraction(rate)
    raise ValueError(
        f"{name}: must be an int or fractions.Fraction in (0, 1] cells per step; got {rate!r}"
    )


def mover_rate(speed_mps: float, step_s: float, cell_size_m: float) -> Fraction:
    """A mover's rate r = v·Δt / cell [cells/step] at speed ``speed_mps`` [m/s], step
    ``step_s`` [s] and cell edge ``cell_size_m`` [m], computed exactly from the decimals the
    numbers print as (``repr``), so that ``0.7 m/s × 0.1 s`` is 7/100 of a cell, not the
    binary float just below it.

    >>> mover_rate(1.0, 1.0, 1.0), mover_rate(0.7, 0.1, 1.0), mover_rate(12.5, 0.08, 1.0)
    (Fraction(1, 1), Fraction(7, 100), Fraction(1, 1))
    """
    for name, value in (("speed_mps", speed_mps), ("step_s", step_s), ("cell_size_m", cell_size_m)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}: must be finite and > 0; got {value!r}")
    exact = [Fraction(repr(float(v))) for v in (speed_mps, step_s, cell_size_m)]
    return exact[0] * exact[1] / exact[2]


#: The four dynamic obstacles of the paper's Table 7: initial cell, direction, 1 cell/step.
TABLE7_OBSTACLES: tuple[DynamicObstacle, ...] = (
    DynamicObstacle("m1", (3, 0), (0, 1)),
    DynamicObstacle("m2", (31, 28), (-1, 0)),
    DynamicObstacle("m3", (15, 31), (0, -1)),
    DynamicObstacle("m4", (31, 4), (-1, 0)),
)

_DIRECTIONS = {(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)}

Cell = tuple[int, int, int]
PlanCell = tuple[int, int]


class WorldState(NamedTuple):
    """What changes during an episode (an immutable record).

    Attributes
    ----------
    t : int
        Steps taken since reset.
    pos : tuple of int (x, y, z)
        The drone's voxel (after a collision: the voxel it crashed into).
    dynamic : tuple of (x, y) tuples
        Plan cell of each dynamic obstacle at step ``t`` (in :attr:`World.dynamic_obstacles`
        order); equal to ``World.dynamic_positions(t)``.
    """

    t: int
    pos: Cell
    dynamic: tuple[PlanCell, ...]


class StepEvents(NamedTuple):
    """What happened in one step (flags; several may be set; an immutable record).

    Attributes
    ----------
    collision_static : bool
        The drone entered a static obstacle voxel.
    collision_dynamic : bool
        The drone shares a column with a dynamic obstacle after the step, or swapped with one.
    swap : bool
        The drone and a dynamic obstacle exchanged plan cells (implies ``collision_dynamic``).
    boundary : bool
        The action would have left the grid; the drone stayed where it was.
    goal : bool
        The drone is at the goal voxel and did not collide.
    """

    collision_static: bool = False
    collision_dynamic: bool = False
    swap: bool = False
    boundary: bool = False
    goal: bool = False

    @property
    def collision(self) -> bool:
        """Any collision, static or dynamic."""
        return self.collision_static or self.collision_dynamic

    def as_dict(self) -> dict[str, bool]:
        """The flags as a plain dict (plus ``collision``), e.g. for ``info`` or a CSV row."""
        d = self._asdict()
        d["collision"] = self.collision_static or self.collision_dynamic
        return d


def _as_cell(value: Iterable[int], name: str, dims: int) -> tuple[int, ...]:
    cell = tuple(int(v) for v in value)
    if len(cell) != dims:
        raise ValueError(f"{name} must have {dims} integer coordinates, got {value!r}")
    return cell


class World:
    """A 32 x 32 x H voxel world (any plan size works) with static and dynamic obstacles.

    Parameters
    ----------
    height_map : HeightMap, str, path or None
        The static map (see :func:`nav.mapfile.load_map`); ``None`` is the bundled default.
    dynamic : sequence of DynamicObstacle
        Moving obstacles; ``()`` for a static world, :data:`TABLE7_OBSTACLES` for the paper's.
    start, goal : tuple of int (x, y, z), optional
        Override the map's start/goal (which sit at the map's flight level).
    step_s : float
        Control period [s], used by the sensors' time-based models.

    Raises
    ------
    ValueError
        If start or goal is outside the grid or not a free voxel, if they coincide, or if a
        dynamic obstacle starts outside the plan, on a static obstacle, in the start column, or
        has a direction other than a unit axis step or ``(0, 0)``.

    Attributes
    ----------
    occupancy : ndarray of bool, shape (nx, ny, nz)
        Static occupancy indexed ``[x, y, z]`` (read-only); the array planners take.
    heights : ndarray of int, shape (nx, ny)
        Static obstacle height of each column [levels] (read-only).
    start, goal : tuple of int (x, y, z)
    shape : tuple of int (nx, ny, nz)
    cell_size_m, flight_level, step_s, dynamic_obstacles, name
    """

    def __init__(
        self,
        height_map: HeightMap | str | os.PathLike[str] | None = None,
        dynamic: Sequence[DynamicObstacle] = (),
        *,
        start: Sequence[int] | None = None,
        goal: Sequence[int] | None = None,
        step_s: float = DEFAULT_STEP_S,
    ) -> None:
        hm = load_map(height_map)
        if not (np.isfinite(step_s) and step_s > 0):
            raise ValueError(f"step_s must be > 0 [s], got {step_s}")
        self.name = hm.name
        self.cell_size_m = float(hm.cell_size_m)
        self.flight_level = int(hm.flight_level)
        self.step_s = float(step_s)
        self.heights = np.array(hm.heights, dtype=np.int64)
        self.heights.setflags(write=False)
        self.occupancy = hm.occupancy()
        self.occupancy.setflags(write=False)
        nx, ny, nz = self.occupancy.shape
        self.shape: Cell = (int(nx), int(ny), int(nz))
        default_start = (*hm.start, hm.flight_level)
        default_goal = (*hm.goal, hm.flight_level)
        self.start: Cell = self._free_cell(default_start if start is None else start, "start")
        self.goal: Cell = self._free_cell(default_goal if goal is None else goal, "goal")
        if self.start == self.goal:
            raise ValueError(f"start and goal are the same voxel {self.start}")
        self.dynamic_obstacles: tuple[DynamicObstacle, ...] = ()
        self._dyn_cells: list[tuple[PlanCell, ...]] = []
        self._dyn_dirs: tuple[PlanCell, ...] = ()
        self._dyn_rates: tuple[tuple[int, int], ...] = ()  # (numerator, denominator)
        self.set_dynamic(dynamic)

    # ----------------------------------------------------------------- validation
    def in_bounds(self, cell: Sequence[int]) -> bool:
        """Whether voxel ``(x, y, z)`` is inside the grid."""
        return all(0 <= c < n for c, n in zip(cell, self.shape, strict=True))

    def _free_cell(self, value: Sequence[int], name: str) -> Cell:
        cell = _as_cell(value, name, 3)
        if not self.in_bounds(cell):
            raise ValueError(f"{name} {cell} is outside the grid of shape {self.shape}")
        if self.occupancy[cell]:
            raise ValueError(f"{name} {cell} is inside a static obstacle (map {self.name})")
        return cell  # type: ignore[return-value]

    def _plan_blocked(self, x: int, y: int) -> bool:
        nx, ny = self.heights.shape
        return not (0 <= x < nx and 0 <= y < ny) or self.heights[x, y] > 0

    def _check_obstacle(self, ob: DynamicObstacle) -> DynamicObstacle:
        start = _as_cell(ob.start, f"dynamic obstacle {ob.name} start", 2)
        direction = _as_cell(ob.direction, f"dynamic obstacle {ob.name} direction", 2)
        if direction not in _DIRECTIONS:
            raise ValueError(
                f"dynamic obstacle {ob.name} direction {direction} must be a unit axis step "
                "or (0, 0)"
            )
        if self._plan_blocked(*start):
            raise ValueError(
                f"dynamic obstacle {ob.name} start {start} is outside the plan or on a static "
                f"obstacle (map {self.name})"
            )
        if start == self.start[:2]:
            raise ValueError(f"dynamic obstacle {ob.name} starts in the drone's start column")
        rate = check_rate(ob.rate, f"dynamic obstacle {ob.name} rate")
        return DynamicObstacle(ob.name, start, direction, rate)  # type: ignore[arg-type]

    def set_dynamic(self, dynamic: Sequence[DynamicObstacle]) -> None:
        """Replace the moving obstacles (validated as in the constructor), e.g. movers drawn
        afresh for an episode; states made before refer to the old ones."""
        self.dynamic_obstacles = tuple(self._check_obstacle(ob) for ob in dynamic)
        self._dyn_cells = [tuple(o.start for o in self.dynamic_obstacles)]
        self._dyn_dirs = tuple(o.direction for o in self.dynamic_obstacles)
        self._dyn_rates = tuple(
            (o.rate.numerator, o.rate.denominator) for o in self.dynamic_obstacles
        )

    def with_dynamic(self, dynamic: Sequence[DynamicObstacle]) -> World:
        """A copy of this world (sharing its read-only static arrays) with other movers."""
        other = copy.copy(self)
        other.set_dynamic(dynamic)
        return other

    # ----------------------------------------------------------- dynamic obstacles
    def _move(self, cell: PlanCell, direction: PlanCell) -> tuple[PlanCell, PlanCell]:
        """One cell's move under the reversal rule: ``(new cell, new direction)``."""
        (x, y), (dx, dy) = cell, direction
        if self._plan_blocked(x + dx, y + dy):
            dx, dy = -dx, -dy
            if self._plan_blocked(x + dx, y + dy):
                return (x, y), (dx, dy)
        return (x + dx, y + dy), (dx, dy)

    def _advance(self, cells: tuple[PlanCell, ...], t: int) -> tuple[PlanCell, ...]:
        """The cells at step ``t + 1`` from those at step ``t``: an obstacle of rate p/q moves
        when floor((t + 1)·p/q) > floor(t·p/q) (module docstring)."""
        moved, dirs = [], []
        for cell, direction, (p, q) in zip(cells, self._dyn_dirs, self._dyn_rates, strict=True):
            if (t + 1) * p // q == t * p // q:
                moved.append(cell)
                dirs.append(direction)
                continue
            new, direction = self._move(cell, direction)
            moved.append(new)
            dirs.append(direction)
        self._dyn_dirs = tuple(dirs)
        return tuple(moved)

    def _dynamic_at(self, t: int) -> tuple[PlanCell, ...]:
        if t < 0:
            raise ValueError(f"step t must be >= 0, got {t}")
        cache = self._dyn_cells
        while len(cache) <= t:
            cache.append(self._advance(cache[-1], len(cache) - 1))
        return cache[t]

    def dynamic_positions(self, t: int) -> np.ndarray:
        """Plan cells of the dynamic obstacles at step ``t``: int array (M, 2) of ``[x, y]``."""
        return np.array(self._dynamic_at(t), dtype=np.int64).reshape(-1, 2)

    def dynamic_trajectory(self, steps: int) -> np.ndarray:
        """Cells for ``t = 0 .. steps``: int array of shape (steps + 1, M, 2)."""
        self._dynamic_at(steps)
        return np.array(self._dyn_cells[: steps + 1], dtype=np.int64).reshape(steps + 1, -1, 2)

    def occupancy_at(self, t: int) -> np.ndarray:
        """Static plus dynamic occupancy at step ``t``: new bool array of shape (nx, ny, nz)."""
        occ = self.occupancy.copy()
        for x, y in self._dynamic_at(t):
            occ[x, y, :] = True
        return occ

    # ------------------------------------------------------------------- dynamics
    def initial_state(self) -> WorldState:
        """The state at ``t = 0``: the drone at :attr:`start`."""
        return WorldState(t=0, pos=self.start, dynamic=self._dynamic_at(0))

    def step(self, state: WorldState, action: int) -> tuple[WorldState, StepEvents]:
        """Apply ``action`` (an :class:`Action` or its int) to ``state``; return the new state
        and the step's :class:`StepEvents`. Pure: ``state`` is not modified."""
        dx, dy, dz = ACTION_DELTAS[action]
        x, y, z = state.pos
        new = (x + dx, y + dy, z + dz)
        nx, ny, nz = self.shape
        boundary = not (0 <= new[0] < nx and 0 <= new[1] < ny and 0 <= new[2] < nz)
        if boundary:
            new = state.pos
        return self._arrive(state, new, boundary)

    def arrive(
        self, state: WorldState, pos: Sequence[int], *, boundary: bool = False
    ) -> tuple[WorldState, StepEvents]:
        """End a step of ``state`` with the drone in voxel ``pos`` (any voxel of the grid,
        e.g. the one containing a flown position); the new state and the step's events.

        The collision, swap and goal rules are :meth:`step`'s, applied to ``pos`` whatever
        the distance from ``state.pos``; ``boundary`` flags a step that met the airspace's
        edge (the caller decides how). Pure, like :meth:`step`.
        """
        new = tuple(int(v) for v in pos)
        if not self.in_bounds(new):
            raise ValueError(f"pos {new} is outside the grid of shape {self.shape}")
        return self._arrive(state, new, bool(boundary))  # type: ignore[arg-type]

    def _arrive(
        self, state: WorldState, new: Cell, boundary: bool
    ) -> tuple[WorldState, StepEvents]:
        x, y, _ = state.pos
        collision_static = bool(self.occupancy[new])
        before = state.dynamic
        after = self._dynamic_at(state.t + 1)
        plan_old, plan_new = (x, y), new[:2]
        inside = plan_new in after
        # an obstacle moved from plan_new to plan_old while the drone moved the other way
        swap = plan_new != plan_old and (plan_new, plan_old) in zip(before, after, strict=True)
        collision_dynamic = inside or swap
        goal = new == self.goal and not (collision_static or collision_dynamic)
        events = StepEvents(collision_static, collision_dynamic, swap, boundary, goal)
        return WorldState(state.t + 1, new, after), events


# ------------------------------------------------------------------ crossing movers
#: The :class:`CrossingMovers` fields a co-simulation scenario sets, as ``world.crossing_*``
#: (``cosim.scenario.WorldSection``; the others keep their defaults there).
#: Their speed is the scenario's ``world.mover_speed_mps`` (:attr:`CrossingMovers.rate`).
SCENARIO_CROSSING_FIELDS = ("count", "phase", "seed")


@dataclass(frozen=True)
class CrossingMovers:
    """Movers that cross the static optimum when a drone flying it passes (module docstring).

    Step ``k`` of mover ``i`` is drawn uniformly from the ``i``-th of ``count`` equal shares
    of the path's steps ``margin .. n - margin`` (``n`` = the A* path's length,
    :func:`nav.planners.astar`);
    its line runs through the path's plan cell there at right angles to the path's last
    horizontal move up to ``k`` (the first one after it if the path only climbs or descends
    before ``k``; along y if it never moves horizontally): along x if that move is along y,
    along y otherwise; its start and direction are drawn among those on that line
    (free plan cells outside the start column, either direction) whose motion under the
    reversal rule, at ``rate`` cells per step, is in that cell at step ``k + phase_i``.
    A path too short for ``count`` shares (``movers.count: ...``) and a share with no such
    mover at any of its steps (``movers.phase: ...``) are errors (``ValueError`` naming the
    field, as ``__post_init__``'s do).

    Attributes
    ----------
    count : int
        Movers [-], ``>= 1``.
    rate : int or fractions.Fraction
        Speed of every mover [cells/step], exact, in (0, 1] (:class:`DynamicObstacle`).
    phase : int
        Steps after the drone's passage at which each mover is in the path's cell [steps];
        negative: before. ``0`` makes flying the static optimum collide at the first ``k``.
    phase_jitter : int
        Each mover's phase is ``phase + j``, ``j`` uniform in ``[-phase_jitter, phase_jitter]``
        [steps], ``>= 0``.
    margin : int
        Steps at each end of the path that no mover crosses [steps], ``>= 1``. Ours: 4, the
        half-width of the env's observation patch, so that a drone is never met before it has
        had a mover in view.
    seed : int
        Seeds the draw when it is not redrawn [-].
    redraw : bool
        Draw afresh each episode from the env's generator (random movers for training)
        instead of once from ``seed``.
    """

    count: int = 3
    rate: Fraction = Fraction(1)
    phase: int = 0
    phase_jitter: int = 0
    margin: int = 4
    seed: int = 0
    redraw: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", check_rate(self.rate, "movers.rate"))
        lows = {"count": 1, "phase_jitter": 0, "margin": 1, "seed": 0}
        for name, lo in lows.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValueError(f"movers.{name}: must be an integer >= {lo}; got {value!r}")
        if isinstance(self.phase, bool) or not isinstance(self.phase, int):
            raise ValueError(f"movers.phase: must be an integer; got {self.phase!r}")

    def draw(
        self, world: World, rng: np.random.Generator | None = None
    ) -> tuple[DynamicObstacle, ...]:
        """The movers for ``world``: drawn from ``rng`` if given, else from :attr:`seed`."""
        from nav.planners import astar

        rng = np.random.default_rng(self.seed) if rng is None else rng
        path = astar(world.occupancy, world.start, world.goal)
        n = 0 if path is None else len(path) - 1
        if path is None or n - self.margin < self.margin + self.count - 1:
            raise ValueError(
                f"movers.count: the static optimum ({n} steps) is too short for {self.count} "
                f"movers {self.margin} steps from its ends"
            )
        bounds = np.linspace(self.margin, n - self.margin + 1, self.count + 1)
        movers = []
        for i in range(self.count):
            lo, hi = int(np.ceil(bounds[i])), max(int(np.ceil(bounds[i + 1])), int(bounds[i]) + 1)
            steps = np.arange(lo, hi)
            phase = self.phase + int(rng.integers(-self.phase_jitter, self.phase_jitter + 1))
            for k in rng.permutation(steps):
                found = self._candidates(world, path, int(k), phase)
                if found:
                    start, direction = found[int(rng.integers(len(found)))]
                    movers.append(DynamicObstacle(f"c{i + 1}", start, direction, self.rate))
                    break
            else:
                raise ValueError(
                    f"movers.phase: no mover at {self.rate} cells per step can cross the static "
                    f"optimum at steps {lo}..{hi - 1} with phase {phase}"
                )
        return tuple(movers)

    def _candidates(
        self, world: World, path: Sequence[Cell], k: int, phase: int
    ) -> list[tuple[PlanCell, PlanCell]]:
        """(start, direction) of every mover on the line across ``path[k]`` that is in its
        plan cell at step ``k + phase``."""
        t_meet = k + phase
        if t_meet < 1:
            return []
        x, y, _ = path[k]
        along_x = _moves_along_y(path, k)  # cross the path's horizontal motion at right angles
        nx, ny = world.heights.shape
        line = [(c, y) for c in range(nx)] if along_x else [(x, c) for c in range(ny)]
        axis = ((1, 0), (-1, 0)) if along_x else ((0, 1), (0, -1))
        options = [
            (cell, d)
            for cell in line
            if not world._plan_blocked(*cell) and cell != world.start[:2]
            for d in axis
        ]
        if not options:
            return []
        probe = world.with_dynamic([DynamicObstacle("p", c, d, self.rate) for c, d in options])
        at = probe._dynamic_at(t_meet)
        return [opt for opt, cell in zip(options, at, strict=True) if cell == (x, y)]


def _moves_along_y(path: Sequence[Cell], k: int) -> bool:
    """Whether the last horizontal move of ``path`` up to step ``k`` (else the first after
    it) is along y; ``False`` if the path has none."""
    order = [*range(k, 0, -1), *range(k + 1, len(path))]
    for j in order:
        (x0, y0, _), (x1, y1, _) = path[j - 1], path[j]
        if (x0, y0) != (x1, y1):
            return x0 == x1
    return False


# ---------------------------------------------------------------------- search
_NEIGHBOURS = np.array(ACTION_DELTAS, dtype=np.int64)


def bfs_distances(occupancy: np.ndarray, start: Sequence[int]) -> np.ndarray:
    """Steps from ``start`` to every voxel on the 6-connected grid of free voxels.

    A vectorised wavefront: each iteration grows the reached set by one step in all six
    directions at once.

    Parameters
    ----------
    occupancy : ndarray of bool, shape (nx, ny, nz)
        ``True`` = blocked, indexed ``[x, y, z]``.
    start : tuple of int (x, y, z)
        Must be a free voxel.

    Returns
    -------
    ndarray of int, shape (nx, ny, nz)
        Distance in steps; ``-1`` where unreachable (and in blocked voxels).
    """
    occ = np.asarray(occupancy, dtype=bool)
    start = _as_cell(start, "start", occ.ndim)
    if occ[start]:
        raise ValueError(f"start {start} is a blocked voxel")
    free = ~occ
    dist = np.full(occ.shape, -1, dtype=np.int64)
    frontier = np.zeros(occ.shape, dtype=bool)
    frontier[start] = True
    dist[start] = 0
    d = 0
    while frontier.any():
        d += 1
        grown = np.zeros_like(frontier)
        for axis in range(occ.ndim):
            lo = [slice(None)] * occ.ndim
            hi = [slice(None)] * occ.ndim
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            grown[tuple(hi)] |= frontier[tuple(lo)]
            grown[tuple(lo)] |= frontier[tuple(hi)]
        frontier = grown & free & (dist < 0)
        dist[frontier] = d
    return dist


def bfs_path_length(occupancy: np.ndarray, start: Sequence[int], goal: Sequence[int]) -> int | None:
    """Length in steps of a shortest 6-connected path from ``start`` to ``goal``, or ``None``.

    >>> occ = np.zeros((3, 3, 1), dtype=bool); occ[1, 0:2, 0] = True   # a wall with a gap at y=2
    >>> bfs_path_length(occ, (0, 0, 0), (2, 0, 0))
    6
    """
    d = int(bfs_distances(occupancy, start)[tuple(goal)])
    return None if d < 0 else d


def bfs_path(occupancy: np.ndarray, start: Sequence[int], goal: Sequence[int]) -> list[Cell] | None:
    """A shortest path ``[start, ..., goal]`` (voxel tuples), or ``None`` if unreachable.

    Ties are broken in :class:`Action` order walking back from the goal, so the path is
    deterministic.
    """
    occ = np.asarray(occupancy, dtype=bool)
    dist = bfs_distances(occ, start)
    goal = _as_cell(goal, "goal", occ.ndim)
    if dist[goal] < 0:
        return None
    path = [goal]
    cell = np.array(goal)
    while dist[tuple(cell)] > 0:
        for delta in _NEIGHBOURS:
            prev = cell - delta
            inside = np.all(prev >= 0) and np.all(prev < occ.shape)
            if inside and dist[tuple(prev)] == dist[tuple(cell)] - 1:
                cell = prev
                break
        path.append(tuple(int(c) for c in cell))
    return path[::-1]  # type: ignore[return-value]


# ------------------------------------------------------------------- command line
class MapSummary(TypedDict):
    """What :func:`map_summary` returns (JSON-ready): shape [voxels], cell size [m], cells."""

    map: str
    shape: list[int]
    cell_size_m: float
    flight_level: int
    start: list[int]
    goal: list[int]
    manhattan_steps: int
    optimal_path_steps: int | None
    static_voxels: int


def map_summary(map_: HeightMap | str | os.PathLike[str] | None = None) -> MapSummary:
    """Size, start, goal and BFS optimal path length of a map (the bundled default if ``None``)."""
    world = World(map_)
    length = bfs_path_length(world.occupancy, world.start, world.goal)
    nx, ny, nz = world.shape
    return {
        "map": world.name,
        "shape": [nx, ny, nz],
        "cell_size_m": world.cell_size_m,
        "flight_level": world.flight_level,
        "start": list(world.start),
        "goal": list(world.goal),
        "manhattan_steps": int(
            sum(abs(a - b) for a, b in zip(world.start, world.goal, strict=True))
        ),
        "optimal_path_steps": length,
        "static_voxels": int(world.occupancy.sum()),
    }


def path_actions(path: Sequence[Sequence[int]]) -> list[int]:
    """The :class:`Action` values that fly ``path`` (consecutive 6-neighbour voxels)."""
    index = {delta: a for a, delta in enumerate(ACTION_DELTAS)}
    actions = []
    for a, b in itertools.pairwise(path):
        delta = tuple(int(q) - int(p) for p, q in zip(a, b, strict=True))
        if delta not in index:
            raise ValueError(f"path: {tuple(a)} -> {tuple(b)} is not one move")
        actions.append(index[delta])
    return actions


def static_optimum_meets(world: World) -> tuple[list[Cell] | None, int | None]:
    """The static optimum (A* on the static map) and the first step at which flying it, one
    move per step from ``t = 0`` through :meth:`World.step`, collides with a moving obstacle
    (``k`` = the step count ``t`` after the colliding move, 1-based), or ``None`` if it never
    does. ``(None, None)`` if the goal is unreachable."""
    from nav.planners import astar

    path = astar(world.occupancy, world.start, world.goal)
    if path is None:
        return None, None
    state = world.initial_state()
    for action in path_actions(path):
        state, events = world.step(state, action)
        if events.collision_dynamic:
            return path, state.t
    return path, None


def _scenario_world(name_or_path: str) -> World:
    """The world of a co-simulation scenario: its ``[world]`` ``map``, ``dynamic``,
    ``crossing_*`` and the movers' speed (:func:`_scenario_mover_rate`) only.

    Read here as data (the TOML file) so that ``nav`` does not import ``cosim``; the schema
    and its validation are :mod:`cosim.scenario`'s."""
    import sys
    from importlib import resources

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib

    bundled = resources.files("cosim.scenarios").joinpath(f"{name_or_path}.toml")
    path = name_or_path if os.path.sep in name_or_path or name_or_path.endswith(".toml") else ""
    try:
        if not path and bundled.is_file():
            text = bundled.read_text("utf-8")
        else:
            with open(name_or_path, encoding="utf-8") as f:
                text = f.read()
        data = tomllib.loads(text)
        table = data.get("world", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"scenario: cannot read {name_or_path!r}: {exc}") from None
    dynamic = table.get("dynamic", "none")
    if dynamic not in ("none", "table7", "crossing"):
        raise ValueError(
            f"scenario: world.dynamic must be 'none', 'table7' or 'crossing'; got {dynamic!r}"
        )
    rate = _scenario_mover_rate(table, data.get("vehicle", {}))
    map_name = table.get("map", "default")
    world = World(
        None if map_name == "default" else map_name,
        tuple(replace(ob, rate=rate) for ob in TABLE7_OBSTACLES) if dynamic == "table7" else (),
    )
    if dynamic == "crossing":
        prefix = "crossing_"
        options = {k.removeprefix(prefix): v for k, v in table.items() if k.startswith(prefix)}
        unknown = sorted(set(options) - set(SCENARIO_CROSSING_FIELDS))
        if unknown:
            raise ValueError(f"scenario: world.{prefix}{unknown[0]}: unknown key")
        try:
            world.set_dynamic(CrossingMovers(**options, rate=rate).draw(world))
        except ValueError as exc:
            raise ValueError(f"scenario: {crossing_field_error(exc)}") from None
    return world


def _scenario_mover_rate(world: dict[str, Any], vehicle: dict[str, Any]) -> Fraction:
    """The movers' rate of a scenario file's ``[world]`` and ``[vehicle]`` tables.

    The rate is ``world.mover_speed_mps`` × ``vehicle.decision_period_s`` /
    ``vehicle.cell_size_m`` (:func:`mover_rate`); the schema's defaults (1 m/s, 1 s, 1 m:
    :mod:`cosim.scenario`, which ``nav`` does not import) give the default
    :class:`DynamicObstacle` rate. A file that sets none of the three gets that rate; one
    that sets some must set all three, so that this reading can never differ from the
    co-simulation's.
    """
    given: dict[str, Any] = {
        "world.mover_speed_mps": world.get("mover_speed_mps"),
        "vehicle.decision_period_s": vehicle.get("decision_period_s"),
        "vehicle.cell_size_m": vehicle.get("cell_size_m"),
    }
    if all(value is None for value in given.values()):
        return DynamicObstacle.rate
    missing = [key for key, value in given.items() if value is None]
    if missing:
        present = next(key for key, value in given.items() if value is not None)
        raise ValueError(
            f"scenario: {present} sets the movers' rate: {missing[0]} must be in the same file "
            "too (python -m nav.world does not read the scenario schema's defaults)"
        )
    try:
        rate = mover_rate(*given.values())  # each value's type is checked there
        return check_rate(rate, "rate")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scenario: world.mover_speed_mps: {exc}") from None


def crossing_field_error(exc: ValueError) -> str:
    """A :class:`CrossingMovers` error (``movers.FIELD: what``) as the scenario field it
    concerns: ``world.crossing_FIELD: what``."""
    field, _, what = str(exc).removeprefix("movers.").partition(": ")
    return f"world.crossing_{field}: {what}"


def plan_text(world: World, path: Sequence[Sequence[int]] | None = None) -> str:
    """The plan at the flight level, north up: ``#`` static obstacle at that level, ``+``
    lower, ``.`` free, ``m`` a moving obstacle at ``t = 0``, ``*`` the path, ``S``/``G``."""
    nx, ny, _ = world.shape
    grid = [["." for _ in range(nx)] for _ in range(ny)]
    for x in range(nx):
        for y in range(ny):
            h = world.heights[x, y]
            grid[y][x] = "#" if h > world.flight_level else "+" if h > 0 else "."
    for cell in path or ():
        grid[cell[1]][cell[0]] = "*"
    for x, y in world._dynamic_at(0):
        grid[y][x] = "m"
    grid[world.start[1]][world.start[0]] = "S"
    grid[world.goal[1]][world.goal[0]] = "G"
    return "\n".join("".join(row) for row in reversed(grid))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m nav.world``: print a map's optimal path length (BFS, 6-connected), or with
    ``--scenario`` whether the static optimum meets a moving obstacle."""
    from memcosim.cli import OneLineParser

    parser = OneLineParser(
        prog="python -m nav.world",
        description="Print a height map's size, start, goal and optimal path length "
        "(breadth-first search on the 6-connected grid of free static voxels).",
    )
    parser.add_argument("--map", default=None, help="bundled map name or file path [default map]")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--scenario",
        default=None,
        help="a co-simulation scenario (bundled name or TOML path): print its map, the static "
        "optimum and whether that path meets a moving obstacle",
    )
    args = parser.parse_args(argv)
    if args.scenario is not None:
        if args.map is not None:
            parser.error("--map and --scenario exclude each other (the scenario names its map)")
        try:
            world = _scenario_world(args.scenario)
        except ValueError as exc:
            parser.error(str(exc))
        path, meets = static_optimum_meets(world)
        print(plan_text(world, path))
        if path is None:
            print("static optimum: none (goal unreachable)")
            return 1
        verdict = "no" if meets is None else f"yes (first at step {meets})"
        print(f"static optimum: {len(path) - 1} steps; meets a moving obstacle: {verdict}")
        return 0
    summary = map_summary(args.map)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    nx, ny, nz = summary["shape"]
    length = summary["optimal_path_steps"]
    print(
        f"map {summary['map']}: {nx} x {ny} x {nz} voxels of {summary['cell_size_m']:g} m, "
        f"start {tuple(summary['start'])}, goal {tuple(summary['goal'])}"
    )
    if length is None:
        print("optimal path length: none (goal unreachable)")
        return 1
    print(
        f"optimal path length: {length} steps (BFS, 6-connected; "
        f"Manhattan distance {summary['manhattan_steps']})"
    )
    return 0


if __name__ == "__main__":
    import sys

    from memcosim.cli import run_cli

    sys.exit(run_cli(main))
