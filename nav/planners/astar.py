"""A* on the 6-connected 3-D occupancy grid: the optimal-path-length reference.

The grid is a numpy bool array of shape (X, Y, Z), True = blocked. A path is a list of integer
cells ``(x, y, z)`` from start to goal, consecutive cells differing by ±1 along exactly one
axis; every move costs 1, so the path length is ``len(path) - 1`` moves. The Manhattan
distance is a consistent heuristic for this move set, so A* returns a shortest path.

>>> import numpy as np
>>> grid = np.zeros((3, 3, 1), dtype=bool)
>>> grid[1, 0:2, 0] = True  # a wall with a gap at y = 2
>>> path = astar(grid, (0, 0, 0), (2, 0, 0))
>>> path_length(path), path[0], path[-1]
(6, (0, 0, 0), (2, 0, 0))
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from collections.abc import Iterable, Sequence

import numpy as np

Cell = tuple[int, int, int]

#: The six unit moves of the 6-connected grid.
MOVES_6: tuple[Cell, ...] = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def as_grid(occupancy: np.ndarray) -> np.ndarray:
    """Validate an occupancy grid: 3-D, bool (or 0/1), at least one cell."""
    grid = np.asarray(occupancy)
    if grid.ndim != 3 or grid.size == 0:
        raise ValueError(f"occupancy must be a non-empty 3-D array, got shape {grid.shape}")
    if grid.dtype != bool:
        if not np.isin(grid, (0, 1)).all():
            raise ValueError("occupancy must hold booleans (True = blocked) or 0/1")
        grid = grid.astype(bool)
    return grid


def as_cell(cell: Sequence[int], shape: tuple[int, ...], name: str = "cell") -> Cell:
    """Validate ``cell`` as an in-bounds integer triple."""
    try:
        values = [int(v) for v in cell]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be three integers, got {cell!r}") from None
    if len(values) != 3 or any(float(v) != float(c) for v, c in zip(values, cell, strict=False)):
        raise ValueError(f"{name} must be three integers, got {cell!r}")
    if not all(0 <= v < n for v, n in zip(values, shape, strict=True)):
        raise ValueError(f"{name} {tuple(values)} is outside the grid of shape {tuple(shape)}")
    return (values[0], values[1], values[2])


def neighbours(cell: Cell, shape: tuple[int, ...]) -> Iterable[Cell]:
    """In-bounds 6-neighbours of ``cell`` (blocked or not)."""
    x, y, z = cell
    for dx, dy, dz in MOVES_6:
        nx, ny, nz = x + dx, y + dy, z + dz
        if 0 <= nx < shape[0] and 0 <= ny < shape[1] and 0 <= nz < shape[2]:
            yield (nx, ny, nz)


def manhattan(a: Sequence[int], b: Sequence[int]) -> int:
    """|Δx| + |Δy| + |Δz|."""
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) + abs(a[2] - b[2])


def path_length(path: Sequence[Cell] | None) -> int | None:
    """Number of moves in ``path`` (``None`` for no path)."""
    return None if path is None else len(path) - 1


def _check_endpoints(
    grid: np.ndarray, start: Sequence[int], goal: Sequence[int]
) -> tuple[Cell, Cell]:
    s = as_cell(start, grid.shape, "start")
    g = as_cell(goal, grid.shape, "goal")
    if grid[s]:
        raise ValueError(f"start {s} is inside an obstacle")
    if grid[g]:
        raise ValueError(f"goal {g} is inside an obstacle")
    return s, g


def astar(occupancy: np.ndarray, start: Sequence[int], goal: Sequence[int]) -> list[Cell] | None:
    """A shortest 6-connected path from ``start`` to ``goal`` avoiding blocked cells.

    Returns the list of cells (start and goal included), or ``None`` when the goal cannot be
    reached. Raises ``ValueError`` if an endpoint is outside the grid or blocked. Among
    equally short paths the one returned is deterministic (ties broken by larger g, then by
    insertion order).
    """
    grid = as_grid(occupancy)
    s, g = _check_endpoints(grid, start, goal)
    shape = grid.shape
    g_cost: dict[Cell, int] = {s: 0}
    parent: dict[Cell, Cell] = {}
    counter = 0
    heap: list[tuple[int, int, int, Cell]] = [(manhattan(s, g), 0, counter, s)]
    closed: set[Cell] = set()
    while heap:
        _, neg_g, _, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == g:
            return _reconstruct(parent, cell)
        closed.add(cell)
        cost = -neg_g + 1
        for nb in neighbours(cell, shape):
            if grid[nb] or nb in closed:
                continue
            if cost < g_cost.get(nb, 1 << 60):
                g_cost[nb] = cost
                parent[nb] = cell
                counter += 1
                heapq.heappush(heap, (cost + manhattan(nb, g), -cost, counter, nb))
    return None


def _reconstruct(parent: dict, node: object) -> list:
    path = [node]
    while node in parent:
        node = parent[node]
        path.append(node)
    path.reverse()
    return path


def bfs_distances(occupancy: np.ndarray, source: Sequence[int]) -> np.ndarray:
    """Moves from ``source`` to every cell by breadth-first search (−1: unreachable/blocked).

    Useful as an exact distance-to-goal field (pass the goal as ``source``).
    """
    grid = as_grid(occupancy)
    src = as_cell(source, grid.shape, "source")
    if grid[src]:
        raise ValueError(f"source {src} is inside an obstacle")
    dist = np.full(grid.shape, -1, dtype=np.int64)
    dist[src] = 0
    queue = deque([src])
    while queue:
        cell = queue.popleft()
        d = dist[cell] + 1
        for nb in neighbours(cell, grid.shape):
            if not grid[nb] and dist[nb] < 0:
                dist[nb] = d
                queue.append(nb)
    return dist


def is_valid_path(
    occupancy: np.ndarray,
    path: Sequence[Sequence[int]],
    start: Sequence[int] | None = None,
    goal: Sequence[int] | None = None,
) -> bool:
    """True if ``path`` is 6-connected, in bounds, free of obstacles, and (when given) runs
    from ``start`` to ``goal``."""
    grid = as_grid(occupancy)
    if not path:
        return False
    cells = [tuple(int(v) for v in c) for c in path]
    if start is not None and cells[0] != tuple(start):
        return False
    if goal is not None and cells[-1] != tuple(goal):
        return False
    for c in cells:
        if len(c) != 3 or not all(0 <= v < n for v, n in zip(c, grid.shape, strict=True)):
            return False
        if grid[c]:
            return False
    return all(manhattan(a, b) == 1 for a, b in itertools.pairwise(cells))
