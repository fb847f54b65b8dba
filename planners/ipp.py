"""Incremental sampling-tree informative path planner for one UAV (IA-TIGRIS style).

The planner grows a tree of Dubins edges from the UAV's pose and keeps it across planning
cycles. A node holds its pose, parent, path cost from the root [m], remaining budget
``B_i - cost``, cumulative reward, and the cells its edge's sensor footprint sweeps.

One sample (all of it compiled, :func:`_grow_kernel`):

1. draw a cell with probability proportional to ``weight ** sampling_power`` (the weights are
   the UAV's masked reward, or the sampling-bias map);
2. steer the nearest open node toward it (nearest by distance plus a turning penalty, so a
   sample behind a node rarely makes a loop): the shortest Dubins path to the sample, heading
   from the node toward the sample, cut at ``max_edge_m`` and at the remaining budget;
3. extend up to ``max_near`` other open nodes within ``near_radius_m`` toward the new pose;
4. each candidate edge is swept (below) and scored; a candidate dominated by a node near it
   (within ``prune_radius_m`` and ``prune_heading_rad``, cost <= and reward >=) is dropped,
   ; a node within ``budget_margin_m`` of the budget is closed;
5. every ``greedy_every`` samples, the most rewarding open node not yet so extended also gets
   the best of ``greedy_headings`` short Dubins steps (most new reward per metre): a greedy
   rollout interleaved with the sampling, which the sampled branches then compete with.

Edge reward. The footprint (a disc of ``footprint_radius_m``) is swept along the edge at
``sweep_step_m`` steps, row by row: each row of the grid holds the union of the column
intervals the discs cover there. The reward of an edge is the sum of R over the cells it
sweeps that no edge above it on its branch swept (interval differences per row, summed with
row prefix sums of R, so a 1 km edge costs a few microseconds). R already holds the remaining
value of cells the belief has observed (its entropy term), so well-observed cells add little.
With a :class:`RegionScale` (the controller's way), a plan makes one read-only pass over the
grid (the checks and the sampling CDF's value at each row's end: a running float64 sum, so
exact sampling over the whole grid needs it) and makes each row's prefix sums and CDF when an
edge or a sample first touches that row -- the same floats as a whole pass, about half the
cost on a 3.2 M-cell grid.

Recycling (:meth:`IppPlanner.plan` with ``flown_m``): the tree is re-rooted at the node of the
previous best branch that the UAV reaches when the new plan takes effect, ancestors and
sibling branches are deleted, and every kept node's cost, budget and reward are re-evaluated
against the new reward map; nodes over budget are dropped with their subtrees.

Determinism: all random numbers come from the ``numpy.random.Generator`` given to the
planner; with a fixed ``n_samples`` per cycle the plans are a pure function of the seed and
the inputs. A live GCS can instead pass ``should_stop`` (built from its clock): the tree then
grows in chunks until it returns True.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

from planners.dubins import dubins_pose_at, dubins_shortest
from planners.errors import ValidationError
from planners.grid import Grid

__all__ = [
    "CycleStats",
    "IppParams",
    "IppPlan",
    "IppPlanner",
    "IppWorkspace",
    "RegionScale",
    "sweep_edge_cells",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
# The row prefix sums of a plan's reward and its sampling CDF, each row made on first use
# (:func:`_row`): (csum, cdf, stamp, gen, reward32, labels, factor, sampling, power, row_end)
RowSums = tuple[
    FloatArray, FloatArray, IntArray, IntArray, NDArray[np.float32], NDArray[np.int32],
    NDArray[np.float32], NDArray[np.float32], FloatArray, FloatArray,
]  # fmt: skip

MAX_IV_PER_ROW = 6  # intervals kept per row while sweeping one edge (more are merged)


@dataclass(frozen=True)
class RegionScale:
    """A UAV's reward as a shared map times a factor per region, without the per-UAV map.

    Eq. 11's masked reward ``R_i = m_i R`` has one value of ``m_i`` per region (1 in the UAV's
    own regions, ``v_f`` elsewhere), so :meth:`IppPlanner.plan` takes the shared ``R`` (float32)
    and this, and forms ``R_i`` cell by cell inside its prefix-sum pass: no ``(N, rows, cols)``
    array of masks or rewards is ever made (at N = 24 on the 3.2 M cells of a whole-country
    world those would be 300 MB each), and the values are the same float32 products the
    materialised ``effective_rewards`` gives, bit for bit.

    labels : ``(rows, cols)`` int32, each cell's region index.
    reward : ``(n_regions,)`` float32, m_i per region.
    sampling : ``(n_regions,)`` float32 or None: the sampling weights' factor per region (the
        SAMPLING_BIAS regime: the tree samples from ``sampling[label] * R``); None samples from
        the scaled reward itself.
    """

    labels: NDArray[np.int32]
    reward: NDArray[np.float32]
    sampling: NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        labels = np.asarray(self.labels)
        if labels.ndim != 2 or labels.dtype != np.int32:
            raise ValidationError(
                f"region labels must be 2-D int32, got {labels.dtype} {labels.shape}"
            )
        for name in ("reward", "sampling"):
            v = getattr(self, name)
            if v is None:
                continue
            v = np.asarray(v)
            if v.ndim != 1 or v.dtype != np.float32:
                raise ValidationError(
                    f"region {name} factors must be 1-D float32, got {v.dtype} {v.shape}"
                )
            if not (np.all(np.isfinite(v)) and np.all(v >= 0)):
                raise ValidationError(f"region {name} factors must be finite and >= 0")
        if labels.size and (int(labels.min()) < 0 or int(labels.max()) >= len(self.reward)):
            raise ValidationError(
                f"region labels must lie in 0..{len(self.reward) - 1} (one factor per region)"
            )
        if self.sampling is not None and len(self.sampling) != len(self.reward):
            raise ValidationError("region sampling factors must have one value per region")


@dataclass(frozen=True)
class IppParams:
    """Parameters of the tree planner (PARAMETERS.md, "IPP and coordination").

    budget_m : B_i, motion budget of one plan: path length from the root [m].
    max_edge_m : longest Dubins edge a steer or an extension makes [m].
    turn_radius_m : rho, minimum turn radius of the UAV [m].
    footprint_radius_m : radius of the nadir sensor footprint [m].
    near_radius_m : open nodes within this distance of a new node are extended toward it [m].
    max_near : at most this many near nodes are extended per sample.
    prune_radius_m, prune_heading_rad : the neighbourhood in which a node dominates another.
    budget_margin_m : a node with less remaining budget is closed (never extended) [m].
    n_samples : samples per planning cycle when no ``should_stop`` is given.
    arc_chord_m : arcs are swept as chords of at most this length [m] (straight segments
        exactly).
    max_nodes : tree size cap; growth stops there.
    commit_m : how far beyond its current position the UAV flies on the old plan before the
        new one takes effect (the re-rooting point) [m].
    max_offtrack_m : a UAV reported farther than this from where the old plan puts it after
        ``flown_m`` (wind, a manual intervention, an autopilot that cut a corner) is not on
        that plan: its tree is not recycled, a fresh one grows from the reported pose [m].
        (The lockstep fleet's UAVs, cutting corners between waypoints, are 28 m off at the
        median, 112 m at p99, 153 m at most over 516 cycles of two coordination trials.)
    recycle_keep : at most this many nodes survive a re-rooting (those whose subtrees hold the
        most reward), so a recycled tree keeps room and speed to grow.
    n_samples_recycled : samples per cycle when the tree was recycled (it starts with the kept
        geometry, so it needs fewer than a fresh tree's ``n_samples``).
    waypoint_spacing_m : spacing of autopilot waypoints along the best branch [m].
    sampling_power : samples are drawn with probability proportional to weight**power (2:
        concentrates the tree on high-reward cells; 1: proportional to the reward).
    greedy_every : every this many samples, the most rewarding open node is also extended by
        its best short step (0 = never): a greedy rollout interleaved with the sampling.
    greedy_step_m, greedy_headings, greedy_spread_rad : length, number and spread (relative
        headings over +-spread) of those candidate steps.
    """

    budget_m: float = 6000.0
    max_edge_m: float = 300.0
    turn_radius_m: float = 150.0
    footprint_radius_m: float = 200.0
    near_radius_m: float = 450.0
    max_near: int = 3
    prune_radius_m: float = 60.0
    prune_heading_rad: float = math.pi / 4
    budget_margin_m: float = 100.0
    n_samples: int = 300
    arc_chord_m: float = 30.0
    max_nodes: int = 6000
    commit_m: float = 150.0
    max_offtrack_m: float = 250.0
    waypoint_spacing_m: float = 150.0
    recycle_keep: int = 400
    n_samples_recycled: int = 40
    sampling_power: float = 2.0
    greedy_every: int = 2
    greedy_step_m: float = 300.0
    greedy_headings: int = 7
    greedy_spread_rad: float = 2.0 * math.pi / 3.0

    def __post_init__(self) -> None:
        positive = (
            "budget_m",
            "max_edge_m",
            "turn_radius_m",
            "footprint_radius_m",
            "prune_heading_rad",
            "waypoint_spacing_m",
            "arc_chord_m",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"ipp.{name} must be a positive number, got {v!r}")
        for name in (
            "near_radius_m",
            "prune_radius_m",
            "budget_margin_m",
            "commit_m",
            "max_offtrack_m",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValidationError(f"ipp.{name} must be a number >= 0, got {v!r}")
        if not (math.isfinite(self.sampling_power) and self.sampling_power > 0):
            raise ValidationError(f"ipp.sampling_power must be > 0, got {self.sampling_power!r}")
        if not (math.isfinite(self.greedy_step_m) and self.greedy_step_m > 0):
            raise ValidationError(f"ipp.greedy_step_m must be > 0, got {self.greedy_step_m!r}")
        for name in (
            "max_near",
            "n_samples",
            "max_nodes",
            "greedy_every",
            "greedy_headings",
            "recycle_keep",
            "n_samples_recycled",
        ):
            v = getattr(self, name)
            if (
                not isinstance(v, int)
                or isinstance(v, bool)
                or v < (2 if name == "max_nodes" else 0)
            ):
                raise ValidationError(f"ipp.{name} must be a non-negative integer, got {v!r}")
        if self.budget_margin_m >= self.budget_m:
            raise ValidationError("ipp.budget_margin_m must be below ipp.budget_m")


@dataclass(frozen=True)
class CycleStats:
    """What one planning cycle did (for logs)."""

    samples: int
    edges_evaluated: int
    nodes_added: int
    tree_size: int
    nodes_recycled: int
    best_reward: float
    best_cost_m: float


@dataclass(frozen=True, eq=False)
class IppPlan:
    """The best branch of the tree.

    trajectory : ``(M, 3)`` poses ``(x_m, y_m, yaw_rad)`` from the UAV's position (on the old
        plan, when recycled) through the root to the best node, every ~cell size.
    waypoints : ``(K, 2)`` world ``(x_m, y_m)`` for an autopilot, every ``waypoint_spacing_m``
        along the trajectory, its end included.
    reward : expected reward of the branch (sum of R over the cells it newly observes).
    length_m : length of the trajectory [m].
    """

    trajectory: FloatArray
    waypoints: FloatArray
    reward: float
    length_m: float
    stats: CycleStats


# ---- compiled geometry ----------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _edge_x(
    r: float, r0: float, c0: float, r1: float, c1: float, lo: float, hi: float
) -> tuple[float, float]:
    """Widen [lo, hi] by where the segment (r0, c0)-(r1, c1) crosses row ``r``."""
    if r0 == r1:
        if r == r0:
            lo = min(lo, c0, c1)
            hi = max(hi, c0, c1)
        return lo, hi
    if (r - r0) * (r - r1) > 0.0:
        return lo, hi
    c = c0 + (c1 - c0) * (r - r0) / (r1 - r0)
    return min(lo, c), max(hi, c)


@numba.njit(cache=True, nogil=True)
def _stadium(
    ra: float,
    ca: float,
    rb: float,
    cb: float,
    rad: float,
    rows: int,
    cols: int,
    ivs: IntArray,
    cnt: IntArray,
    bounds: IntArray,
) -> None:
    """Add, row by row, the cells whose centres lie within ``rad`` of the segment from
    (ra, ca) to (rb, cb) (all in cell units; a disc when the two points coincide)."""
    dr = rb - ra
    dc = cb - ca
    length = math.sqrt(dr * dr + dc * dc)
    if length > 1e-12:
        nr_ = -dc / length * rad  # normal, scaled to the radius
        nc_ = dr / length * rad
    else:
        nr_ = 0.0
        nc_ = 0.0
    r_lo = max(0, int(math.ceil(min(ra, rb) - rad)))
    r_hi = min(rows - 1, int(math.floor(max(ra, rb) + rad)))
    for r in range(r_lo, r_hi + 1):
        lo = np.inf
        hi = -np.inf
        d = r - ra
        if abs(d) <= rad:
            h = math.sqrt(rad * rad - d * d)
            lo = min(lo, ca - h)
            hi = max(hi, ca + h)
        d = r - rb
        if abs(d) <= rad:
            h = math.sqrt(rad * rad - d * d)
            lo = min(lo, cb - h)
            hi = max(hi, cb + h)
        if length > 1e-12:  # the rectangle between the two discs
            p0r, p0c = ra + nr_, ca + nc_
            p1r, p1c = rb + nr_, cb + nc_
            p2r, p2c = rb - nr_, cb - nc_
            p3r, p3c = ra - nr_, ca - nc_
            lo, hi = _edge_x(r, p0r, p0c, p1r, p1c, lo, hi)
            lo, hi = _edge_x(r, p1r, p1c, p2r, p2c, lo, hi)
            lo, hi = _edge_x(r, p2r, p2c, p3r, p3c, lo, hi)
            lo, hi = _edge_x(r, p3r, p3c, p0r, p0c, lo, hi)
        if lo > hi:
            continue
        a = max(0, int(math.ceil(lo - 1e-9)))
        b = min(cols - 1, int(math.floor(hi + 1e-9)))
        if a > b:
            continue
        # add [a, b] to the row's sorted, disjoint intervals, merging touching ones (written
        # out here, not called: a call per row costs more in array reference counting than
        # the insertion itself)
        placed = False
        for k in range(cnt[r]):
            if a <= ivs[r, k, 1] + 1 and b >= ivs[r, k, 0] - 1:  # overlaps or touches k
                ivs[r, k, 0] = min(ivs[r, k, 0], a)
                ivs[r, k, 1] = max(ivs[r, k, 1], b)
                j = 0
                while j < cnt[r]:  # merge the others k now touches
                    if (
                        j != k
                        and ivs[r, j, 0] <= ivs[r, k, 1] + 1
                        and ivs[r, j, 1] >= ivs[r, k, 0] - 1
                    ):
                        ivs[r, k, 0] = min(ivs[r, k, 0], ivs[r, j, 0])
                        ivs[r, k, 1] = max(ivs[r, k, 1], ivs[r, j, 1])
                        last = cnt[r] - 1
                        ivs[r, j, 0] = ivs[r, last, 0]
                        ivs[r, j, 1] = ivs[r, last, 1]
                        cnt[r] -= 1
                        if k == last:
                            k = j
                        j = 0
                        continue
                    j += 1
                placed = True
                break
        if not placed:
            n = cnt[r]
            if n < ivs.shape[1]:
                ivs[r, n, 0] = a
                ivs[r, n, 1] = b
                cnt[r] = n + 1
            else:  # full: merge into the nearest interval (a slight over-approximation, rare)
                best = 0
                best_gap = 1 << 40
                for k in range(n):
                    gap = max(ivs[r, k, 0] - b, a - ivs[r, k, 1])
                    if gap < best_gap:
                        best_gap = gap
                        best = k
                ivs[r, best, 0] = min(ivs[r, best, 0], a)
                ivs[r, best, 1] = max(ivs[r, best, 1], b)
        if r < bounds[0]:
            bounds[0] = r
        if r > bounds[1]:
            bounds[1] = r


@numba.njit(cache=True, nogil=True)
def _sweep(
    x0: float,
    y0: float,
    th0: float,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    length: float,
    rho: float,
    chord: float,
    radius: float,
    ox: float,
    oy: float,
    cell: float,
    rows: int,
    cols: int,
    ivs: IntArray,  # scratch (rows, MAX_IV_PER_ROW, 2)
    cnt: IntArray,  # scratch (rows,), all zero on entry and on return
    out_rows: IntArray,  # (>= rows,) rows that got intervals, in order
    out_iv: IntArray,  # (>= rows * MAX_IV_PER_ROW, 2)
    out_ptr: IntArray,  # (>= rows + 1,)
) -> tuple[int, int, int]:
    """Sweep the footprint disc along the first ``length`` m of a Dubins path, row by row.

    The straight segment is swept exactly (a stadium per row: the cells whose centres lie
    within ``radius`` of it); arcs as chords of at most ``chord`` m, which misses at most the
    sagitta ``rho (1 - cos(chord / (2 rho)))`` (0.75 m for 30 m chords at rho = 150 m).
    Writes the rows ``out_rows[:nr]`` (ascending) and, for row ``out_rows[i]``, its disjoint
    column intervals ``out_iv[out_ptr[i]:out_ptr[i+1]]``. Returns ``(nr, n_intervals, 0)``.
    """
    rad_c = radius / cell
    bounds = np.empty(2, dtype=np.int64)
    bounds[0] = rows
    bounds[1] = -1
    segs = (s1, s2, s3)
    pr = (oy - y0) / cell - 0.5
    pc = (x0 - ox) / cell - 0.5
    done = 0.0
    for i in range(3):
        seg = min(segs[i], length - done)
        if seg <= 0.0:
            if i == 0:
                _stadium(pr, pc, pr, pc, rad_c, rows, cols, ivs, cnt, bounds)
            continue
        straight = i == 1 and word <= 3
        n_sub = 1 if straight else max(1, int(math.ceil(seg / chord)))
        for k in range(1, n_sub + 1):
            s = done + seg * k / n_sub
            x, y, _ = dubins_pose_at(x0, y0, th0, word, s1, s2, s3, rho, s)
            qr = (oy - y) / cell - 0.5
            qc = (x - ox) / cell - 0.5
            _stadium(pr, pc, qr, qc, rad_c, rows, cols, ivs, cnt, bounds)
            pr, pc = qr, qc
        done += seg
    nr = 0
    ni = 0
    out_ptr[0] = 0
    for r in range(bounds[0], bounds[1] + 1):
        n = cnt[r]
        if n == 0:
            continue
        for k in range(1, n):  # sort this row's few intervals by start
            a = ivs[r, k, 0]
            b = ivs[r, k, 1]
            j = k - 1
            while j >= 0 and ivs[r, j, 0] > a:
                ivs[r, j + 1, 0] = ivs[r, j, 0]
                ivs[r, j + 1, 1] = ivs[r, j, 1]
                j -= 1
            ivs[r, j + 1, 0] = a
            ivs[r, j + 1, 1] = b
        for k in range(n):
            out_iv[ni, 0] = ivs[r, k, 0]
            out_iv[ni, 1] = ivs[r, k, 1]
            ni += 1
        out_rows[nr] = r
        nr += 1
        out_ptr[nr] = ni
        cnt[r] = 0
    return nr, ni, 0


@numba.njit(cache=True, nogil=True)
def _new_reward(
    csum: RowSums,  # (rows, cols + 1) row prefix sums of R, each row made on first use
    e_rows: IntArray,
    e_iv: IntArray,
    e_ptr: IntArray,
    nr: int,
    anc: IntArray,
    n_anc: int,
    ni: IntArray,
    rows_pool: IntArray,
    iv_lo: IntArray,
    iv_hi: IntArray,
    iv_pool: IntArray,
    scratch: IntArray,
    cursor: IntArray,
) -> float:
    """Sum of R over the cells an edge sweeps that none of the ancestor edges ``anc`` swept.

    Node ``a`` owns row slots ``ni[I_RS, a] : ni[I_RS, a] + ni[I_NROWS, a]``: slot ``k`` is
    row ``rows_pool[k]`` (ascending) with intervals ``iv_pool[iv_lo[k]:iv_hi[k]]``; its
    intervals lie within columns ``ni[I_C0, a] .. ni[I_C1, a]``.
    """
    total = 0.0
    if nr == 0:
        return 0.0
    cs = csum[0]
    er0 = e_rows[0]
    er1 = e_rows[nr - 1]
    ec0 = e_iv[e_ptr[0], 0]
    ec1 = e_iv[e_ptr[0], 1]
    for k in range(e_ptr[0], e_ptr[nr]):
        ec0 = min(ec0, e_iv[k, 0])
        ec1 = max(ec1, e_iv[k, 1])
    # the ancestors whose bounding box overlaps the edge's (no other can cover its cells),
    # each with a cursor into its rows
    n_act = 0
    for q in range(n_anc):
        a = anc[q]
        na = ni[I_NROWS, a]
        if na == 0 or ni[I_C0, a] > ec1 or ni[I_C1, a] < ec0:
            continue
        base = ni[I_RS, a]
        if rows_pool[base] > er1 or rows_pool[base + na - 1] < er0:
            continue
        lo = 0
        hi = na
        while lo < hi:  # first row >= er0
            mid = (lo + hi) >> 1
            if rows_pool[base + mid] < er0:
                lo = mid + 1
            else:
                hi = mid
        cursor[n_act, 0] = base + lo
        cursor[n_act, 1] = base + na
        n_act += 1
    for i in range(nr):
        r = e_rows[i]
        _row(csum, r)
        m = 0
        for q in range(n_act):
            k0 = cursor[q, 0]
            end = cursor[q, 1]
            while k0 < end and rows_pool[k0] < r:
                k0 += 1
            cursor[q, 0] = k0
            if k0 >= end or rows_pool[k0] != r:
                continue
            for k in range(iv_lo[k0], iv_hi[k0]):
                if m < scratch.shape[0]:
                    scratch[m, 0] = iv_pool[k, 0]
                    scratch[m, 1] = iv_pool[k, 1]
                    m += 1
        for k in range(1, m):  # insertion sort by start
            a0 = scratch[k, 0]
            b0 = scratch[k, 1]
            j = k - 1
            while j >= 0 and scratch[j, 0] > a0:
                scratch[j + 1, 0] = scratch[j, 0]
                scratch[j + 1, 1] = scratch[j, 1]
                j -= 1
            scratch[j + 1, 0] = a0
            scratch[j + 1, 1] = b0
        for k in range(e_ptr[i], e_ptr[i + 1]):
            a = e_iv[k, 0]
            b = e_iv[k, 1]
            cur = a
            for j in range(m):
                ca = scratch[j, 0]
                cb = scratch[j, 1]
                if cb < cur:
                    continue
                if ca > b:
                    break
                if ca > cur:
                    total += cs[r, ca] - cs[r, cur]
                cur = max(cur, cb + 1)
                if cur > b:
                    break
            if cur <= b:
                total += cs[r, b + 1] - cs[r, cur]
    return total


# ---- the tree ---------------------------------------------------------------------------------

# Node arrays, in this order, as one tuple passed to the kernels:
#  0 x, 1 y, 2 th, 3 cost, 4 reward, 5 edge_reward, 6 s1, 7 s2, 8 s3, 9 elen,
#  10 cos th, 11 sin th                                                        (float64)
#  0 parent, 1 word, 2 rs, 3 nrows, 4 open, 5 alive, 6-7 first and last column the edge's
#  footprint covers                                                              (int64)
F_X, F_Y, F_TH, F_COST, F_REW, F_EREW, F_S1, F_S2, F_S3, F_LEN, F_COS, F_SIN = range(12)
I_PARENT, I_WORD, I_RS, I_NROWS, I_OPEN, I_ALIVE, I_C0, I_C1 = range(8)


@numba.njit(cache=True, nogil=True)
def _ancestors(ni: IntArray, node: int, anc: IntArray) -> int:
    """Fill ``anc`` with ``node`` and its ancestors up to the root; returns how many."""
    n = 0
    while node >= 0 and n < anc.size:
        anc[n] = node
        n += 1
        node = ni[I_PARENT, node]
    return n


@numba.njit(cache=True, nogil=True)
def _sweep_and_score(
    parent: int,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    length: float,
    nf: FloatArray,
    ni: IntArray,
    pools: tuple[IntArray, IntArray, IntArray, IntArray],
    csum: RowSums,
    geo: FloatArray,
    shape: tuple[int, int],
    scratch: tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray],
) -> tuple[float, int]:
    """Sweep a candidate edge from ``parent`` into the scratch rows/intervals and score it
    against its branch; returns (new reward, swept rows). Nothing is appended."""
    rows_pool, iv_lo, iv_hi, iv_pool = pools
    ivs, cnt, e_rows, e_iv, e_ptr, anc, gather, cursor = scratch
    nr, _, _ = _sweep(
        nf[F_X, parent],
        nf[F_Y, parent],
        nf[F_TH, parent],
        word,
        s1,
        s2,
        s3,
        length,
        geo[3],
        geo[4],
        geo[5],
        geo[0],
        geo[1],
        geo[2],
        shape[0],
        shape[1],
        ivs,
        cnt,
        e_rows,
        e_iv,
        e_ptr,
    )
    n_anc = _ancestors(ni, parent, anc)
    gain = _new_reward(
        csum,
        e_rows,
        e_iv,
        e_ptr,
        nr,
        anc,
        n_anc,
        ni,
        rows_pool,
        iv_lo,
        iv_hi,
        iv_pool,
        gather,
        cursor,
    )
    return gain, nr


@numba.njit(cache=True, nogil=True)
def _edge_gain(
    parent: int,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    length: float,
    nf: FloatArray,
    ni: IntArray,
    pools: tuple[IntArray, IntArray, IntArray, IntArray],
    csum: RowSums,
    geo: FloatArray,
    shape: tuple[int, int],
    scratch: tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray],
) -> float:
    """New reward of a candidate edge from ``parent`` (nothing is appended)."""
    return _sweep_and_score(
        parent, word, s1, s2, s3, length, nf, ni, pools, csum, geo, shape, scratch
    )[0]


@numba.njit(cache=True, nogil=True)
def _try_add(
    parent: int,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    length: float,
    nf: FloatArray,
    ni: IntArray,
    n_nodes: int,
    pools: tuple[IntArray, IntArray, IntArray, IntArray],
    pool_used: IntArray,  # [rows used, intervals used]
    csum: RowSums,
    geo: FloatArray,  # ox, oy, cell, rho, chord, radius, budget, margin, prune_r, prune_h, spread
    shape: tuple[int, int],
    scratch: tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray],
) -> int:
    """Sweep and score one candidate edge from ``parent``; append it unless dominated.

    Returns the new node count, or -1 when a pool or the node array is full.
    """
    rows_pool, iv_lo, iv_hi, iv_pool = pools
    e_rows, e_iv, e_ptr = scratch[2], scratch[3], scratch[4]
    cell, rho, budget, margin, prune_r, prune_h = geo[2], geo[3], geo[6], geo[7], geo[8], geo[9]
    if n_nodes >= nf.shape[1]:
        return -1
    x0 = nf[F_X, parent]
    y0 = nf[F_Y, parent]
    t0 = nf[F_TH, parent]
    room = budget - nf[F_COST, parent]
    if length > room:
        length = room
    if length < cell:
        return n_nodes
    gain, nr = _sweep_and_score(
        parent, word, s1, s2, s3, length, nf, ni, pools, csum, geo, shape, scratch
    )
    niv = e_ptr[nr]
    if pool_used[0] + nr > rows_pool.size or pool_used[1] + niv > iv_pool.shape[0]:
        return -1
    x, y, th = dubins_pose_at(x0, y0, t0, word, s1, s2, s3, rho, length)
    cost = nf[F_COST, parent] + length
    rew = nf[F_REW, parent] + gain
    # dominance: a nearby node that is no costlier and no less rewarding
    pr2 = prune_r * prune_r
    for k in range(n_nodes):
        if ni[I_ALIVE, k] == 0:
            continue
        dx = nf[F_X, k] - x
        dy = nf[F_Y, k] - y
        if dx * dx + dy * dy > pr2:
            continue
        dth = abs((nf[F_TH, k] - th + math.pi) % (2.0 * math.pi) - math.pi)
        if dth > prune_h:
            continue
        if nf[F_COST, k] <= cost and nf[F_REW, k] >= rew:
            return n_nodes
        if cost <= nf[F_COST, k] and rew >= nf[F_REW, k]:
            ni[I_OPEN, k] = 0  # the newcomer dominates it: stop extending it
    i = n_nodes
    nf[F_X, i] = x
    nf[F_Y, i] = y
    nf[F_TH, i] = th
    nf[F_COST, i] = cost
    nf[F_REW, i] = rew
    nf[F_EREW, i] = gain
    nf[F_S1, i] = s1
    nf[F_S2, i] = s2
    nf[F_S3, i] = s3
    nf[F_LEN, i] = length
    nf[F_COS, i] = math.cos(th)
    nf[F_SIN, i] = math.sin(th)
    ni[I_PARENT, i] = parent
    ni[I_WORD, i] = word
    ni[I_ALIVE, i] = 1
    ni[I_OPEN, i] = 1 if budget - cost >= margin else 0
    base = pool_used[0]
    ivb = pool_used[1]
    ni[I_RS, i] = base
    ni[I_NROWS, i] = nr
    c0 = shape[1]
    c1 = -1
    for k in range(nr):
        rows_pool[base + k] = e_rows[k]
        iv_lo[base + k] = ivb + e_ptr[k]
        iv_hi[base + k] = ivb + e_ptr[k + 1]
    for k in range(niv):
        iv_pool[ivb + k, 0] = e_iv[k, 0]
        iv_pool[ivb + k, 1] = e_iv[k, 1]
        c0 = min(c0, e_iv[k, 0])
        c1 = max(c1, e_iv[k, 1])
    ni[I_C0, i] = c0
    ni[I_C1, i] = c1
    pool_used[0] += nr
    pool_used[1] += niv
    return n_nodes + 1


@numba.njit(cache=True, nogil=True)
def _greedy_step(
    nf: FloatArray,
    ni: IntArray,
    n_nodes: int,
    pools: tuple[IntArray, IntArray, IntArray, IntArray],
    pool_used: IntArray,
    csum: RowSums,
    geo: FloatArray,
    shape: tuple[int, int],
    scratch: tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray],
    step: float,
    headings: int,
    counters: IntArray,
) -> int:
    """Extend the most rewarding open node not yet extended this way by the best of
    ``headings`` Dubins steps of ``step`` m (relative headings over +-spread * pi), scored by new
    reward per metre. Returns the node count (-1 when full)."""
    spread = geo[10]
    best = -1
    best_r = -1.0
    for k in range(n_nodes):
        if ni[I_OPEN, k] == 1 and ni[I_ALIVE, k] == 1 and nf[F_REW, k] > best_r:
            best_r = nf[F_REW, k]
            best = k
    if best < 0:
        return n_nodes
    ni[I_OPEN, best] = 2  # still open to steering, not picked for greedy steps again
    x0 = nf[F_X, best]
    y0 = nf[F_Y, best]
    t0 = nf[F_TH, best]
    rho = geo[3]
    room = geo[6] - nf[F_COST, best]
    top = -1.0
    top_w, top_s1, top_s2, top_s3, top_len = 0, 0.0, 0.0, 0.0, 0.0
    for h in range(headings):
        rel = (-spread + 2.0 * spread * h / max(headings - 1, 1)) * math.pi
        th = t0 + rel
        gx = x0 + step * math.cos(th)
        gy = y0 + step * math.sin(th)
        w, s1, s2, s3 = dubins_shortest(x0, y0, t0, gx, gy, th, rho)
        length = min(s1 + s2 + s3, room)
        if length < geo[2]:
            continue
        gain = _edge_gain(best, w, s1, s2, s3, length, nf, ni, pools, csum, geo, shape, scratch)
        counters[1] += 1
        if gain / length > top:
            top = gain / length
            top_w, top_s1, top_s2, top_s3, top_len = w, s1, s2, s3, length
    if top < 0.0:
        return n_nodes
    return _try_add(
        best,
        top_w,
        top_s1,
        top_s2,
        top_s3,
        top_len,
        nf,
        ni,
        n_nodes,
        pools,
        pool_used,
        csum,
        geo,
        shape,
        scratch,
    )


@numba.njit(cache=True, nogil=True)
def _grow_kernel(
    n_samples: int,
    uniforms: FloatArray,  # (n_samples, 3)
    nf: FloatArray,
    ni: IntArray,
    n_nodes: int,
    pools: tuple[IntArray, IntArray, IntArray, IntArray],
    pool_used: IntArray,
    csum: RowSums,
    geo: FloatArray,
    shape: tuple[int, int],
    max_edge: float,
    near_r: float,
    max_near: int,
    scratch: tuple[IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray, IntArray],
    counters: IntArray,  # [samples done, edges evaluated]
    greedy_every: int,
    greedy_step: float,
    greedy_headings: int,
) -> int:
    """Draw ``n_samples`` samples and grow the tree; returns the node count (-n-1 if full)."""
    rows, cols = shape
    ox = geo[0]
    oy = geo[1]
    cell = geo[2]
    rho = geo[3]
    total_w = csum[9][rows - 1]  # the sampling CDF's total: the last row's end
    turn_w = 0.5 * math.pi * rho  # (1 - cos a) is 2 at a = pi: a turn-around costs pi rho
    near_idx = np.empty(max_near + 1, dtype=np.int64)
    near_d = np.empty(max_near + 1)
    for it in range(n_samples):
        if total_w <= 0:
            break
        u = uniforms[it, 0] * total_w
        flat = _sample_cell(csum, u)
        r = flat // cols
        c = flat % cols
        sx = ox + (c + uniforms[it, 1]) * cell
        sy = oy - (r + uniforms[it, 2]) * cell
        # nearest open node, by distance plus a turning penalty (a sample behind a node's
        # heading costs a turn of up to pi rho), so steering rarely loops
        best = -1
        best_d = np.inf
        for k in range(n_nodes):
            if ni[I_OPEN, k] == 0 or ni[I_ALIVE, k] == 0:
                continue
            dx = sx - nf[F_X, k]
            dy = sy - nf[F_Y, k]
            d = math.sqrt(dx * dx + dy * dy)
            if d > 0.0:
                cos_a = (dx * nf[F_COS, k] + dy * nf[F_SIN, k]) / d
                d += turn_w * (1.0 - cos_a)
            if d < best_d:
                best_d = d
                best = k
        if best < 0:
            break
        counters[0] += 1
        heading = math.atan2(sy - nf[F_Y, best], sx - nf[F_X, best])
        word, s1, s2, s3 = dubins_shortest(
            nf[F_X, best], nf[F_Y, best], nf[F_TH, best], sx, sy, heading, rho
        )
        length = min(s1 + s2 + s3, max_edge)
        before = n_nodes
        res = _try_add(
            best,
            word,
            s1,
            s2,
            s3,
            length,
            nf,
            ni,
            n_nodes,
            pools,
            pool_used,
            csum,
            geo,
            shape,
            scratch,
        )
        counters[1] += 1
        if res < 0:
            return -n_nodes - 1
        n_nodes = res
        if n_nodes == before:
            continue
        q = n_nodes - 1
        qx = nf[F_X, q]
        qy = nf[F_Y, q]
        qth = nf[F_TH, q]
        # extend the nearest few other open nodes toward the new pose
        m = 0
        nr2 = near_r * near_r
        for k in range(n_nodes - 1 if max_near > 0 else 0):
            if k == best or ni[I_OPEN, k] == 0 or ni[I_ALIVE, k] == 0:
                continue
            dx = nf[F_X, k] - qx
            dy = nf[F_Y, k] - qy
            d = dx * dx + dy * dy
            if d > nr2:
                continue
            if m < max_near:
                pos = m
                m += 1
            elif d < near_d[m - 1]:
                pos = m - 1
            else:
                continue
            while pos > 0 and near_d[pos - 1] > d:
                near_d[pos] = near_d[pos - 1]
                near_idx[pos] = near_idx[pos - 1]
                pos -= 1
            near_d[pos] = d
            near_idx[pos] = k
        for j in range(m):
            k = near_idx[j]
            word, s1, s2, s3 = dubins_shortest(
                nf[F_X, k], nf[F_Y, k], nf[F_TH, k], qx, qy, qth, rho
            )
            length = s1 + s2 + s3
            if length > max_edge or nf[F_COST, k] + length > geo[6]:
                continue
            res = _try_add(
                k,
                word,
                s1,
                s2,
                s3,
                length,
                nf,
                ni,
                n_nodes,
                pools,
                pool_used,
                csum,
                geo,
                shape,
                scratch,
            )
            counters[1] += 1
            if res < 0:
                return -n_nodes - 1
            n_nodes = res
        if greedy_every > 0 and it % greedy_every == greedy_every - 1:
            res = _greedy_step(
                nf,
                ni,
                n_nodes,
                pools,
                pool_used,
                csum,
                geo,
                shape,
                scratch,
                greedy_step,
                greedy_headings,
                counters,
            )
            if res < 0:
                return -n_nodes - 1
            n_nodes = res
    return n_nodes


@numba.njit(cache=True, nogil=True)
def _reevaluate_kernel(
    nf: FloatArray,
    ni: IntArray,
    n_nodes: int,
    pools: tuple[IntArray, IntArray, IntArray, IntArray],
    csum: RowSums,
    budget: float,
    margin: float,
    anc: IntArray,
    gather: IntArray,
    e_ptr: IntArray,
    cursor: IntArray,
) -> int:
    """Recompute every node's reward against a new reward map (nodes are in topological
    order), drop nodes over budget with their subtrees, reopen the rest. Returns alive count."""
    rows_pool, iv_lo, iv_hi, iv_pool = pools
    alive = 0
    for i in range(n_nodes):
        p = ni[I_PARENT, i]
        if p < 0:
            nf[F_REW, i] = 0.0
            nf[F_EREW, i] = 0.0
            ni[I_ALIVE, i] = 1
            ni[I_OPEN, i] = 1
            alive += 1
            continue
        if ni[I_ALIVE, p] == 0 or nf[F_COST, i] > budget:
            ni[I_ALIVE, i] = 0
            ni[I_OPEN, i] = 0
            continue
        base = ni[I_RS, i]
        nr = ni[I_NROWS, i]
        # the edge's own rows, as the arrays _new_reward expects
        e_rows = rows_pool[base : base + nr]
        for k in range(nr):
            e_ptr[k] = iv_lo[base + k]
        if nr > 0:
            e_ptr[nr] = iv_hi[base + nr - 1]
        n_anc = _ancestors(ni, p, anc)
        gain = _new_reward(
            csum,
            e_rows,
            iv_pool,
            e_ptr,
            nr,
            anc,
            n_anc,
            ni,
            rows_pool,
            iv_lo,
            iv_hi,
            iv_pool,
            gather,
            cursor,
        )
        nf[F_EREW, i] = gain
        nf[F_REW, i] = nf[F_REW, p] + gain
        ni[I_ALIVE, i] = 1
        ni[I_OPEN, i] = 1 if budget - nf[F_COST, i] >= margin else 0
        alive += 1
    return alive


@numba.njit(cache=True, nogil=True)
def _reroot_kernel(
    nf: FloatArray,
    ni: IntArray,
    n: int,
    root: int,
    keep_max: int,
    rows_pool: IntArray,
    iv_lo: IntArray,
    iv_hi: IntArray,
    iv_pool: IntArray,
    out_nf: FloatArray,
    out_ni: IntArray,
    out_rows: IntArray,
    out_lo: IntArray,
    out_hi: IntArray,
    out_iv: IntArray,
) -> tuple[int, int, int]:
    """Copy ``root``'s subtree (capped at ``keep_max`` nodes by subtree reward) compacted
    into the ``out_`` arrays, costs measured from the new root. Returns (nodes, rows, ivs)."""
    keep = np.zeros(n, dtype=np.bool_)
    keep[root] = True
    for i in range(root + 1, n):  # children come after their parents
        p = ni[I_PARENT, i]
        if p >= 0 and keep[p] and ni[I_ALIVE, i] == 1:
            keep[i] = True
    count = 0
    for i in range(n):
        count += keep[i]
    if count > keep_max:
        best = np.full(n, -np.inf)
        for i in range(n - 1, -1, -1):  # subtree value, leaves first
            if not keep[i]:
                continue
            if nf[F_REW, i] > best[i]:
                best[i] = nf[F_REW, i]
            p = ni[I_PARENT, i]
            if p >= 0 and i != root and best[i] > best[p]:
                best[p] = best[i]
        vals = np.sort(best[keep])
        cut = vals[vals.size - keep_max]
        for i in range(n):
            if keep[i] and i != root and best[i] < cut:
                keep[i] = False
        for i in range(root + 1, n):  # close the set under parents (ties may break it)
            if keep[i] and not keep[ni[I_PARENT, i]]:
                keep[i] = False
    remap = np.full(n, -1, dtype=np.int64)
    j = 0
    rows_used = 0
    iv_used = 0
    c0 = nf[F_COST, root]
    for i in range(n):
        if not keep[i]:
            continue
        remap[i] = j
        for f in range(nf.shape[0]):
            out_nf[f, j] = nf[f, i]
        for f in range(ni.shape[0]):
            out_ni[f, j] = ni[f, i]
        out_nf[F_COST, j] -= c0
        out_ni[I_PARENT, j] = -1 if i == root else remap[ni[I_PARENT, i]]
        base = ni[I_RS, i]
        nr = ni[I_NROWS, i]
        lo = iv_lo[base] if nr > 0 else 0
        hi = iv_hi[base + nr - 1] if nr > 0 else 0
        for k in range(nr):
            out_rows[rows_used + k] = rows_pool[base + k]
            out_lo[rows_used + k] = iv_lo[base + k] - lo + iv_used
            out_hi[rows_used + k] = iv_hi[base + k] - lo + iv_used
        for k in range(hi - lo):
            out_iv[iv_used + k, 0] = iv_pool[lo + k, 0]
            out_iv[iv_used + k, 1] = iv_pool[lo + k, 1]
        out_ni[I_RS, j] = rows_used
        rows_used += nr
        iv_used += hi - lo
        j += 1
    return j, rows_used, iv_used


@numba.njit(cache=True, nogil=True)
def _prefix_sums(
    reward: FloatArray,
    weights: FloatArray,
    same: bool,
    power: float,
    csum: FloatArray,
    cdf: FloatArray,
) -> tuple[int, int]:
    """Fill ``csum`` (rows, cols + 1) with the row prefix sums of ``reward`` and ``cdf``
    (rows * cols) with the flat cumulative sum of ``weights ** power`` (the sampling CDF), in
    one pass; returns how many cells of each are negative or not finite. ``same``: the
    weights are the reward (the default), which takes the branch-free loop. (The planner keeps
    the two buffers: allocating ~4 MB per cycle cost more in page faults than the pass.)"""
    rows, cols = reward.shape
    acc = 0.0
    bad_r = 0
    bad_w = 0
    k = 0
    fast = same and power == 2.0
    for r in range(rows):
        run = 0.0
        rr = reward[r]
        cs = csum[r]
        cs[0] = 0.0
        if fast:
            for c in range(cols):
                v = rr[c]
                bad_r += not (v >= 0.0 and v < np.inf)
                run += v
                cs[c + 1] = run
                acc += v * v
                cdf[k] = acc
                k += 1
        else:
            ww = weights[r]
            for c in range(cols):
                v = rr[c]
                bad_r += not (v >= 0.0 and v < np.inf)
                run += v
                cs[c + 1] = run
                w = ww[c]
                if not (w >= 0.0 and w < np.inf):
                    bad_w += 1
                    w = 0.0
                acc += w * w if power == 2.0 else (w**power if w > 0.0 else 0.0)
                cdf[k] = acc
                k += 1
    return bad_r, bad_r if fast else bad_w


@numba.njit(cache=True, nogil=True)
def _row_totals_scaled(
    reward: NDArray[np.float32],
    labels: NDArray[np.int32],
    factor: NDArray[np.float32],
    sampling: NDArray[np.float32],
    power: float,
    row_end: FloatArray,
) -> tuple[int, int]:
    """The read-only pass of a plan on ``factor[labels] * reward`` (float32 products, then
    float64; :class:`RegionScale`), sampling from ``sampling[labels] * reward`` when
    ``sampling`` is not empty, else from the scaled reward: ``row_end[r]``, the flat sampling
    CDF at the end of row ``r`` (the same running float64 sum :func:`_prefix_sums` makes), and
    how many cells of the reward and of the weights are negative or not finite. :func:`_row`
    makes a row's prefix sums and CDF from it, exactly as the whole pass would."""
    rows, cols = reward.shape
    acc = 0.0
    bad_r = 0
    bad_w = 0
    fast = power == 2.0 and sampling.size == 0
    for r in range(rows):
        rr = reward[r]
        ll = labels[r]
        if fast:  # the default: sample from the scaled reward, squared; branch-free
            for c in range(cols):
                v = np.float64(factor[ll[c]] * rr[c])  # the float32 product, then float64
                bad_r += not (v >= 0.0 and v < np.inf)
                acc += v * v
        else:
            for c in range(cols):
                x = rr[c]
                lab = ll[c]
                v = np.float64(factor[lab] * x)
                bad_r += not (v >= 0.0 and v < np.inf)
                w = np.float64(sampling[lab] * x) if sampling.size > 0 else v
                if not (w >= 0.0 and w < np.inf):
                    bad_w += 1
                    w = np.float64(0.0)
                acc += w * w if power == 2.0 else (w**power if w > 0.0 else 0.0)
        row_end[r] = acc
    return bad_r, bad_r if fast else bad_w


