"""Exposure-aware UGV routing (Sec. III-B): A* for argmin T + beta E on the 8-connected grid.

Cost model (PARAMETERS.md, "UGV"). Leaving cell ``x_j`` along a step of length
``L_j in {delta, sqrt(2) delta}`` takes ``dt_j = L_j / (v_max v(x_j))`` and costs
``dt_j (1 + beta lambda_risk(x_j))``, so the per-metre cost of a cell is
``c(x) = (1 + beta lambda_risk(x)) / (v_max v(x))`` and a route's cost is ``T + beta E``.
Cells with ``v = 0`` (building, water) are impassable: never entered nor left. A diagonal step
is allowed only when both cells it passes between are passable (no squeezing between corners).

Search. :func:`astar` is exact for any admissible heuristic; the two shipped ones are

* octile distance times the cheapest per-metre cost on the grid (cold query, no precompute);
* :class:`CostToGo`: the exact cost-to-go to the goal on a *cost floor*, a per-cell lower
  bound of every cost the belief can reach (:meth:`ExposureBelief.lambda_risk_floor`: no
  threat, sigma fully reduced, log-mean at the low end of what an observation can move it to),
  built once per goal by a backward Dijkstra. Threats only raise costs and observations cannot
  push a cell below its floor, so the heuristic stays admissible and consistent for the whole
  mission; it is tightest where UAVs have already observed, which is where the corridor is. If
  a cost ever falls below the floor, the heuristic is scaled down until it is a floor again, so
  optimality never rests on the floor's assumption.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numba
import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike, NDArray

from planners.errors import ValidationError

__all__ = [
    "CostToGo",
    "NoPath",
    "Route",
    "UgvParams",
    "UgvPlanner",
    "astar",
    "blocked_cost",
    "cost_per_metre",
    "grid_graph",
    "polyline_cost",
    "route_waypoint_indices",
    "route_waypoints",
]

SQRT2 = math.sqrt(2.0)
# 8-neighbourhood: (drow, dcol); the first four are the orthogonal moves
_DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
_DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)


@dataclass(frozen=True)
class UgvParams:
    """UGV routing parameters.

    v_max_m_s : v_max, top speed on road [m/s]; the speed in a cell is v_max * v_l.
    beta_s : beta, time-equivalent cost of one unit of exposure [s].
    committed_prefix_m : length of the route ahead that is kept when replanning [m].
    waypoint_cost_tolerance : largest relative cost increase allowed when a cell path is
        simplified into autopilot waypoints (0.01 = 1%).
    """

    v_max_m_s: float = 10.0
    beta_s: float = 1500.0
    committed_prefix_m: float = 200.0
    waypoint_cost_tolerance: float = 0.01

    def __post_init__(self) -> None:
        for name, lo in (
            ("v_max_m_s", 0.0),
            ("beta_s", 0.0),
            ("committed_prefix_m", 0.0),
            ("waypoint_cost_tolerance", 0.0),
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValidationError(f"ugv.{name} must be a finite number, got {v!r}")
            if v < lo or (name == "v_max_m_s" and v == 0.0):
                raise ValidationError(f"ugv.{name} must be > {lo}, got {v}")


@dataclass(frozen=True, eq=False)
class Route:
    """A UGV route on the grid.

    cells : ``(K + 1, 2)`` array of ``[row, col]``, start first, goal last.
    time_s : T, traversal time [s]. exposure : E under the lambda it was planned on.
    cost : T + beta E [s]. expanded : cells the search expanded (statistics).
    """

    cells: NDArray[np.intp]
    time_s: float
    exposure: float
    cost: float
    expanded: int = 0

    @property
    def start(self) -> tuple[int, int]:
        return (int(self.cells[0, 0]), int(self.cells[0, 1]))

    @property
    def goal(self) -> tuple[int, int]:
        return (int(self.cells[-1, 0]), int(self.cells[-1, 1]))

    def step_lengths_m(self, cell_size_m: float) -> NDArray[np.float64]:
        d = np.abs(np.diff(self.cells, axis=0)).sum(axis=1)
        return np.where(d == 2, SQRT2, 1.0) * cell_size_m

    def length_m(self, cell_size_m: float) -> float:
        return float(self.step_lengths_m(cell_size_m).sum())


@dataclass(frozen=True)
class NoPath:
    """No route exists; ``reason`` says why (start impassable, goal enclosed, ...)."""

    reason: str
    expanded: int = 0


def cost_per_metre(
    speed_fraction: NDArray[np.float64],
    lambda_risk: NDArray[np.float64],
    params: UgvParams,
) -> NDArray[np.float64]:
    """c(x) = (1 + beta lambda_risk(x)) / (v_max v(x)) [s/m]; +inf where v(x) = 0."""
    v = np.asarray(speed_fraction, dtype=np.float64)
    lam = np.asarray(lambda_risk, dtype=np.float64)
    if v.shape != lam.shape:
        raise ValidationError(f"speed field {v.shape} and lambda_risk {lam.shape} differ in shape")
    out = np.empty(v.shape)
    _cost_kernel(
        np.ascontiguousarray(v).ravel(), np.ascontiguousarray(lam).ravel(), float(params.beta_s),
        float(params.v_max_m_s), out.ravel(),
    )  # fmt: skip
    return out


@numba.njit(cache=True, nogil=True)
def _cost_kernel(
    v: NDArray[np.float64],
    lam: NDArray[np.float64],
    beta: float,
    v_max: float,
    out: NDArray[np.float64],
) -> None:
    """``np.where(v > 0, (1 + beta lam) / (v_max v), inf)``, the same floats, one pass (numpy
    made five temporaries of the grid's size: ~60 ms on 3.2 M cells)."""
    for i in range(v.size):
        out[i] = (1.0 + beta * lam[i]) / (v_max * v[i]) if v[i] > 0.0 else np.inf


# ---- compiled kernels -------------------------------------------------------------------


# A 4-ary min-heap of (key, cell) pairs stored interleaved in one float64 array (the cell
# index is exact in float64): one cache line holds a node's children. Stale entries are
# skipped by the callers (lazy deletion).


@numba.njit(cache=True, nogil=True)
def _heap_push(hp: NDArray[np.float64], n: int, key: float, val: int) -> int:
    i = n
    while i > 0:
        p = (i - 1) >> 2
        if hp[2 * p] <= key:
            break
        hp[2 * i] = hp[2 * p]
        hp[2 * i + 1] = hp[2 * p + 1]
        i = p
    hp[2 * i] = key
    hp[2 * i + 1] = val
    return n + 1


@numba.njit(cache=True, nogil=True)
def _heap_pop(hp: NDArray[np.float64], n: int) -> int:
    """Remove the root; the caller has read hp[0] (key) and hp[1] (cell) first."""
    n -= 1
    key = hp[2 * n]
    val = hp[2 * n + 1]
    i = 0
    while True:
        c = 4 * i + 1
        if c >= n:
            break
        best = c
        bk = hp[2 * c]
        for j in range(c + 1, min(c + 4, n)):
            if hp[2 * j] < bk:
                bk = hp[2 * j]
                best = j
        if bk >= key:
            break
        hp[2 * i] = bk
        hp[2 * i + 1] = hp[2 * best + 1]
        i = best
    if n > 0:
        hp[2 * i] = key
        hp[2 * i + 1] = val
    return n


@numba.njit(cache=True, nogil=True)
def _grow(hp: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if 2 * n + 2 <= hp.size:
        return hp
    bigger = np.empty(hp.size * 2, dtype=np.float64)
    bigger[: 2 * n] = hp[: 2 * n]
    return bigger


def _pad(cost: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cost grid with a one-cell border of +inf, flattened (kernels then skip bounds checks)."""
    rows, cols = cost.shape
    padded = np.full((rows + 2, cols + 2), np.inf)
    padded[1:-1, 1:-1] = cost
    return padded.ravel()


def _offsets(cols: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Flat neighbour offsets in a padded grid of ``cols + 2`` columns, and for each diagonal
    the offsets of the two orthogonal cells it passes between."""
    w = cols + 2
    off = _DR * w + _DC
    side_a = _DR * w  # the cell reached by the row part of the move
    side_b = _DC.copy()  # the cell reached by the column part
    return off, side_a, side_b


@numba.njit(cache=True, nogil=True)
def _astar_kernel(
    pcost: NDArray[np.float64],  # padded flat per-metre cost, inf = impassable
    w: int,  # padded row width
    cell: float,
    start: int,
    goal: int,  # padded flat indices
    h_arr: NDArray[np.float64],  # padded flat heuristic, or size 0 for octile
    h_scale: float,  # factor on h_arr, or the per-metre floor of the octile heuristic
    off: NDArray[np.int64],
    side_a: NDArray[np.int64],
    side_b: NDArray[np.int64],
) -> tuple[NDArray[np.int64], float, int]:
    n = pcost.size
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    hp = np.empty(16 * n, dtype=np.float64)  # room for 8n entries: one push per relaxation
    use_arr = h_arr.size > 0
    gr = goal // w
    gc = goal % w
    diag = SQRT2 * cell
    g[start] = 0.0
    size = _heap_push(hp, 0, 0.0, start)
    expanded = 0
    while size > 0:
        u = int(hp[1])
        size = _heap_pop(hp, size)
        if closed[u]:
            continue
        closed[u] = True
        expanded += 1
        if u == goal:
            break
        cu = pcost[u]
        gu = g[u]
        for k in range(8):
            v = u + off[k]
            if closed[v] or pcost[v] == np.inf:
                continue
            if k >= 4:
                if pcost[u + side_a[k]] == np.inf or pcost[u + side_b[k]] == np.inf:
                    continue
                nd = gu + diag * cu
            else:
                nd = gu + cell * cu
            if nd < g[v]:
                g[v] = nd
                parent[v] = u
                if use_arr:
                    h = h_scale * h_arr[v]
                else:
                    ar = abs(v // w - gr)
                    ac = abs(v % w - gc)
                    h = h_scale * cell * (max(ar, ac) + (SQRT2 - 1.0) * min(ar, ac))
                hp = _grow(hp, size)
                size = _heap_push(hp, size, nd + h, v)
    if not closed[goal]:
        return np.empty(0, dtype=np.int64), np.inf, expanded
    length = 1
    v = goal
    while v != start:
        v = parent[v]
        length += 1
    path = np.empty(length, dtype=np.int64)
    v = goal
    for i in range(length - 1, -1, -1):
        path[i] = v
        v = parent[v]
    return path, g[goal], expanded


@numba.njit(cache=True, nogil=True)
def _relax_backward(
    pfloor: NDArray[np.float64],
    h: NDArray[np.float64],
    hp: NDArray[np.float64],
    size: int,
    cell: float,
    off: NDArray[np.int64],
    side_a: NDArray[np.int64],
    side_b: NDArray[np.int64],
) -> int:
    """Backward Dijkstra from the queued cells: lower h(u) through edges u -> v, which cost
    L * floor[u]. Entries whose key is above the current h are stale and skipped. Returns the
    number of cells settled."""
    diag = SQRT2 * cell
    settled = 0
    while size > 0:
        key = hp[0]
        v = int(hp[1])
        size = _heap_pop(hp, size)
        if key > h[v]:
            continue
        settled += 1
        hv_ = h[v]
        for k in range(8):
            u = v - off[k]  # u -> v is move k
            fu = pfloor[u]
            if fu == np.inf:
                continue
            if k >= 4:
                if pfloor[u + side_a[k]] == np.inf or pfloor[u + side_b[k]] == np.inf:
                    continue
                nd = hv_ + diag * fu
            else:
                nd = hv_ + cell * fu
            if nd < h[u]:
                h[u] = nd
                hp = _grow(hp, size)
                size = _heap_push(hp, size, nd, u)
    return settled


@numba.njit(cache=True, nogil=True)
def _cost_to_go_kernel(
    pfloor: NDArray[np.float64],
    cell: float,
    goal: int,
    off: NDArray[np.int64],
    side_a: NDArray[np.int64],
    side_b: NDArray[np.int64],
) -> NDArray[np.float64]:
    """Exact cost-to-go to ``goal`` (padded flat index) from every cell."""
    h = np.full(pfloor.size, np.inf)
    hp = np.empty(16 * pfloor.size, dtype=np.float64)
    h[goal] = 0.0
    size = _heap_push(hp, 0, 0.0, goal)
    _relax_backward(pfloor, h, hp, size, cell, off, side_a, side_b)
    return h


# ---- public search API --------------------------------------------------------------------


def _check_cell(name: str, cell: tuple[int, int], shape: tuple[int, ...]) -> tuple[int, int]:
    r, c = int(cell[0]), int(cell[1])
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise ValidationError(f"{name} cell {(r, c)} is outside the grid {shape}")
    return r, c


def _check_cost(cost: NDArray[np.float64]) -> NDArray[np.float64]:
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValidationError(f"cost grid must be 2-D, got shape {cost.shape}")
    if np.isnan(cost).any() or (cost <= 0).any():
        raise ValidationError("per-metre costs must be > 0 (inf marks impassable), no NaN")
    return cost


@numba.njit(cache=True, nogil=True)
def _min_ratio_kernel(cost: NDArray[np.float64], floor: NDArray[np.float64]) -> float:
    """min(cost / floor) over cells passable on the floor; inf if a floor-impassable cell is
    passable in ``cost``."""
    rho = np.inf
    for i in range(cost.size):
        f = floor[i]
        if f == np.inf:
            if cost[i] != np.inf:
                return np.inf
            continue
        r = cost[i] / f
        if r < rho:
            rho = r
    return rho


class CostToGo:
    """Exact cost-to-go to one goal on a per-metre cost floor: an admissible, consistent A*
    heuristic for every cost grid at or above the floor.

    Costs below the floor (an observation beyond what the floor assumed) do not break
    optimality: :meth:`admit` scales the heuristic by ``rho = min(cost / floor) < 1``, which is
    again a floor of the new costs (``rho * h`` is the exact cost-to-go on ``rho * floor``).
    """

    def __init__(self, floor: NDArray[np.float64], goal: tuple[int, int], cell_size_m: float):
        floor = _check_cost(floor)
        self.shape = floor.shape
        self.goal = _check_cell("goal", goal, floor.shape)
        self.cell_size_m = float(cell_size_m)
        self._w = floor.shape[1] + 2
        self._floor = floor.copy()
        self._h = _cost_to_go_kernel(
            _pad(floor),
            self.cell_size_m,
            (self.goal[0] + 1) * self._w + self.goal[1] + 1,
            *_offsets(floor.shape[1]),
        )
        self.scale = 1.0

    @property
    def floor(self) -> NDArray[np.float64]:
        """The per-metre cost floor the heuristic is exact on (already scaled)."""
        return self.scale * self._floor

    @property
    def h(self) -> NDArray[np.float64]:
        """Heuristic cost-to-go per cell [s] (+inf where the goal cannot be reached)."""
        return self.scale * self._h.reshape(self.shape[0] + 2, self._w)[1:-1, 1:-1]

    def admit(self, cost: NDArray[np.float64]) -> float:
        """Make the heuristic admissible for ``cost``: scale it down if some cell's cost fell
        below the floor. Returns the factor applied (1.0 when nothing fell below)."""
        if cost.shape != self.shape:
            raise ValidationError(f"cost grid {cost.shape} != heuristic grid {self.shape}")
        rho = _min_ratio_kernel(
            np.ascontiguousarray(cost, dtype=np.float64).ravel(), self._floor.ravel()
        )
        if not np.isfinite(rho):
            raise ValidationError("cells impassable on the heuristic's floor are passable now")
        rho = min(rho / self.scale, 1.0)
        self.scale *= rho
        return rho


def blocked_cost(
    cost: NDArray[np.float64], blocked: NDArray[np.bool_], *, keep: tuple[int, int] | None = None
) -> NDArray[np.float64]:
    """A copy of ``cost`` with the ``blocked`` cells impassable (+inf), except ``keep``."""
    mask = np.asarray(blocked, dtype=bool)
    if mask.shape != cost.shape:
        raise ValidationError(f"blocked mask {mask.shape} and cost grid {cost.shape} differ")
    out = np.array(cost, dtype=np.float64, copy=True)
    if keep is not None:
        r, c = _check_cell("start", keep, cost.shape)
        was = out[r, c]
        out[mask] = np.inf
        out[r, c] = was
    else:
        out[mask] = np.inf
    return out


def astar(
    cost: NDArray[np.float64],
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    cell_size_m: float,
    heuristic: CostToGo | None = None,
) -> tuple[NDArray[np.intp], float, int] | NoPath:
    """Optimal 8-connected path from ``start`` to ``goal`` on a per-metre cost grid.

    Returns ``(cells (K+1, 2), cost, expanded)`` or :class:`NoPath`. Without ``heuristic`` the
    octile distance times the cheapest finite cost is used. A ``heuristic`` must be admissible
    for ``cost`` (see :meth:`CostToGo.admit`) to keep the result optimal.
    """
    cost = _check_cost(cost)
    sr, sc = _check_cell("start", start, cost.shape)
    gr, gc = _check_cell("goal", goal, cost.shape)
    if not np.isfinite(cost[sr, sc]):
        return NoPath(f"start cell {(sr, sc)} is impassable")
    if not np.isfinite(cost[gr, gc]):
        return NoPath(f"goal cell {(gr, gc)} is impassable")
    w = cost.shape[1] + 2
    pstart, pgoal = (sr + 1) * w + sc + 1, (gr + 1) * w + gc + 1
    if heuristic is not None:
        if heuristic.goal != (gr, gc) or heuristic.shape != cost.shape:
            raise ValidationError("heuristic was computed for another goal or grid")
        h_arr, h_scale = heuristic._h, heuristic.scale
        if not np.isfinite(h_arr[pstart]):
            return NoPath(f"goal {(gr, gc)} is not reachable from start {(sr, sc)}")
    else:
        finite = cost[np.isfinite(cost)]
        h_arr, h_scale = np.empty(0, dtype=np.float64), float(finite.min())
    path, total, expanded = _astar_kernel(
        _pad(cost), w, float(cell_size_m), pstart, pgoal, h_arr, h_scale, *_offsets(cost.shape[1])
    )
    if path.size == 0:
        return NoPath(f"goal {(gr, gc)} is not reachable from start {(sr, sc)}", int(expanded))
    pr, pc = np.divmod(path, w)
    cells = np.stack([pr - 1, pc - 1], axis=1).astype(np.intp)
    return cells, float(total), int(expanded)


def grid_graph(cost: NDArray[np.float64], cell_size_m: float) -> scipy.sparse.csr_matrix:
    """The same directed graph :func:`astar` searches, as a sparse matrix (node = r*cols + c).

    For comparisons with :func:`scipy.sparse.csgraph.dijkstra` and for tests.
    """
    cost = np.asarray(cost, dtype=np.float64)
    rows, cols = cost.shape
    ok = np.isfinite(cost)
    rr, cc = np.nonzero(ok)
    src_all, dst_all, w_all = [], [], []
    for k in range(8):
        dr, dc = int(_DR[k]), int(_DC[k])
        vr, vc = rr + dr, cc + dc
        inside = (vr >= 0) & (vr < rows) & (vc >= 0) & (vc < cols)
        ur, uc, vr, vc = rr[inside], cc[inside], vr[inside], vc[inside]
        keep = ok[vr, vc]
        if k >= 4:
            keep &= ok[ur, vc] & ok[vr, uc]
        ur, uc, vr, vc = ur[keep], uc[keep], vr[keep], vc[keep]
        length = (SQRT2 if k >= 4 else 1.0) * cell_size_m
        src_all.append(ur * cols + uc)
        dst_all.append(vr * cols + vc)
        w_all.append(length * cost[ur, uc])
    n = rows * cols
    return scipy.sparse.csr_matrix(
        (np.concatenate(w_all), (np.concatenate(src_all), np.concatenate(dst_all))), shape=(n, n)
    )


# ---- waypoints ------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _segment_cost(cost: NDArray[np.float64], r0: float, c0: float, r1: float, c1: float) -> float:
    """Line integral of ``cost`` along the segment between two cell centres (cell units).

    Returns +inf if the segment enters an impassable cell, or passes exactly through a grid
    corner next to an impassable cell (the corner-cutting rule of the search).
    """
    rows, cols = cost.shape
    dr = r1 - r0
    dc = c1 - c0
    length = math.sqrt(dr * dr + dc * dc)
    r = round(r0)
    c = round(c0)
    er = round(r1)
    ec = round(c1)
    if length == 0.0:
        return 0.0
    sr = 1 if dr > 0 else (-1 if dr < 0 else 0)
    sc = 1 if dc > 0 else (-1 if dc < 0 else 0)
    # parameter t in [0, 1] at which the segment crosses the next row / col boundary
    t_dr = abs(1.0 / dr) if dr != 0 else np.inf
    t_dc = abs(1.0 / dc) if dc != 0 else np.inf
    t_r = 0.5 * t_dr  # starting at a cell centre, the first boundary is half a cell away
    t_c = 0.5 * t_dc
    t = 0.0
    total = 0.0
    eps = 1e-12
    while True:
        cu = cost[r, c]
        if not np.isfinite(cu):
            return np.inf
        if r == er and c == ec:
            total += (1.0 - t) * length * cu
            break
        if abs(t_r - t_c) <= eps:  # through a corner: both side cells must be passable
            if not (np.isfinite(cost[r + sr, c]) and np.isfinite(cost[r, c + sc])):
                return np.inf
            total += (t_r - t) * length * cu
            t = t_r
            r += sr
            c += sc
            t_r += t_dr
            t_c += t_dc
        elif t_r < t_c:
            total += (t_r - t) * length * cu
            t = t_r
            r += sr
            t_r += t_dr
        else:
            total += (t_c - t) * length * cu
            t = t_c
            c += sc
            t_c += t_dc
        if r < 0 or r >= rows or c < 0 or c >= cols:
            return np.inf
    return float(total)


@numba.njit(cache=True, nogil=True)
def _simplify_kernel(
    cost: NDArray[np.float64], cells: NDArray[np.int64], tol: float, lookahead: int
) -> NDArray[np.int64]:
    n = cells.shape[0]
    # cumulative line cost of the cell path through the centres
    cum = np.zeros(n)
    for i in range(1, n):
        cum[i] = cum[i - 1] + _segment_cost(
            cost, cells[i - 1, 0], cells[i - 1, 1], cells[i, 0], cells[i, 1]
        )
    keep = np.empty(n, dtype=np.int64)
    m = 0
    keep[m] = 0
    m += 1
    i = 0
    while i < n - 1:
        best = i + 1
        misses = 0
        j = i + 2
        while j < n and misses < lookahead:
            seg = _segment_cost(cost, cells[i, 0], cells[i, 1], cells[j, 0], cells[j, 1])
            if seg <= (1.0 + tol) * (cum[j] - cum[i]):
                best = j
                misses = 0
            else:
                misses += 1
            j += 1
        keep[m] = best
        m += 1
        i = best
    return keep[:m]


def polyline_cost(cost: NDArray[np.float64], points_rc: ArrayLike, cell_size_m: float) -> float:
    """Line integral of a per-metre cost grid along a polyline of cell-centre points [s].

    +inf if the polyline touches an impassable cell.
    """
    pts = np.asarray(points_rc, dtype=np.float64)
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    total = 0.0
    for a, b in itertools.pairwise(pts):
        total += _segment_cost(cost, a[0], a[1], b[0], b[1])
    return float(total * cell_size_m)


def route_waypoint_indices(
    cells: NDArray[np.intp],
    cost: NDArray[np.float64],
    *,
    tolerance: float = 0.01,
    lookahead: int = 40,
) -> NDArray[np.intp]:
    """Indices into ``cells`` of the waypoints :func:`route_waypoints` picks."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    if cells.ndim != 2 or cells.shape[1] != 2 or cells.shape[0] == 0:
        raise ValidationError(f"cells must be a non-empty (K, 2) array, got {cells.shape}")
    if cells.shape[0] == 1:
        return np.zeros(1, dtype=np.intp)
    idx = _simplify_kernel(
        np.ascontiguousarray(cost, dtype=np.float64), cells, float(tolerance), int(lookahead)
    )
    return idx.astype(np.intp)


def route_waypoints(
    cells: NDArray[np.intp],
    cost: NDArray[np.float64],
    *,
    tolerance: float = 0.01,
    lookahead: int = 40,
) -> NDArray[np.intp]:
    """Simplify a cell path into few waypoints (a subset of its cells, ends kept).

    Each straight leg between consecutive waypoints crosses only passable cells and costs at
    most ``(1 + tolerance)`` times the part of the cell path it replaces (both measured as the
    line integral of ``cost`` through cell centres), so the waypoint route costs at most
    ``1 + tolerance`` times the cell route.
    """
    idx = route_waypoint_indices(cells, cost, tolerance=tolerance, lookahead=lookahead)
    return np.asarray(cells, dtype=np.intp)[idx]


# ---- the planner the controller holds --------------------------------------------------------


@dataclass
class UgvPlanner:
    """Exposure-aware routing on one terrain for one goal, with a cached cost-to-go floor.

    speed_fraction : v(x) per cell (0 = impassable). cell_size_m : delta [m].
    lambda_floor : a per-cell lower bound of every lambda_risk the planner will be asked
        about (:meth:`ExposureBelief.lambda_risk_floor` of the prior belief); the heuristic is
        built on its costs. Without it, on the costs of the first query for a goal.
    It keeps one :class:`CostToGo` heuristic for the current goal across queries, and
    rebuilds it when costs fell so far below its floor that it had to be scaled below
    ``rebuild_below_scale``.
    """

    speed_fraction: NDArray[np.float64]
    cell_size_m: float
    params: UgvParams = field(default_factory=UgvParams)
    lambda_floor: NDArray[np.float64] | None = None
    rebuild_below_scale: float = 0.5
    _ctg: CostToGo | None = field(default=None, init=False, repr=False)
    rebuilds: int = field(default=0, init=False)

    def cost(self, lambda_risk: NDArray[np.float64]) -> NDArray[np.float64]:
        return cost_per_metre(self.speed_fraction, lambda_risk, self.params)

    def evaluate_steps(self, cells: NDArray[np.intp]) -> NDArray[np.float64]:
        """The dwell time ``Delta t_j = L_j / (v_max v(x_j))`` of each step of a cell path."""
        cells = np.asarray(cells, dtype=np.intp)
        v = self.params.v_max_m_s * np.asarray(self.speed_fraction)[cells[:-1, 0], cells[:-1, 1]]
        d = np.abs(np.diff(cells, axis=0)).sum(axis=1)
        length = np.where(d == 2, SQRT2, 1.0) * self.cell_size_m
        with np.errstate(divide="ignore"):
            return np.asarray(length / v, dtype=np.float64)

    def evaluate(self, cells: NDArray[np.intp], lambda_risk: NDArray[np.float64]) -> Route:
        """T, E and T + beta E of a given cell path under ``lambda_risk`` (step model)."""
        cells = np.asarray(cells, dtype=np.intp)
        lam = np.asarray(lambda_risk)[cells[:-1, 0], cells[:-1, 1]]
        dt = self.evaluate_steps(cells)
        t = float(dt.sum())
        e = float((lam * dt).sum())
        return Route(cells, t, e, t + self.params.beta_s * e)

    def _heuristic(self, goal: tuple[int, int], cost: NDArray[np.float64]) -> CostToGo:
        ctg = self._ctg
        if ctg is None or ctg.goal != goal:
            floor = cost
            if self.lambda_floor is not None:
                floor = np.minimum(self.cost(self.lambda_floor), cost)
            ctg = CostToGo(floor, goal, self.cell_size_m)
            self._ctg = ctg
        elif ctg.admit(cost) < 1.0 and ctg.scale < self.rebuild_below_scale:
            # the costs fell far below the floor it assumed: rebuild on a floor that holds now
            self.rebuilds += 1
            ctg = CostToGo(np.minimum(ctg.floor, cost), goal, self.cell_size_m)
            self._ctg = ctg
        return ctg

    def plan(
        self,
        start: tuple[int, int],
        goal: tuple[int, int],
        lambda_risk: NDArray[np.float64],
        *,
        warm: bool = True,
        blocked: NDArray[np.bool_] | None = None,
        cost: NDArray[np.float64] | None = None,
    ) -> Route | NoPath:
        """Optimal route from ``start`` to ``goal`` under ``lambda_risk``.

        ``warm`` (default) searches with the planner's cost-to-go heuristic for the goal, built
        by one backward Dijkstra on the first query for that goal, on the costs of
        ``lambda_floor`` or, without one, on the current costs. ``warm=False`` is a cold
        octile-heuristic search that keeps no state. Both return an optimal route.

        ``blocked`` (grid-shaped booleans): cells the route must not enter (an operator's no-go
        areas), on top of the impassable terrain; the start cell is never blocked (a route may
        leave an area it starts in). The heuristic is built on the costs without the blocks,
        which are a floor of the blocked costs, so it stays admissible when blocks come and go.

        ``cost``: :meth:`cost` of ``lambda_risk``, when the caller has it already.
        """
        if cost is None:
            cost = self.cost(lambda_risk)
        heuristic = None
        if warm:
            heuristic = self._heuristic(_check_cell("goal", goal, cost.shape), cost)
        if blocked is not None:
            cost = blocked_cost(cost, blocked, keep=start)
        result = astar(cost, start, goal, cell_size_m=self.cell_size_m, heuristic=heuristic)
        if isinstance(result, NoPath):
            return result
        cells, _, expanded = result
        r = self.evaluate(cells, lambda_risk)
        return Route(r.cells, r.time_s, r.exposure, r.cost, expanded)

    def committed_prefix(self, route: Route, position_index: int) -> NDArray[np.intp]:
        """Cells of ``route`` from ``position_index`` up to ``committed_prefix_m`` ahead."""
        if not 0 <= position_index < len(route.cells):
            raise ValidationError(
                f"position index {position_index} outside route of {len(route.cells)} cells"
            )
        ahead = route.cells[position_index:]
        steps = Route(ahead, 0, 0, 0).step_lengths_m(self.cell_size_m)
        cum = np.concatenate([[0.0], np.cumsum(steps)])
        end = int(np.searchsorted(cum, self.params.committed_prefix_m, side="left"))
        return ahead[: min(end, len(ahead) - 1) + 1]

    def replan(
        self,
        route: Route,
        position_index: int,
        lambda_risk: NDArray[np.float64],
        *,
        warm: bool = True,
    ) -> Route | NoPath:
        """Keep the committed prefix ahead of ``position_index`` and replan from its end.

        The result starts at ``route.cells[position_index]``: prefix + new suffix, with T, E
        and cost evaluated over the whole of it under ``lambda_risk``.
        """
        prefix = self.committed_prefix(route, position_index)
        end = (int(prefix[-1, 0]), int(prefix[-1, 1]))
        suffix = self.plan(end, route.goal, lambda_risk, warm=warm)
        if isinstance(suffix, NoPath):
            return suffix
        cells = np.concatenate([prefix, suffix.cells[1:]], axis=0)
        r = self.evaluate(cells, lambda_risk)
        return Route(r.cells, r.time_s, r.exposure, r.cost, suffix.expanded)
