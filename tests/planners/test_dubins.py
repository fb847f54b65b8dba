"""Dubins paths: end poses, curvature bound, optimality against an independent shooting
search, batched == scalar, sampling, truncation, analytic cases and input errors."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planners.dubins import (
    DubinsPath,
    Word,
    dubins_pose_at,
    dubins_shortest,
    path_lengths,
    sample_paths,
    shortest_path,
    shortest_paths,
)
from planners.errors import ValidationError

TAU = 2.0 * math.pi


def angle_diff(a: float | np.ndarray, b: float | np.ndarray) -> np.ndarray:
    """a - b wrapped to [-pi, pi)."""
    return np.asarray((np.asarray(a) - b + math.pi) % TAU - math.pi)


def assert_reaches(path: DubinsPath, goal: tuple[float, float, float]) -> None:
    scale = max(path.turn_radius_m, math.dist(path.start[:2], goal[:2]))
    end = path.pose_at(path.length_m)
    assert math.dist(end[:2], goal[:2]) <= 1e-6 * scale, (path, goal, end)
    assert abs(float(angle_diff(end[2], goal[2]))) <= 1e-6, (path, goal, end)
    assert np.allclose(end, path.end)


def random_pairs(
    rng: np.random.Generator, n: int, spread_m: float
) -> tuple[np.ndarray, np.ndarray]:
    starts = np.column_stack([rng.uniform(-spread_m, spread_m, (n, 2)), rng.uniform(-7, 7, n)])
    goals = np.column_stack([rng.uniform(-spread_m, spread_m, (n, 2)), rng.uniform(-7, 7, n)])
    return starts, goals


coord = st.floats(-1000.0, 1000.0, allow_nan=False)
yaw = st.floats(-20.0, 20.0, allow_nan=False)
radius = st.floats(1e-2, 1e3, allow_nan=False)
pose = st.tuples(coord, coord, yaw)


# ---- invariants -------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(start=pose, goal=pose, rho=radius)
def test_end_pose_is_the_goal_and_length_beats_the_crow(
    start: tuple[float, float, float], goal: tuple[float, float, float], rho: float
) -> None:
    path = shortest_path(start, goal, turn_radius_m=rho)
    assert_reaches(path, goal)
    crow = math.dist(start[:2], goal[:2])
    # the documented slack: contacts and coincidences within ~1e-9 of the scale are snapped
    assert path.length_m >= crow - 1e-8 * max(rho, crow)
    for i, seg in enumerate(path.segments_m):
        assert seg >= 0.0
        if path.word.name[i] != "S":
            assert seg < TAU * rho


def test_end_pose_is_the_goal_for_every_word() -> None:
    rng = np.random.default_rng(1)
    seen = set()
    for rho, spread in ((1.0, 3.0), (1.0, 30.0), (25.0, 100.0), (0.5, 500.0)):
        starts, goals = random_pairs(rng, 400, spread)
        for s, g in zip(starts, goals, strict=True):
            path = shortest_path(s, g, turn_radius_m=rho)
            assert_reaches(path, tuple(g))
            seen.add(path.word)
    assert seen == set(Word)


@settings(max_examples=60, deadline=None)
@given(start=pose, goal=pose, rho=st.floats(0.5, 200.0))
def test_curvature_bound_and_continuity(
    start: tuple[float, float, float], goal: tuple[float, float, float], rho: float
) -> None:
    path = shortest_path(start, goal, turn_radius_m=rho)
    step = 0.05 * rho
    pts = path.sample(step)
    if len(pts) == 1:  # only the end: the path is (within rounding) a point
        assert path.length_m <= 1e-9 * step
        return
    assert np.allclose(pts[0], path.pose_at(0.0)) and np.allclose(pts[-1], path.end)
    ds = np.hypot(*np.diff(pts[:, :2], axis=0).T)
    assert (ds <= step * (1 + 1e-9) + 1e-9).all()  # chords: never longer than the arc
    arc = np.full(len(pts) - 1, step)
    arc[-1] = path.length_m - step * (len(pts) - 2)  # the last gap is what is left
    dyaw = np.abs(angle_diff(pts[1:, 2], pts[:-1, 2]))
    assert (dyaw <= arc / rho * (1 + 1e-9) + 1e-9).all()


# ---- optimality against an independent search ---------------------------------------------


Residual = Callable[[np.ndarray], np.ndarray]


def _centre(z: np.ndarray | complex, h: np.ndarray | float, sense: int, rho: float) -> np.ndarray:
    """Centre of the turning circle of sense +1 (left) / -1 (right), complex positions."""
    return np.asarray(z + sense * 1j * rho * np.exp(1j * np.asarray(h)))


def _bisect(f: Residual, lo: np.ndarray, hi: np.ndarray, iters: int = 60) -> np.ndarray:
    flo = f(lo)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        left = np.sign(fm) == np.sign(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return np.asarray(0.5 * (lo + hi))


def _wrap0(x: np.ndarray) -> np.ndarray:
    r = np.mod(x, TAU)
    return np.where(r > TAU - 1e-7, 0.0, r)


def _shoot_word(
    word: str, z0: complex, a: float, z1: complex, b: float, rho: float, t: np.ndarray
) -> np.ndarray:
    """Lengths of every path of ``word`` found by shooting on the first arc angle (grid
    ``t``), +inf for candidates that do not land on the goal."""
    k1, k3 = (1 if word[0] == "L" else -1), (1 if word[2] == "L" else -1)
    k2 = -k1  # turn sense of a middle arc
    c0 = complex(_centre(z0, a, k1, rho))
    cg = complex(_centre(z1, b, k3, rho))

    def after_first(tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return c0 + (z0 - c0) * np.exp(1j * k1 * tt), a + k1 * tt

    def tangency(tt: np.ndarray) -> np.ndarray:  # CSC: the goal circle touches the line
        p, h = after_first(tt)
        return np.asarray(np.imag(np.exp(-1j * h) * (cg - p)) - k3 * rho)

    def contact(tt: np.ndarray) -> np.ndarray:  # CCC: the middle circle touches the goal's
        p, h = after_first(tt)
        return np.abs(_centre(p, h, k2, rho) - cg) - 2 * rho

    f = tangency if word[1] == "S" else contact
    ft = f(t)
    idx = np.nonzero(np.sign(ft[:-1]) != np.sign(ft[1:]))[0]
    roots = _bisect(f, t[idx], t[idx + 1])
    p, h = after_first(roots)
    if word[1] == "S":
        u = np.exp(1j * h)
        s = np.real(np.conj(u) * (cg - p))
        tangent = p + s * u
        q = _wrap0(k3 * (b - h))
        end = cg + (tangent - cg) * np.exp(1j * k3 * q)
        lengths = rho * roots + s + rho * q
        ok = s >= -1e-9 * rho
    else:
        c1 = _centre(p, h, k2, rho)
        joint = 0.5 * (c1 + cg)
        m = _wrap0(k2 * (np.angle(joint - c1) - np.angle(p - c1)))
        q = _wrap0(k3 * (b - (h + k2 * m)))
        z2 = c1 + (p - c1) * np.exp(1j * k2 * m)
        end = cg + (z2 - cg) * np.exp(1j * k3 * q)
        lengths = rho * (roots + m + q)
        ok = np.abs(z2 - joint) <= 1e-6 * rho
    ok &= np.abs(end - z1) <= 1e-6 * max(rho, abs(z1 - z0))
    return np.where(ok, lengths, np.inf)


def brute_force_length(
    start: np.ndarray, goal: np.ndarray, rho: float, grid: int = 4097
) -> tuple[float, str]:
    """Shortest length over the six words by shooting on the first arc angle t.

    For each t the pose after the first arc is rotated about the start circle (complex
    numbers). A CSC word closes when the goal circle is tangent to the straight line from
    there: the signed offset of its centre from the line is +-rho. A CCC word closes when
    the middle circle (tangent to the first) has its centre 2 rho from the goal circle's;
    both middle circles count, not only the one the closed form keeps. Roots are bracketed
    on a grid of t and bisected; every candidate is then flown segment by segment and kept
    only if it lands on the goal.
    """
    z0, a = complex(start[0], start[1]), float(start[2])
    z1, b = complex(goal[0], goal[1]), float(goal[2])
    t = np.linspace(0.0, TAU, grid)
    best, best_word = math.inf, ""
    for word in ("LSL", "LSR", "RSL", "RSR", "RLR", "LRL"):
        lengths = _shoot_word(word, z0, a, z1, b, rho, t)
        if lengths.size and lengths.min() < best:
            best, best_word = float(lengths.min()), word
    return best, best_word


def test_shortest_matches_an_independent_shooting_search() -> None:
    rng = np.random.default_rng(7)
    cases = []
    for rho, spread, n in ((1.0, 2.0, 120), (1.0, 6.0, 120), (10.0, 200.0, 60)):
        starts, goals = random_pairs(rng, n, spread)
        cases += [(s, g, rho) for s, g in zip(starts, goals, strict=True)]
    words_seen = set()
    for s, g, rho in cases:
        ours = shortest_path(s, g, turn_radius_m=rho)
        ref, ref_word = brute_force_length(s, g, rho)
        assert ours.length_m == pytest.approx(ref, rel=1e-7, abs=1e-7 * rho), (s, g, ref_word)
        words_seen.add(ref_word)
    assert len(words_seen) == 6


# ---- batched API ----------------------------------------------------------------------------


def test_batched_equals_scalar() -> None:
    rng = np.random.default_rng(3)
    starts, goals = random_pairs(rng, 500, 40.0)
    rho = 7.5
    lengths, words, segments = shortest_paths(starts, goals, turn_radius_m=rho)
    assert lengths.dtype == np.float64 and words.dtype == np.int8 and segments.shape == (500, 3)
    assert np.array_equal(path_lengths(starts, goals, turn_radius_m=rho), lengths)
    for i in range(len(starts)):
        p = shortest_path(starts[i], goals[i], turn_radius_m=rho)
        assert p.word == words[i]
        assert p.segments_m == tuple(segments[i])
        assert p.length_m == pytest.approx(lengths[i], rel=1e-15)
        (x0, y0, a0), (x1, y1, a1) = starts[i], goals[i]
        w, s1, s2, s3 = dubins_shortest(x0, y0, a0, x1, y1, a1, rho)
        assert (w, s1, s2, s3) == (words[i], *segments[i])
    # one start broadcast against many goals
    l_one = path_lengths(starts[0], goals, turn_radius_m=rho)
    assert np.array_equal(
        l_one, path_lengths(np.tile(starts[0], (500, 1)), goals, turn_radius_m=rho)
    )
    empty = shortest_paths(np.empty((0, 3)), np.empty((0, 3)), turn_radius_m=rho)
    assert [a.shape[0] for a in empty] == [0, 0, 0]


@pytest.mark.parametrize("include_end", [True, False])
def test_sample_paths_packs_what_each_path_samples(include_end: bool) -> None:
    rng = np.random.default_rng(4)
    starts, goals = random_pairs(rng, 50, 60.0)
    goals[3] = starts[3]  # a zero-length path
    rho, step = 8.0, 10.0
    _, words, segments = shortest_paths(starts, goals, turn_radius_m=rho)
    poses, offsets = sample_paths(
        starts, words, segments, turn_radius_m=rho, step_m=step, include_end=include_end
    )
    assert offsets[0] == 0 and offsets[-1] == len(poses) and len(offsets) == 51
    for i in range(50):
        p = DubinsPath(tuple(starts[i]), Word(words[i]), tuple(segments[i]), rho)
        assert np.array_equal(
            poses[offsets[i] : offsets[i + 1]], p.sample(step, include_end=include_end)
        )
    assert offsets[4] - offsets[3] == (1 if include_end else 0)


# ---- sampling, poses and truncation ---------------------------------------------------------


def test_sample_includes_start_and_end_and_spacing() -> None:
    path = shortest_path((1.0, 2.0, 0.5), (60.0, -30.0, -2.0), turn_radius_m=9.0)
    for step in (10.0, 7.3, path.length_m / 4, path.length_m * 2):
        pts = path.sample(step)
        assert np.allclose(pts[0], (1.0, 2.0, 0.5))
        assert np.allclose(pts[-1], path.end)
        k = np.arange(len(pts) - 1) * step
        assert np.allclose(pts[:-1], path.pose_at(k), atol=1e-12)
        assert 0 < path.length_m - k[-1] <= step * (1 + 1e-9)
        assert np.array_equal(path.sample(step, include_end=False), pts[:-1])
    # a step dividing the length exactly does not repeat the end
    straight = shortest_path((0, 0, 0), (30, 0, 0), turn_radius_m=1)
    assert np.allclose(straight.sample(10.0)[:, 0], [0, 10, 20, 30])
    zero = shortest_path((5, 5, 1), (5, 5, 1), turn_radius_m=1)
    assert np.allclose(zero.sample(1.0), [(5, 5, 1)])
    assert zero.sample(1.0, include_end=False).shape == (0, 3)


def test_pose_at_shapes_clamps_and_matches_the_compiled_helper() -> None:
    path = shortest_path((0, 0, 0), (-5, 12, 2.5), turn_radius_m=3.0)
    assert path.pose_at(1.0).shape == (3,)
    assert path.pose_at(np.zeros((4, 2))).shape == (4, 2, 3)
    assert np.allclose(path.pose_at(-5.0), (0, 0, 0))
    assert np.allclose(path.pose_at(path.length_m + 5.0), path.end)
    s = 0.37 * path.length_m
    assert np.allclose(
        path.pose_at(s),
        dubins_pose_at(*path.start, int(path.word), *path.segments_m, path.turn_radius_m, s),
    )


@settings(max_examples=100, deadline=None)
@given(start=pose, goal=pose, rho=st.floats(0.1, 100.0), frac=st.floats(0.0, 1.2))
def test_truncated_is_a_prefix(
    start: tuple[float, float, float], goal: tuple[float, float, float], rho: float, frac: float
) -> None:
    path = shortest_path(start, goal, turn_radius_m=rho)
    cut = path.truncated(frac * path.length_m)
    assert cut.word == path.word and cut.start == path.start
    assert cut.length_m == pytest.approx(min(frac, 1.0) * path.length_m, rel=1e-12, abs=1e-12)
    s = np.linspace(0.0, cut.length_m, 7)
    scale = max(rho, path.length_m)
    assert np.allclose(cut.pose_at(s)[:, :2], path.pose_at(s)[:, :2], atol=1e-9 * scale)
    assert np.allclose(angle_diff(cut.pose_at(s)[:, 2], path.pose_at(s)[:, 2]), 0, atol=1e-9)


# ---- analytic and edge cases ----------------------------------------------------------------


def test_straight_line_along_the_heading() -> None:
    yaw = 0.7
    d = 123.4
    goal = (d * math.cos(yaw), d * math.sin(yaw), yaw)
    path = shortest_path((0.0, 0.0, yaw), goal, turn_radius_m=5.0)
    assert path.word in (Word.LSL, Word.RSR)
    assert path.segments_m[0] == 0.0 and path.segments_m[2] == 0.0
    assert path.length_m == pytest.approx(d, rel=1e-12)


@pytest.mark.parametrize("rho", [0.3, 1.0, 42.0])
def test_u_turn_at_two_radii(rho: float) -> None:
    left = shortest_path((0.0, 0.0, 0.0), (0.0, 2 * rho, math.pi), turn_radius_m=rho)
    right = shortest_path((0.0, 0.0, 0.0), (0.0, -2 * rho, math.pi), turn_radius_m=rho)
    for path in (left, right):
        assert path.length_m == pytest.approx(math.pi * rho, rel=1e-12)
        assert path.segments_m[1] == pytest.approx(0.0, abs=1e-12 * rho)  # one arc of pi rho
    assert left.word == Word.LSL and right.word == Word.RSR


def test_start_equals_goal_is_length_zero() -> None:
    for yaw in (0.0, 1.0, -3.0, math.pi, 10.0):
        path = shortest_path((3.0, -4.0, yaw), (3.0, -4.0, yaw + TAU), turn_radius_m=2.0)
        assert path.length_m == 0.0 and path.segments_m == (0.0, 0.0, 0.0)
        assert_reaches(path, (3.0, -4.0, yaw))


def test_single_arcs_do_not_become_full_circles() -> None:
    rho = 4.0
    for angle in (1e-12, 1e-6, 0.5, math.pi, 5.0, TAU - 1e-6):
        for sense in (1, -1):
            goal = (rho * math.sin(angle), sense * rho * (1 - math.cos(angle)), sense * angle)
            path = shortest_path((0.0, 0.0, 0.0), goal, turn_radius_m=rho)
            assert path.length_m == pytest.approx(rho * angle, rel=1e-6, abs=1e-9)
            assert_reaches(path, goal)


def test_contact_cases_at_two_and_four_radii() -> None:
    rho = 3.0
    # S-bend with the two circles touching (D = 2 rho between centres): LSR with no straight
    goal = (2 * rho, 2 * rho, 0.0)
    path = shortest_path((0.0, 0.0, 0.0), goal, turn_radius_m=rho)
    assert path.length_m == pytest.approx(math.pi * rho, rel=1e-9)
    assert_reaches(path, goal)
    # goal 4 rho behind on the same line, facing the same way: circles 4 rho apart
    for goal in ((-4 * rho, 0.0, 0.0), (0.0, 0.0, math.pi), (1e-9, 0.0, math.pi), (0, 4 * rho, 0)):
        path = shortest_path((0.0, 0.0, 0.0), goal, turn_radius_m=rho)
        assert_reaches(path, goal)
        ref, _ = brute_force_length(np.array((0.0, 0.0, 0.0)), np.array(goal), rho, grid=20001)
        assert path.length_m <= ref + 1e-6 * rho


def test_large_coordinates_keep_precision() -> None:
    start = (5.2e6, 4.1e6, 0.3)  # UTM-sized coordinates
    goal = (5.2e6 + 800.0, 4.1e6 - 350.0, -1.2)
    path = shortest_path(start, goal, turn_radius_m=15.0)
    assert_reaches(path, goal)
    local = shortest_path((0, 0, 0.3), (800.0, -350.0, -1.2), turn_radius_m=15.0)
    assert path.length_m == pytest.approx(local.length_m, rel=1e-9)


# ---- errors ---------------------------------------------------------------------------------


def test_invalid_input_raises_clear_errors() -> None:
    ok = (0.0, 0.0, 0.0)
    with pytest.raises(ValidationError, match="start must be finite"):
        shortest_path((math.nan, 0, 0), ok, turn_radius_m=1)
    with pytest.raises(ValidationError, match="goal must be finite"):
        shortest_path(ok, (0, math.inf, 0), turn_radius_m=1)
    with pytest.raises(ValidationError, match=r"goal must be a pose \(x_m, y_m, yaw_rad\)"):
        shortest_path(ok, (1, 2), turn_radius_m=1)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValidationError, match="turn_radius_m must be finite and > 0"):
            shortest_path(ok, ok, turn_radius_m=bad)
    with pytest.raises(ValidationError, match="turn_radius_m must be a number"):
        shortest_path(ok, ok, turn_radius_m="wide")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="starts must be finite"):
        shortest_paths([[0, 0, math.nan]], [ok], turn_radius_m=1)
    with pytest.raises(ValidationError, match=r"goals must be an \(N, 3\) array"):
        path_lengths([ok], [[0, 0]], turn_radius_m=1)
    with pytest.raises(ValidationError, match="differ in length"):
        path_lengths([ok, ok], [ok, ok, ok], turn_radius_m=1)
    path = shortest_path(ok, (10, 5, 1), turn_radius_m=2)
    with pytest.raises(ValidationError, match="step_m must be finite and > 0"):
        path.sample(0.0)
    with pytest.raises(ValidationError, match="step_m must be a number"):
        path.sample(None)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="max_length_m must be >= 0"):
        path.truncated(-1.0)
    with pytest.raises(ValidationError, match="s_m must not be NaN"):
        path.pose_at(math.nan)
    with pytest.raises(ValidationError, match=r"word must be a Word \(0..5\)"):
        DubinsPath(ok, 9, (1.0, 0.0, 0.0), 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="segments_m must be three finite lengths >= 0"):
        DubinsPath(ok, Word.LSL, (1.0, -2.0, 0.0), 1.0)
    with pytest.raises(ValidationError, match=r"words must be Word values in 0\.\.5"):
        sample_paths([ok], [7], [[1.0, 0, 0]], turn_radius_m=1, step_m=1)
    with pytest.raises(ValidationError, match=r"segments_m must be \(1, 3\)"):
        sample_paths([ok], [0], [[1.0, 0]], turn_radius_m=1, step_m=1)