@numba.njit(cache=True, nogil=True)
def _row(lz: RowSums, r: int) -> None:
    """Make row ``r`` of the plan's prefix sums and sampling CDF, if this plan has not yet:
    the same floats the whole pass (:func:`_prefix_sums`) gives, the CDF's running sum taken
    on from the end of the row before (``row_end``)."""
    csum, cdf, stamp, gen, reward, labels, factor, sampling, power_a, row_end = lz
    if stamp[r] == gen[0]:
        return
    cols = csum.shape[1] - 1
    power = power_a[0]
    acc = row_end[r - 1] if r > 0 else 0.0
    run = 0.0
    rr = reward[r]
    ll = labels[r]
    cs = csum[r]
    cs[0] = 0.0
    k = r * cols
    if power == 2.0 and sampling.size == 0:
        for c in range(cols):
            v = np.float64(factor[ll[c]] * rr[c])
            run += v
            cs[c + 1] = run
            acc += v * v
            cdf[k] = acc
            k += 1
    else:
        for c in range(cols):
            x = rr[c]
            lab = ll[c]
            v = np.float64(factor[lab] * x)
            run += v
            cs[c + 1] = run
            w = np.float64(sampling[lab] * x) if sampling.size > 0 else v
            if not (w >= 0.0 and w < np.inf):
                w = np.float64(0.0)
            acc += w * w if power == 2.0 else (w**power if w > 0.0 else 0.0)
            cdf[k] = acc
            k += 1
    stamp[r] = gen[0]


