"""Shortest Dubins paths (Dubins 1957): closed forms, batched numba kernels and sampling.

Conventions. World frame: x east, y north [m]. A pose is ``(x_m, y_m, yaw_rad)``, the yaw
being the heading measured counter-clockwise from +x (east): 0 = east, pi/2 = north. A
vehicle moving forward at unit speed with turn radius rho [m] obeys
``x' = cos yaw, y' = sin yaw, |yaw'| <= 1 / rho``. Returned yaws are wrapped to [-pi, pi).

A Dubins path is one of six words of three segments, L (turn left, counter-clockwise), R
(turn right) or S (straight): LSL, LSR, RSL, RSR, RLR, LRL. Dubins showed that a shortest
path is always one of them; this module computes all six and keeps the shortest. Segment
lengths are arc lengths [m] (an arc of angle t on radius rho has length rho t), each in
[0, 2 pi rho) for arcs.

Construction (unit radius; lengths are scaled by rho at the end). The left and right turning
circles of a pose ``(p, yaw)`` have centres ``p + n_L`` and ``p - n_L``, with
``n_L = (-sin yaw, cos yaw)`` the unit normal to the left. Let ``c0`` be the centre of the
first circle (of the start) and ``c1`` that of the last (of the goal), ``v = c1 - c0``,
``D = |v|``, ``theta = atan2(v)``.

* LSL / RSR (outer tangent): the straight runs parallel to ``v``, so its heading is
  ``psi = theta`` and its length ``D``; the arcs turn the heading from the start yaw to
  ``psi`` and from ``psi`` to the goal yaw, in the circle's sense (mod 2 pi). When the two
  centres coincide the straight vanishes and ``psi`` is taken as the start yaw, so the path
  is a single arc.
* LSR / RSL (inner tangent, needs ``D >= 2``): leaving circle 0 and entering circle 1 along
  heading ``psi`` puts the tangent points at ``c0 -+ n_L(psi)`` and ``c1 +- n_L(psi)``, so
  ``v = s u(psi) +- 2 n_L(psi)``: ``s = sqrt(D^2 - 4)`` and ``psi = theta +- atan2(2, s)``
  (+ for LSR).
* RLR / LRL (needs ``D <= 4``): the middle circle, of the opposite sense, touches both and
  so has its centre at distance 2 from each: ``c0 + 2 u(theta -+ g)`` with
  ``g = acos(D / 4)`` (- for RLR). Of the two such circles this is the one whose middle arc,
  ``pi + 2 g``, exceeds pi; the other one never gives a shortest path (Dubins 1957). The
  arc on circle 0 ends where the middle circle touches it, at heading
  ``theta -+ g -+ pi/2``.

Numerics: arc angles within ``ANGLE_TOL_RAD`` of a full turn are rounding artefacts and are
taken as 0; inner tangents and the middle circle accept distances off by a relative 1e-9
(exact contact, e.g. a goal at exactly 2 rho, is kept). The end pose then differs from the
goal by at most about 1e-9 times the size of the problem.

Compiled API. These ``numba.njit`` functions take and return plain floats (no validation:
inputs must be finite and ``rho > 0``) and can be called from other numba code:

* :func:`dubins_shortest` ``(x0, y0, yaw0, x1, y1, yaw1, rho) -> (word, s1, s2, s3)``;
* :func:`dubins_pose_at` ``(x0, y0, yaw0, word, s1, s2, s3, rho, s) -> (x, y, yaw)``;
* :func:`dubins_sample_count` ``(length, step) -> M`` and
  :func:`dubins_sample` ``(x0, y0, yaw0, word, s1, s2, s3, rho, step, out) -> M``: poses
  every ``step`` along the path, and the end pose, written to ``out[:M]`` (an ``(>= M, 3)``
  float64 array).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.errors import ValidationError

__all__ = [
    "ANGLE_TOL_RAD",
    "DubinsPath",
    "Pose",
    "Word",
    "dubins_pose_at",
    "dubins_sample",
    "dubins_sample_count",
    "dubins_shortest",
    "path_lengths",
    "sample_paths",
    "shortest_path",
    "shortest_paths",
]

Pose = tuple[float, float, float]
"""``(x_m, y_m, yaw_rad)``; yaw counter-clockwise from east."""

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
ANGLE_TOL_RAD = 1e-9
"""An arc angle within this of 2 pi (or below 0) is a rounding artefact and becomes 0 [rad]."""
_COINCIDE = 1e-9  # circle centres closer than this (in units of rho) coincide
_CONTACT = 1e-9  # relative slack on the distances D >= 2 (inner tangent) and D <= 4 (CCC)
_SAMPLE_TOL = 1e-9  # a sample closer than this fraction of a step to the end is the end


class Word(IntEnum):
    """The six Dubins words (L = left turn, R = right turn, S = straight)."""

    LSL = 0
    LSR = 1
    RSL = 2
    RSR = 3
    RLR = 4
    LRL = 5


# turn sense of each segment of each word: +1 left (counter-clockwise), -1 right, 0 straight
_SENSE = np.array(
    [[1, 0, 1], [1, 0, -1], [-1, 0, 1], [-1, 0, -1], [-1, 1, -1], [1, -1, 1]], dtype=np.int64
)


# ---- compiled kernels -------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _mod2pi(a: float) -> float:
    """``a`` mod 2 pi in [0, 2 pi), with a near-full turn (a rounding artefact) taken as 0."""
    r = a - TWO_PI * math.floor(a / TWO_PI)
    if r >= TWO_PI - ANGLE_TOL_RAD or r < 0.0:
        return 0.0
    return r


@numba.njit(cache=True, nogil=True)
def _wrap(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return a - TWO_PI * math.floor((a + math.pi) / TWO_PI)


@numba.njit(cache=True, nogil=True)
def _shortest_unit(dx: float, dy: float, a: float, b: float) -> tuple[int, float, float, float]:
    """Shortest word and its segment lengths for unit radius, start at the origin with yaw
    ``a``, goal at ``(dx, dy)`` with yaw ``b`` (all in units of rho)."""
    sa = math.sin(a)
    ca = math.cos(a)
    sb = math.sin(b)
    cb = math.cos(b)
    # centres of the left / right circles of the start (l0, r0) and of the goal (l1, r1)
    l0x, l0y = -sa, ca
    r0x, r0y = sa, -ca
    l1x, l1y = dx - sb, dy + cb
    r1x, r1y = dx + sb, dy - cb

    best = np.inf
    word = -1
    b1 = 0.0
    b2 = 0.0
    b3 = 0.0

    # LSL and LRL share the left-left centre line; RSR and RLR the right-right one
    vx = l1x - l0x
    vy = l1y - l0y
    d_ll = math.sqrt(vx * vx + vy * vy)
    th_ll = math.atan2(vy, vx)
    if d_ll < _COINCIDE:  # one circle: a single arc (and a straight of rounding size)
        th_ll = a
    vx = r1x - r0x
    vy = r1y - r0y
    d_rr = math.sqrt(vx * vx + vy * vy)
    th_rr = math.atan2(vy, vx)
    if d_rr < _COINCIDE:  # one circle: a single arc (and a straight of rounding size)
        th_rr = a

    # LSL
    t = _mod2pi(th_ll - a)
    q = _mod2pi(b - th_ll)
    if t + d_ll + q < best:
        best = t + d_ll + q
        word, b1, b2, b3 = 0, t, d_ll, q
    # RSR
    t = _mod2pi(a - th_rr)
    q = _mod2pi(th_rr - b)
    if t + d_rr + q < best:
        best = t + d_rr + q
        word, b1, b2, b3 = 3, t, d_rr, q
    # LSR: left circle of the start to the right circle of the goal
    vx = r1x - l0x
    vy = r1y - l0y
    d2 = vx * vx + vy * vy
    if d2 >= 4.0 * (1.0 - _CONTACT):
        s = math.sqrt(max(d2 - 4.0, 0.0))
        psi = math.atan2(vy, vx) + math.atan2(2.0, s)
        t = _mod2pi(psi - a)
        q = _mod2pi(psi - b)
        if t + s + q < best:
            best = t + s + q
            word, b1, b2, b3 = 1, t, s, q
    # RSL
    vx = l1x - r0x
    vy = l1y - r0y
    d2 = vx * vx + vy * vy
    if d2 >= 4.0 * (1.0 - _CONTACT):
        s = math.sqrt(max(d2 - 4.0, 0.0))
        psi = math.atan2(vy, vx) - math.atan2(2.0, s)
        t = _mod2pi(a - psi)
        q = _mod2pi(b - psi)
        if t + s + q < best:
            best = t + s + q
            word, b1, b2, b3 = 2, t, s, q
    # RLR: middle (left) circle at c0 + 2 u(theta - g)
    if d_rr <= 4.0 * (1.0 + _CONTACT):
        g = math.acos(min(0.25 * d_rr, 1.0))
        h1 = th_rr - g - HALF_PI  # heading where the first arc meets the middle circle
        m = math.pi + 2.0 * g
        t = _mod2pi(a - h1)
        q = _mod2pi(h1 + m - b)
        if t + m + q < best:
            best = t + m + q
            word, b1, b2, b3 = 4, t, m, q
    # LRL: middle (right) circle at c0 + 2 u(theta + g)
    if d_ll <= 4.0 * (1.0 + _CONTACT):
        g = math.acos(min(0.25 * d_ll, 1.0))
        h1 = th_ll + g + HALF_PI
        m = math.pi + 2.0 * g
        t = _mod2pi(h1 - a)
        q = _mod2pi(b - (h1 - m))
        if t + m + q < best:
            best = t + m + q
            word, b1, b2, b3 = 5, t, m, q
    return word, b1, b2, b3


@numba.njit(cache=True, nogil=True)
def dubins_shortest(
    x0: float, y0: float, yaw0: float, x1: float, y1: float, yaw1: float, rho: float
) -> tuple[int, float, float, float]:
    """Shortest Dubins path between two poses (compiled API, no validation).

    Returns ``(word, s1, s2, s3)``: the :class:`Word` value and the three segment lengths
    [m]. ``word`` is -1 only for non-finite input.
    """
    w, t, s, q = _shortest_unit((x1 - x0) / rho, (y1 - y0) / rho, yaw0, yaw1)
    return w, t * rho, s * rho, q * rho


@numba.njit(cache=True, nogil=True)
def _advance(
    x: float, y: float, yaw: float, sense: int, length: float, rho: float
) -> tuple[float, float, float]:
    """Pose after ``length`` [m] of a segment of turn ``sense`` (+1 L, -1 R, 0 S)."""
    if sense == 0:
        return x + length * math.cos(yaw), y + length * math.sin(yaw), yaw
    half = 0.5 * length / rho
    chord = 2.0 * rho * math.sin(half)  # the chord of the arc, at the mean heading
    mid = yaw + sense * half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), yaw + 2.0 * sense * half


@numba.njit(cache=True, nogil=True)
def dubins_pose_at(
    x0: float,
    y0: float,
    yaw0: float,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    rho: float,
    s: float,
) -> tuple[float, float, float]:
    """Pose at arc length ``s`` [m] (clamped to [0, s1 + s2 + s3]) along a Dubins path
    (compiled API, no validation). The yaw is wrapped to [-pi, pi)."""
    segs = (s1, s2, s3)
    s = min(max(s, 0.0), s1 + s2 + s3)
    x, y, yaw = x0, y0, yaw0
    for i in range(3):
        seg = segs[i]
        if s <= seg or i == 2:
            x, y, yaw = _advance(x, y, yaw, _SENSE[word, i], min(s, seg), rho)
            break
        x, y, yaw = _advance(x, y, yaw, _SENSE[word, i], seg, rho)
        s -= seg
    return x, y, _wrap(yaw)


@numba.njit(cache=True, nogil=True)
def dubins_sample_count(length: float, step: float) -> int:
    """Number of poses :func:`dubins_sample` writes: one at every ``k step < length`` (a
    sample within 1e-9 step of the end is dropped), then the end pose (compiled API)."""
    limit = length - _SAMPLE_TOL * step
    if limit <= 0.0:
        return 1
    n = math.ceil(limit / step)
    while n > 0 and (n - 1) * step >= limit:
        n -= 1
    while n * step < limit:
        n += 1
    return n + 1


@numba.njit(cache=True, nogil=True)
def dubins_sample(
    x0: float,
    y0: float,
    yaw0: float,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    rho: float,
    step: float,
    out: NDArray[np.float64],
) -> int:
    """Poses at arc lengths ``0, step, 2 step, ...`` and the end pose, written to ``out``
    (``(>= M, 3)``, M from :func:`dubins_sample_count`); returns M (compiled API, no
    validation). Each pose is computed from the start of its segment, so errors do not
    accumulate along the path. Yaws are wrapped to [-pi, pi)."""
    segs = (s1, s2, s3)
    n_total = dubins_sample_count(s1 + s2 + s3, step)
    n_reg = n_total - 1
    k = 0
    x, y, yaw = x0, y0, yaw0
    base = 0.0
    for i in range(3):
        seg = segs[i]
        sense = _SENSE[word, i]
        end = base + seg
        while k < n_reg and (k * step <= end or i == 2):
            xs, ys, ys_yaw = _advance(x, y, yaw, sense, max(k * step - base, 0.0), rho)
            out[k, 0] = xs
            out[k, 1] = ys
            out[k, 2] = _wrap(ys_yaw)
            k += 1
        x, y, yaw = _advance(x, y, yaw, sense, seg, rho)
        base = end
    out[n_reg, 0] = x
    out[n_reg, 1] = y
    out[n_reg, 2] = _wrap(yaw)
    return n_total


@numba.njit(cache=True, nogil=True)
def _shortest_batch(
    starts: NDArray[np.float64],
    goals: NDArray[np.float64],
    rho: float,
    lengths: NDArray[np.float64],
    words: NDArray[np.int8],
    segments: NDArray[np.float64],
) -> None:
    for i in range(starts.shape[0]):
        w, s1, s2, s3 = dubins_shortest(
            starts[i, 0], starts[i, 1], starts[i, 2], goals[i, 0], goals[i, 1], goals[i, 2], rho
        )
        words[i] = w
        segments[i, 0] = s1
        segments[i, 1] = s2
        segments[i, 2] = s3
        lengths[i] = s1 + s2 + s3


@numba.njit(cache=True, nogil=True)
def _lengths_batch(
    starts: NDArray[np.float64], goals: NDArray[np.float64], rho: float, out: NDArray[np.float64]
) -> None:
    for i in range(starts.shape[0]):
        _, s1, s2, s3 = dubins_shortest(
            starts[i, 0], starts[i, 1], starts[i, 2], goals[i, 0], goals[i, 1], goals[i, 2], rho
        )
        out[i] = s1 + s2 + s3  # summed as in shortest_paths, so both agree to the last bit


@numba.njit(cache=True, nogil=True)
def _poses_at_batch(
    x0: float,
    y0: float,
    yaw0: float,
    word: int,
    s1: float,
    s2: float,
    s3: float,
    rho: float,
    s: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    for i in range(s.size):
        x, y, yaw = dubins_pose_at(x0, y0, yaw0, word, s1, s2, s3, rho, s[i])
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = yaw


@numba.njit(cache=True, nogil=True)
def _sample_offsets(segments: NDArray[np.float64], step: float, drop_end: int) -> NDArray[np.int64]:
    n = segments.shape[0]
    offsets = np.empty(n + 1, dtype=np.int64)
    offsets[0] = 0
    for i in range(n):
        m = dubins_sample_count(segments[i, 0] + segments[i, 1] + segments[i, 2], step)
        offsets[i + 1] = offsets[i] + m - drop_end
    return offsets


@numba.njit(cache=True, nogil=True)
def _sample_batch(
    starts: NDArray[np.float64],
    words: NDArray[np.int8],
    segments: NDArray[np.float64],
    rho: float,
    step: float,
    offsets: NDArray[np.int64],
    out: NDArray[np.float64],
) -> None:
    """Path i fills ``out[offsets[i]:]``; without end poses, its end lands on the first row of
    path i + 1, which is written afterwards (``out`` has one spare row for the last path)."""
    for i in range(starts.shape[0]):
        dubins_sample(
            starts[i, 0],
            starts[i, 1],
            starts[i, 2],
            words[i],
            segments[i, 0],
            segments[i, 1],
            segments[i, 2],
            rho,
            step,
            out[offsets[i] :],
        )


# ---- validation ---------------------------------------------------------------------------


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValidationError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValidationError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _radius(turn_radius_m: float) -> float:
    return _positive("turn_radius_m", turn_radius_m)


def _pose(name: str, pose: Pose | ArrayLike) -> Pose:
    try:
        x, y, yaw = (float(v) for v in pose)  # type: ignore[union-attr, arg-type]
    except (TypeError, ValueError):
        raise ValidationError(f"{name} must be a pose (x_m, y_m, yaw_rad), got {pose!r}") from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
        raise ValidationError(f"{name} must be finite, got {(x, y, yaw)}")
    return x, y, yaw


def _poses(name: str, poses: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise ValidationError(f"{name} must be an (N, 3) array of poses, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValidationError(f"{name} must be finite (no NaN or inf)")
    return arr


def _pose_pairs(
    starts: ArrayLike, goals: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    s = _poses("starts", starts)
    g = _poses("goals", goals)
    ns = s.shape[0] if s.ndim == 2 else 1
    ng = g.shape[0] if g.ndim == 2 else 1
    if ns != ng and 1 not in (ns, ng):
        raise ValidationError(f"starts {s.shape} and goals {g.shape} differ in length")
    n = max(ns, ng)
    s = np.ascontiguousarray(np.broadcast_to(s, (n, 3)))
    g = np.ascontiguousarray(np.broadcast_to(g, (n, 3)))
    return s, g


def _step(step_m: float) -> float:
    return _positive("step_m", step_m)


# ---- public API ---------------------------------------------------------------------------


@dataclass(frozen=True)
class DubinsPath:
    """A Dubins path: three segments of fixed turn sense after a start pose.

    start : ``(x_m, y_m, yaw_rad)`` where the path begins (yaw counter-clockwise from east).
    word : which of the six words; segment i turns as letter i of its name.
    segments_m : arc lengths of the three segments [m], each >= 0.
    turn_radius_m : rho, the radius of every turn [m].
    """

    start: Pose
    word: Word
    segments_m: tuple[float, float, float]
    turn_radius_m: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _pose("start", self.start))
        try:
            object.__setattr__(self, "word", Word(self.word))
        except ValueError:
            raise ValidationError(f"word must be a Word (0..5), got {self.word!r}") from None
        segs = tuple(float(v) for v in self.segments_m)
        if len(segs) != 3 or not all(math.isfinite(v) and v >= 0.0 for v in segs):
            raise ValidationError(
                f"segments_m must be three finite lengths >= 0, got {self.segments_m!r}"
            )
        object.__setattr__(self, "segments_m", segs)
        object.__setattr__(self, "turn_radius_m", _radius(self.turn_radius_m))

    @property
    def length_m(self) -> float:
        """Total length [m]."""
        s1, s2, s3 = self.segments_m
        return s1 + s2 + s3

    @property
    def end(self) -> Pose:
        """The pose where the path ends (yaw wrapped to [-pi, pi))."""
        x, y, yaw = dubins_pose_at(
            *self.start, int(self.word), *self.segments_m, self.turn_radius_m, self.length_m
        )
        return float(x), float(y), float(yaw)

    def pose_at(self, s_m: float | ArrayLike) -> NDArray[np.float64]:
        """Pose(s) at arc length(s) ``s_m`` [m], clamped to [0, length].

        Returns shape ``(3,)`` for a scalar, ``s.shape + (3,)`` for an array; columns
        ``x_m, y_m, yaw_rad`` (yaw wrapped to [-pi, pi)).
        """
        s = np.asarray(s_m, dtype=np.float64)
        if np.isnan(s).any():
            raise ValidationError("s_m must not be NaN")
        flat = np.ascontiguousarray(s.ravel())
        out = np.empty((flat.size, 3), dtype=np.float64)
        _poses_at_batch(
            *self.start, int(self.word), *self.segments_m, self.turn_radius_m, flat, out
        )
        return out.reshape((*s.shape, 3))

    def sample(self, step_m: float, *, include_end: bool = True) -> NDArray[np.float64]:
        """Poses every ``step_m`` [m] from the start, then the end pose: ``(M, 3)``.

        Consecutive poses are ``step_m`` apart along the path except the last gap, which is
        in (0, step_m]. With ``include_end=False`` the end pose is left out (to chain paths
        without repeating the joint); a zero-length path then gives no pose.
        """
        step = _step(step_m)
        m = dubins_sample_count(self.length_m, step)
        out = np.empty((m, 3), dtype=np.float64)
        dubins_sample(*self.start, int(self.word), *self.segments_m, self.turn_radius_m, step, out)
        return out if include_end else out[:-1]

    def truncated(self, max_length_m: float) -> DubinsPath:
        """The first ``max_length_m`` [m] of the path (the whole path if it is shorter)."""
        limit = float(max_length_m)
        if not (limit >= 0.0):
            raise ValidationError(f"max_length_m must be >= 0, got {max_length_m!r}")
        cut = []
        for seg in self.segments_m:
            take = min(seg, limit)
            cut.append(take)
            limit -= take
        return DubinsPath(self.start, self.word, (cut[0], cut[1], cut[2]), self.turn_radius_m)


def shortest_path(
    start: Pose | ArrayLike, goal: Pose | ArrayLike, *, turn_radius_m: float
) -> DubinsPath:
    """The shortest path from ``start`` to ``goal`` (poses ``(x_m, y_m, yaw_rad)``) for a
    forward-only vehicle of minimum turn radius ``turn_radius_m`` [m].

    ``start == goal`` gives a path of length 0.
    """
    rho = _radius(turn_radius_m)
    s = _pose("start", start)
    g = _pose("goal", goal)
    w, s1, s2, s3 = dubins_shortest(s[0], s[1], s[2], g[0], g[1], g[2], rho)
    return DubinsPath(s, Word(w), (s1, s2, s3), rho)


def shortest_paths(
    starts: ArrayLike, goals: ArrayLike, *, turn_radius_m: float
) -> tuple[NDArray[np.float64], NDArray[np.int8], NDArray[np.float64]]:
    """Shortest paths for N pose pairs in one compiled loop.

    ``starts`` and ``goals`` are ``(N, 3)`` arrays of poses; either may be a single pose
    (``(3,)`` or ``(1, 3)``), used for every pair. Returns ``lengths_m (N,)``, ``words (N,)`` (int8
    :class:`Word` values) and ``segments_m (N, 3)``.
    """
    rho = _radius(turn_radius_m)
    s, g = _pose_pairs(starts, goals)
    n = s.shape[0]
    lengths = np.empty(n, dtype=np.float64)
    words = np.empty(n, dtype=np.int8)
    segments = np.empty((n, 3), dtype=np.float64)
    _shortest_batch(s, g, rho, lengths, words, segments)
    return lengths, words, segments


def path_lengths(
    starts: ArrayLike, goals: ArrayLike, *, turn_radius_m: float
) -> NDArray[np.float64]:
    """Lengths [m] of the shortest paths for N pose pairs (as :func:`shortest_paths`)."""
    rho = _radius(turn_radius_m)
    s, g = _pose_pairs(starts, goals)
    out = np.empty(s.shape[0], dtype=np.float64)
    _lengths_batch(s, g, rho, out)
    return out


def sample_paths(
    starts: ArrayLike,
    words: ArrayLike,
    segments_m: ArrayLike,
    *,
    turn_radius_m: float,
    step_m: float,
    include_end: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Sample N paths every ``step_m`` [m] into one packed array.

    Returns ``poses (M_total, 3)`` and ``offsets (N + 1,)``: the poses of path i are
    ``poses[offsets[i]:offsets[i + 1]]``, exactly what :meth:`DubinsPath.sample` gives
    for it (with the same ``include_end``).
    """
    rho = _radius(turn_radius_m)
    step = _step(step_m)
    s = _poses("starts", starts)
    if s.ndim == 1:
        s = s[None, :]
    s = np.ascontiguousarray(s)
    w = np.asarray(words)
    if w.shape != (s.shape[0],) or not np.issubdtype(w.dtype, np.integer):
        raise ValidationError(f"words must be ({s.shape[0]},) integers, got {w.shape} {w.dtype}")
    if w.size and (w.min() < 0 or w.max() > 5):
        raise ValidationError("words must be Word values in 0..5")
    seg = np.ascontiguousarray(segments_m, dtype=np.float64)
    if seg.shape != (s.shape[0], 3):
        raise ValidationError(f"segments_m must be ({s.shape[0]}, 3), got {seg.shape}")
    if not (np.isfinite(seg).all() and (seg >= 0.0).all()):
        raise ValidationError("segments_m must be finite and >= 0")
    drop = 0 if include_end else 1
    offsets = _sample_offsets(seg, step, drop)
    total = int(offsets[-1])
    out = np.empty((total + drop, 3), dtype=np.float64)
    _sample_batch(s, w.astype(np.int8), seg, rho, step, offsets, out)
    return out[:total], offsets
