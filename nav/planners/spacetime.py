"""Space-time A*: a shortest-time path around dynamic obstacles whose trajectories are known.

The search state is (cell, t). From (c, t) the agent moves to a 6-neighbour or (with
``allow_wait``) stays put, arriving at time t + 1; every step costs 1, so the cost is the
arrival time. A step is forbidden when

- the cell it enters is blocked statically or by a dynamic obstacle at t + 1 (vertex
  conflict), or
- it swaps places with a dynamic obstacle: the entered cell is occupied at t and the left
  cell is occupied at t + 1 (edge conflict; checked on occupancy alone, so it is conservative
  when two obstacles happen to cross those cells).

The heuristic is the exact static distance to the goal (a breadth-first search that ignores
the dynamic obstacles), which is consistent, so the first arrival popped is the earliest.
Arrival at the goal ends the plan (the UAV has reached its target; what happens to the
goal cell afterwards is not checked).

Dynamic obstacles can be given as

- ``None`` — none (the result is then a plain shortest path);
- a bool array of shape (T, X, Y, Z): frame t is the occupancy at time t;
- an integer array of shape (T, K, 3), or a length-T sequence of (K_t, 3) arrays: the cells
  of the obstacles at time t;
- the same with (x, y) pairs, shape (T, K, 2): plan-view cells of obstacles that fill the
  whole column (every z) — what ``nav.world.World.dynamic_trajectory`` returns;
- a callable ``f(t)`` returning any one-step form (e.g. ``World.dynamic_positions``).

For the array forms time past the last frame holds the last frame (obstacles stay where they
were last known), which makes the search space finite and the search complete. For a callable
pass ``horizon`` if it stops changing after some time, or ``period`` if it repeats (bouncing
obstacles do): either makes the search complete. Otherwise it is bounded by ``max_time``
(default: twice the static distance plus twice the grid's X + Y + Z).

>>> import numpy as np
>>> grid = np.zeros((5, 1, 1), dtype=bool)
>>> # an obstacle sits in cell x = 2 for the first three steps, then leaves
>>> traj = [[(2, 0, 0)], [(2, 0, 0)], [(2, 0, 0)], np.empty((0, 3), int)]
>>> path = spacetime_astar(grid, (0, 0, 0), (4, 0, 0), traj)
>>> [c[0] for c in path]
[0, 1, 1, 2, 3, 4]
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from nav.planners.astar import Cell, _check_endpoints, as_grid, bfs_distances, neighbours

DynamicObstacles = Any  # None | ndarray | sequence of (K, 3) | Callable[[int], ...]


class DynamicOccupancy:
    """Time-indexed dynamic-obstacle cells, normalised from any accepted form.

    ``cells(t)`` is the frozenset of cells occupied at time ``t``; ``horizon`` is the time
    from which nothing changes any more (``None`` if unknown).
    """

    def __init__(self, dynamic: DynamicObstacles, shape: tuple[int, int, int]) -> None:
        self.shape = tuple(shape)
        self._cache: dict[int, frozenset[Cell]] = {}
        self._fn: Callable[[int], Any] | None = None
        self._frames: list[Any] | None = None
        self.horizon: int | None
        if dynamic is None:
            self._frames = [np.empty((0, 3), dtype=np.int64)]
            self.horizon = 0
        elif callable(dynamic):
            self._fn = dynamic
            self.horizon = None
        else:
            if (
                isinstance(dynamic, np.ndarray)
                and dynamic.dtype == bool
                and (dynamic.ndim != 4 or dynamic.shape[1:] != self.shape)
            ):
                raise ValueError(
                    f"dynamic occupancy frames have shape {dynamic.shape}, expected "
                    f"(T, {', '.join(map(str, self.shape))})"
                )
            frames = list(dynamic)
            if not frames:
                raise ValueError("dynamic obstacle trajectory has no time steps")
            self._frames = frames
            self.horizon = len(frames) - 1

    def cells(self, t: int) -> frozenset[Cell]:
        """Cells occupied by dynamic obstacles at time ``t`` (t < 0 is treated as 0)."""
        t = max(int(t), 0)
        if self._frames is not None:
            t = min(t, len(self._frames) - 1)
        hit = self._cache.get(t)
        if hit is None:
            raw = self._fn(t) if self._fn is not None else self._frames[t]  # type: ignore[index]
            hit = self._cache[t] = self._normalise(raw, t)
        return hit

    def _normalise(self, raw: Any, t: int) -> frozenset[Cell]:
        arr = np.asarray(raw)
        if arr.dtype == bool:
            if arr.shape != self.shape:
                raise ValueError(
                    f"dynamic occupancy at t={t} has shape {arr.shape}, expected {self.shape}"
                )
            return frozenset((int(x), int(y), int(z)) for x, y, z in np.argwhere(arr))
        if arr.size == 0:
            return frozenset()
        if arr.ndim == 1 and arr.size in (2, 3):
            arr = arr.reshape(1, -1)
        if arr.ndim != 2 or arr.shape[1] not in (2, 3) or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(
                f"dynamic obstacle cells at t={t} must be an integer (K, 3) or (K, 2) array or a "
                f"bool grid, got {arr.dtype} array of shape {arr.shape}"
            )
        inside = np.all((arr >= 0) & (arr < np.asarray(self.shape[: arr.shape[1]])), axis=1)
        if arr.shape[1] == 2:  # plan-view columns: every z
            return frozenset(
                (int(x), int(y), z) for x, y in arr[inside] for z in range(self.shape[2])
            )
        return frozenset((int(x), int(y), int(z)) for x, y, z in arr[inside])


def spacetime_astar(
    occupancy: np.ndarray,
    start: Sequence[int],
    goal: Sequence[int],
    dynamic: DynamicObstacles = None,
    *,
    t0: int = 0,
    allow_wait: bool = True,
    horizon: int | None = None,
    period: int | None = None,
    max_time: int | None = None,
) -> list[Cell] | None:
    """Earliest-arrival path from ``start`` at time ``t0`` to ``goal`` (see module doc).

    Returns ``path`` with ``path[k]`` the cell occupied at time ``t0 + k`` (a repeated cell is
    a wait), or ``None`` if no collision-free path exists (within ``max_time`` steps, when
    that bound applies). Raises ``ValueError`` for an endpoint outside the grid or blocked,
    or a start cell occupied by a dynamic obstacle at ``t0``.

    ``horizon``: the dynamic obstacles do not change from this time on (known for the array
    forms). ``period``: they repeat with this period from ``t0`` on, ``cells(t + period) ==
    cells(t)``. Either lets the search identify states that differ only in time.
    """
    if period is not None and period < 1:
        raise ValueError(f"period must be >= 1, got {period}")
    grid = as_grid(occupancy)
    s, g = _check_endpoints(grid, start, goal)
    dyn = (
        dynamic if isinstance(dynamic, DynamicOccupancy) else DynamicOccupancy(dynamic, grid.shape)
    )
    if s in dyn.cells(t0):
        raise ValueError(f"start {s} is occupied by a dynamic obstacle at t0 = {t0}")
    dist = bfs_distances(grid, g)
    if dist[s] < 0:
        return None
    settle = horizon if horizon is not None else dyn.horizon
    if max_time is None and settle is None and period is None:
        max_time = 2 * int(dist[s]) + 2 * sum(grid.shape)
    shape = grid.shape

    def key(cell: Cell, t: int) -> tuple[Cell, int]:
        # states differing only in time are equivalent once the obstacles stop changing, or
        # a whole number of periods apart
        if settle is not None:
            return (cell, min(t, max(settle, t0)))
        if period is not None:
            return (cell, (t - t0) % period)
        return (cell, t)

    start_key = key(s, t0)
    parent: dict[tuple[Cell, int], tuple[Cell, int]] = {}
    best: dict[tuple[Cell, int], int] = {start_key: 0}
    counter = 0
    heap: list[tuple[int, int, int, Cell, int]] = [(int(dist[s]), 0, counter, s, t0)]
    closed: set[tuple[Cell, int]] = set()
    while heap:
        _, neg_k, _, cell, t = heapq.heappop(heap)
        k_state = key(cell, t)
        if k_state in closed:
            continue
        if cell == g:
            return _unwind(parent, (cell, t))
        closed.add(k_state)
        steps = -neg_k
        if max_time is not None and steps >= max_time:
            continue
        now, nxt = dyn.cells(t), dyn.cells(t + 1)
        options = list(neighbours(cell, shape))
        if allow_wait:
            options.append(cell)
        for nb in options:
            if grid[nb] or nb in nxt:
                continue
            if nb != cell and nb in now and cell in nxt:
                continue  # would swap places with an obstacle
            nk = key(nb, t + 1)
            if nk in closed or steps + 1 >= best.get(nk, 1 << 60):
                continue
            best[nk] = steps + 1
            parent[(nb, t + 1)] = (cell, t)
            counter += 1
            heapq.heappush(heap, (steps + 1 + int(dist[nb]), -(steps + 1), counter, nb, t + 1))
    return None


def _unwind(parent: dict, node: tuple[Cell, int]) -> list[Cell]:
    path = [node[0]]
    while node in parent:
        node = parent[node]
        path.append(node[0])
    path.reverse()
    return path


def first_collision(
    path: Sequence[Sequence[int]], dynamic: DynamicObstacles, shape: Sequence[int], *, t0: int = 0
) -> tuple[int, Cell] | None:
    """The first time index ``k`` and cell where ``path`` (``path[k]`` at time ``t0 + k``) meets
    a dynamic obstacle — same cell at the same time, or a swap — or ``None`` if it never does.
    """
    dyn = (
        dynamic
        if isinstance(dynamic, DynamicOccupancy)
        else DynamicOccupancy(dynamic, (int(shape[0]), int(shape[1]), int(shape[2])))
    )
    cells: list[Cell] = [(int(x), int(y), int(z)) for x, y, z in path]
    for k, c in enumerate(cells):
        if c in dyn.cells(t0 + k):
            return k, c
        if (
            k > 0
            and c != cells[k - 1]
            and c in dyn.cells(t0 + k - 1)
            and cells[k - 1] in dyn.cells(t0 + k)
        ):
            return k, c
    return None