@numba.njit(cache=True, nogil=True)
def _sample_cell(lz: RowSums, u: float) -> int:
    """``searchsorted(cdf, u, side="right")`` over the whole flat CDF (clipped to the last
    cell), from the row ends and the one row it falls in: the first row whose end exceeds
    ``u`` holds the first cell whose CDF does (the CDF never decreases)."""
    csum = lz[0]
    cdf = lz[1]
    row_end = lz[9]
    rows: int = row_end.size
    cols: int = csum.shape[1] - 1
    r = int(np.searchsorted(row_end, u, side="right"))
    if r >= rows:
        return rows * cols - 1
    _row(lz, r)
    c = int(np.searchsorted(cdf[r * cols : (r + 1) * cols], u, side="right"))
    return r * cols + min(c, cols - 1)


@numba.njit(cache=True, nogil=True)
def _branch_poses(
    nf: FloatArray, ni: IntArray, nodes: IntArray, rho: float, step: float
) -> FloatArray:
    """Poses every ~``step`` m along the edges into ``nodes`` (each edge's start excluded)."""
    total = 0
    for child in nodes:
        total += max(1, int(math.ceil(nf[F_LEN, child] / step)))
    out = np.empty((total, 3))
    j = 0
    for child in nodes:
        par = ni[I_PARENT, child]
        length = nf[F_LEN, child]
        m = max(1, int(math.ceil(length / step)))
        for k in range(1, m + 1):
            x, y, th = dubins_pose_at(
                nf[F_X, par],
                nf[F_Y, par],
                nf[F_TH, par],
                ni[I_WORD, child],
                nf[F_S1, child],
                nf[F_S2, child],
                nf[F_S3, child],
                rho,
                length * k / m,
            )
            out[j, 0] = x
            out[j, 1] = y
            out[j, 2] = th
            j += 1
    return out


def sweep_edge_cells(
    grid: Grid,
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    *,
    turn_radius_m: float,
    footprint_radius_m: float,
    max_length_m: float | None = None,
    arc_chord_m: float = 30.0,
) -> NDArray[np.bool_]:
    """Boolean mask of the cells a footprint sweeps along the shortest Dubins path from
    ``start`` to ``goal`` (cut at ``max_length_m``); the planner's sweep, for tests and plots."""
    word, s1, s2, s3 = dubins_shortest(*start, *goal, turn_radius_m)
    length = s1 + s2 + s3 if max_length_m is None else min(s1 + s2 + s3, max_length_m)
    rows, cols = grid.shape
    ivs = np.zeros((rows, MAX_IV_PER_ROW, 2), dtype=np.int64)
    cnt = np.zeros(rows, dtype=np.int64)
    e_rows = np.empty(rows, dtype=np.int64)
    e_iv = np.empty((rows * MAX_IV_PER_ROW, 2), dtype=np.int64)
    e_ptr = np.empty(rows + 1, dtype=np.int64)
    nr, _, _ = _sweep(
        float(start[0]),
        float(start[1]),
        float(start[2]),
        int(word),
        s1,
        s2,
        s3,
        length,
        float(turn_radius_m),
        float(arc_chord_m),
        float(footprint_radius_m),
        grid.origin_x_m,
        grid.origin_y_m,
        grid.cell_size_m,
        rows,
        cols,
        ivs,
        cnt,
        e_rows,
        e_iv,
        e_ptr,
    )
    mask = np.zeros(grid.shape, dtype=bool)
    for i in range(nr):
        for k in range(e_ptr[i], e_ptr[i + 1]):
            mask[e_rows[i], e_iv[k, 0] : e_iv[k, 1] + 1] = True
    return mask


# ---- the planner ------------------------------------------------------------------------------


@dataclass
class _Tree:
    nf: FloatArray
    ni: IntArray
    n: int
    rows_pool: IntArray
    iv_lo: IntArray
    iv_hi: IntArray
    iv_pool: IntArray
    pool_used: IntArray

    @classmethod
    def empty(cls, max_nodes: int, rows_cap: int, iv_cap: int) -> _Tree:
        return cls(
            np.zeros((12, max_nodes)),
            np.zeros((8, max_nodes), dtype=np.int64),
            0,
            np.zeros(rows_cap, dtype=np.int64),
            np.zeros(rows_cap, dtype=np.int64),
            np.zeros(rows_cap, dtype=np.int64),
            np.zeros((iv_cap, 2), dtype=np.int64),
            np.zeros(2, dtype=np.int64),
        )

    @property
    def pools(self) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        return (self.rows_pool, self.iv_lo, self.iv_hi, self.iv_pool)

    def grow_pools(self) -> None:
        def bigger(a: IntArray) -> IntArray:
            out = np.zeros((a.shape[0] * 2, *a.shape[1:]), dtype=a.dtype)
            out[: a.shape[0]] = a
            return out

        self.rows_pool = bigger(self.rows_pool)
        self.iv_lo = bigger(self.iv_lo)
        self.iv_hi = bigger(self.iv_hi)
        self.iv_pool = bigger(self.iv_pool)

    def branch(self, node: int) -> list[int]:
        """Node indices from the root to ``node``."""
        out = []
        while node >= 0:
            out.append(node)
            node = int(self.ni[I_PARENT, node])
        return out[::-1]


class IppWorkspace:
    """The buffers of a planner's prefix-sum pass on one grid: ``csum`` (rows, cols + 1) and
    ``cdf`` (rows * cols), float64 -- 50 MB on a 3.2 M-cell grid -- with the CDF's row ends and
    which plan made each row (``stamp``, ``gen``). They are only used inside
    :meth:`IppPlanner.plan`, so planners that plan one after the other (a controller's team)
    share one; planners that plan at the same time (threads) must not."""

    def __init__(self, grid: Grid) -> None:
        self.shape = grid.shape
        self.csum = np.empty((grid.rows, grid.cols + 1))
        self.cdf = np.empty(grid.rows * grid.cols)
        self.row_end = np.zeros(grid.rows)  # the sampling CDF at the end of each row
        self.stamp = np.zeros(grid.rows, dtype=np.int64)  # the plan each row was made for
        self.gen = np.zeros(1, dtype=np.int64)  # the plan being made


@dataclass
class IppPlanner:
    """The informative path planner of one UAV, holding its tree between cycles.

    grid : the mission grid (rewards are arrays on it). rng : the only source of randomness.
    workspace : the prefix-sum buffers (:class:`IppWorkspace`), shared by planners that plan
        in turn; None: its own.
    """

    grid: Grid
    rng: np.random.Generator
    params: IppParams = field(default_factory=IppParams)
    workspace: IppWorkspace | None = field(default=None, repr=False)
    _tree: _Tree | None = field(default=None, init=False, repr=False)
    _traj: FloatArray | None = field(default=None, init=False, repr=False)
    _traj_s: FloatArray | None = field(default=None, init=False, repr=False)
    _root_s: float = field(default=0.0, init=False, repr=False)
    _branch: list[int] = field(default_factory=list, init=False, repr=False)
    last_offtrack_m: float = field(default=0.0, init=False)
    """Distance of the last pose given from where the previous plan put the UAV [m]."""

    def __post_init__(self) -> None:
        rows = self.grid.rows
        self._scratch = (
            np.zeros((rows, MAX_IV_PER_ROW, 2), dtype=np.int64),
            np.zeros(rows, dtype=np.int64),
            np.empty(rows, dtype=np.int64),
            np.empty((rows * MAX_IV_PER_ROW, 2), dtype=np.int64),
            np.empty(rows + 1, dtype=np.int64),
            np.empty(4096, dtype=np.int64),
            np.empty((4096, 2), dtype=np.int64),
            np.empty((4096, 2), dtype=np.int64),
        )
        ws = self.workspace if self.workspace is not None else IppWorkspace(self.grid)
        if ws.shape != self.grid.shape:
            raise ValidationError(
                f"workspace of grid {ws.shape} != the planner's {self.grid.shape}"
            )
        self._ws = ws
        p = self.params
        self._geo = np.array(
            [
                self.grid.origin_x_m,
                self.grid.origin_y_m,
                self.grid.cell_size_m,
                p.turn_radius_m,
                p.arc_chord_m,
                p.footprint_radius_m,
                p.budget_m,
                p.budget_margin_m,
                p.prune_radius_m,
                p.prune_heading_rad,
                p.greedy_spread_rad / math.pi,
            ]
        )

    # ---- tree management ---------------------------------------------------------------------
    def _fresh(self, pose: tuple[float, float, float]) -> _Tree:
        p = self.params
        rows_per_edge = int((p.max_edge_m + 2 * p.footprint_radius_m) / self.grid.cell_size_m) + 2
        tree = _Tree.empty(p.max_nodes, 64 * rows_per_edge, 96 * rows_per_edge)
        tree.nf[F_X, 0], tree.nf[F_Y, 0], tree.nf[F_TH, 0] = pose
        tree.nf[F_COS, 0], tree.nf[F_SIN, 0] = math.cos(pose[2]), math.sin(pose[2])
        tree.ni[I_PARENT, 0] = -1
        tree.ni[I_ALIVE, 0] = 1
        tree.ni[I_OPEN, 0] = 1
        tree.n = 1
        return tree

    def _reroot(self, tree: _Tree, root: int) -> tuple[_Tree, int]:
        """Keep ``root`` and its subtree, compacted; returns the new tree and nodes kept.

        If the subtree holds more than ``recycle_keep`` nodes, the nodes whose subtree holds
        the least reward are dropped (a node's subtree value is never above its parent's, so
        what is kept is again a tree rooted at ``root``).
        """
        new = _Tree.empty(self.params.max_nodes, tree.rows_pool.size, tree.iv_pool.shape[0])
        n_new, rows_used, iv_used = _reroot_kernel(
            tree.nf,
            tree.ni,
            tree.n,
            root,
            self.params.recycle_keep,
            *tree.pools,
            new.nf,
            new.ni,
            *new.pools,
        )
        new.pool_used[:] = (rows_used, iv_used)
        new.n = int(n_new)
        return new, int(n_new)

    # ---- one planning cycle --------------------------------------------------------------------
    def _on_track(self, pose: tuple[float, float, float], flown_m: float) -> bool:
        """Whether ``pose`` is within ``max_offtrack_m`` of the old trajectory's point at
        ``flown_m`` (beyond its end: its last point)."""
        traj, s = self._traj, self._traj_s
        assert traj is not None and s is not None
        x = float(np.interp(flown_m, s, traj[:, 0]))
        y = float(np.interp(flown_m, s, traj[:, 1]))
        self.last_offtrack_m = math.hypot(pose[0] - x, pose[1] - y)
        return self.last_offtrack_m <= self.params.max_offtrack_m

    def plan(
        self,
        *,
        pose: tuple[float, float, float],
        reward: FloatArray | NDArray[np.float32],
        sampling_weights: FloatArray | None = None,
        flown_m: float | None = None,
        n_samples: int | None = None,
        should_stop: Callable[[], bool] | None = None,
        chunk: int = 50,
        recycle: bool = True,
        scale: RegionScale | None = None,
    ) -> IppPlan:
        """Grow (or recycle and grow) the tree and return its best branch.

        pose : the UAV's current ``(x_m, y_m, yaw_rad)``.
        reward : R_i(x, t) of this UAV (masked by its region where coordination applies).
        sampling_weights : where samples are drawn; defaults to ``reward``.
        flown_m : distance flown along the previous plan's trajectory since it was returned;
            None (or no previous plan) starts a fresh tree at ``pose``.
        n_samples : samples this cycle (default ``params.n_samples``); with ``should_stop``,
            the tree grows in chunks of ``chunk`` samples until it returns True (anytime).
        recycle : with ``flown_m``, keep the re-rooted subtree (default); False starts a fresh
            tree at the same root (what a planner without recycling would do).
        scale : the UAV's region factors (:class:`RegionScale`); ``reward`` is then the shared
            float32 map and the UAV's reward is ``scale.reward[labels] * reward``.
        """
        p = self.params
        if not all(math.isfinite(v) for v in pose):
            raise ValidationError(f"pose must be finite, got {pose}")
        ws = self._ws
        ws.gen[0] += 1  # a new plan: every row of the prefix sums is stale
        power = np.array([float(p.sampling_power)])
        if scale is not None:
            r32 = np.asarray(reward)
            if r32.shape != self.grid.shape or r32.dtype != np.float32:
                raise ValidationError(
                    f"with a region scale the reward must be float32 of the grid's shape "
                    f"{self.grid.shape}, got {r32.dtype} {r32.shape}"
                )
            if scale.labels.shape != self.grid.shape:
                raise ValidationError("region labels must match the grid")
            if sampling_weights is not None:
                raise ValidationError("give sampling weights or a region scale's, not both")
            lz: RowSums = (
                ws.csum, ws.cdf, ws.stamp, ws.gen, np.ascontiguousarray(r32),
                np.ascontiguousarray(scale.labels), np.ascontiguousarray(scale.reward),
                np.empty(0, np.float32) if scale.sampling is None else scale.sampling,
                power, ws.row_end,
            )  # fmt: skip
            # one read-only pass (the row ends of the sampling CDF, and the checks); the rows
            # of the prefix sums and the CDF are made when an edge or a sample first needs them
            bad_r, bad_w = _row_totals_scaled(*lz[4:8], float(power[0]), ws.row_end)
        else:
            reward = np.asarray(reward, dtype=np.float64)
            if reward.shape != self.grid.shape:
                raise ValidationError(f"reward shape {reward.shape} != grid {self.grid.shape}")
            weights = reward if sampling_weights is None else np.asarray(sampling_weights, float)
            if weights.shape != self.grid.shape:
                raise ValidationError("sampling weights must match the grid")
            bad_r, bad_w = _prefix_sums(
                np.ascontiguousarray(reward),
                np.ascontiguousarray(weights, dtype=np.float64),
                sampling_weights is None,
                float(p.sampling_power),
                ws.csum,
                ws.cdf,
            )
            ws.row_end[:] = ws.cdf.reshape(self.grid.shape)[:, -1]
            ws.stamp[:] = ws.gen[0]  # every row made
            lz = (
                ws.csum, ws.cdf, ws.stamp, ws.gen, np.empty((0, 0), np.float32),
                np.empty((0, 0), np.int32), np.empty(0, np.float32), np.empty(0, np.float32),
                power, ws.row_end,
            )  # fmt: skip
        if bad_r:
            raise ValidationError(f"reward must be finite and >= 0 ({bad_r} cells are not)")
        if bad_w:
            raise ValidationError(f"sampling weights must be finite and >= 0 ({bad_w} cells)")

        recycled = 0
        prefix = np.empty((0, 3))
        tree = self._tree
        if (
            tree is not None
            and flown_m is not None
            and self._traj is not None
            and self._branch
            and self._on_track(pose, float(flown_m))
        ):
            assert self._traj_s is not None
            target = float(flown_m) + p.commit_m
            costs = tree.nf[F_COST, self._branch] + self._root_s
            later = np.flatnonzero(costs >= target)
            if later.size and flown_m < self._traj_s[-1]:
                root = self._branch[int(later[0])]
                root_s = float(costs[int(later[0])])
                prefix = self._old_stretch(float(flown_m), root_s)
                tree, recycled = self._reroot(tree, root)
                if not recycle:  # rebuild from scratch at the same root (for comparisons)
                    tree.n, recycled = 1, 0
                    nr0 = int(tree.ni[I_NROWS, 0])
                    tree.pool_used[:] = (nr0, int(tree.iv_hi[nr0 - 1]) if nr0 else 0)
                sc = self._scratch
                _reevaluate_kernel(
                    tree.nf,
                    tree.ni,
                    tree.n,
                    tree.pools,
                    lz,
                    p.budget_m,
                    p.budget_margin_m,
                    sc[5],
                    sc[6],
                    sc[4],
                    sc[7],
                )
            else:
                tree = None
        else:
            tree = None
        if tree is None:
            tree = self._fresh(pose)

        counters = np.zeros(2, dtype=np.int64)
        n_before = tree.n
        default_n = p.n_samples_recycled if recycled else p.n_samples
        if should_stop is None:
            self._grow(tree, default_n if n_samples is None else int(n_samples), lz, counters)
        else:
            while not should_stop() and self._grow(tree, chunk, lz, counters):
                pass
        self._tree = tree
        return self._result(
            tree, prefix, recycled, int(counters[0]), int(counters[1]), tree.n - n_before
        )

    def _old_stretch(self, s0: float, s1: float) -> FloatArray:
        """Poses of the previous trajectory from arc length ``s0`` (interpolated) up to, not
        including, ``s1``."""
        assert self._traj is not None and self._traj_s is not None
        traj, ts = self._traj, self._traj_s
        i = int(np.searchsorted(ts, s0, side="right"))
        if i >= len(ts):
            return traj[-1:].copy()
        a, b = traj[i - 1], traj[i]
        f = (s0 - ts[i - 1]) / max(ts[i] - ts[i - 1], 1e-12)
        first = np.array([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), b[2]])
        later = traj[i:][ts[i:] < s1 - 1e-9]
        if f >= 1.0 - 1e-12:
            return later if len(later) else first[None, :]
        return np.concatenate([first[None, :], later])

    def _grow(self, tree: _Tree, n: int, csum: RowSums, counters: IntArray) -> bool:
        """Draw ``n`` samples into the tree; False when it cannot grow any more (every node
        closed, or ``max_nodes`` reached)."""
        p = self.params
        left = n
        while left > 0:
            uniforms = self.rng.random((left, 3))
            before = int(counters[0])
            res = _grow_kernel(
                left,
                uniforms,
                tree.nf,
                tree.ni,
                tree.n,
                tree.pools,
                tree.pool_used,
                csum,
                self._geo,
                self.grid.shape,
                p.max_edge_m,
                p.near_radius_m,
                p.max_near,
                self._scratch,
                counters,
                p.greedy_every,
                p.greedy_step_m,
                p.greedy_headings,
            )
            used = int(counters[0]) - before
            if res >= 0:
                tree.n = res
                return used == left
            tree.n = -res - 1  # a pool or the node array is full
            if tree.n >= p.max_nodes:
                return False
            tree.grow_pools()
            left -= max(used, 1)
        return True

    def _result(
        self, tree: _Tree, prefix: FloatArray, recycled: int, samples: int, edges: int, added: int
    ) -> IppPlan:
        p = self.params
        n = tree.n
        rew = np.where(tree.ni[I_ALIVE, :n] > 0, tree.nf[F_REW, :n], -np.inf)
        # best reward; among equals the cheapest
        best = int(np.lexsort((tree.nf[F_COST, :n], -rew))[0])
        branch = tree.branch(best)
        step = self.grid.cell_size_m
        pieces = [prefix, tree.nf[[F_X, F_Y, F_TH], branch[0]][None, :]]
        if len(branch) > 1:
            pieces.append(
                _branch_poses(
                    tree.nf, tree.ni, np.array(branch[1:], dtype=np.int64), p.turn_radius_m, step
                )
            )
        traj = np.concatenate(pieces)
        seg = np.hypot(np.diff(traj[:, 0]), np.diff(traj[:, 1]))
        traj_s = np.concatenate([[0.0], np.cumsum(seg)])
        length = float(traj_s[-1])
        n_wp = max(1, int(math.ceil(length / p.waypoint_spacing_m)))
        s_wp = np.linspace(0.0, length, n_wp + 1)[1:] if length > 0 else np.array([0.0])
        wps = np.stack(
            [np.interp(s_wp, traj_s, traj[:, 0]), np.interp(s_wp, traj_s, traj[:, 1])], axis=1
        )
        self._traj, self._traj_s = traj, traj_s
        self._root_s = float(traj_s[len(prefix)]) if len(prefix) else 0.0
        self._branch = branch
        stats = CycleStats(
            samples=samples,
            edges_evaluated=edges,
            nodes_added=added,
            tree_size=int(np.count_nonzero(tree.ni[I_ALIVE, :n])),
            nodes_recycled=recycled,
            best_reward=float(tree.nf[F_REW, best]),
            best_cost_m=float(tree.nf[F_COST, best]),
        )
        return IppPlan(traj, wps, float(tree.nf[F_REW, best]), length, stats)
