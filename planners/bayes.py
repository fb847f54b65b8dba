"""A measurement-likelihood exposure belief: the paper's belief (:mod:`planners.belief`) with its
two heuristics replaced by Bayes' rule under the sensor model (:mod:`planners.sensor`).

The paper names its own limit (Sec. IV): its belief update is entropy-driven, not a
measurement-likelihood model, and its sensing noise-free. This belief keeps the paper's state
(a log-normal exposure rate per cell, threat zones amplifying it) and its read-outs (``mu``,
``sigma``, ``k_tau``, ``lambda_risk`` of Eq. 3, an ``entropy`` layer in [0, 1] for the reward),
so the UGV's A* and the UAVs' reward use it unchanged; what changes is how a look moves them.

**Cells: a conjugate normal update of the log-rate.** Per cell the latent base log-rate is
``l ~ N(m, s^2)`` with the terrain prior ``m_0 = mu_ln``, ``s_0 = max(sigma_ln, sigma_min)``.
A look reports ``y = l + e``, ``e ~ N(0, sigma_o^2)`` independent per look and cell, with
``sigma_o = max(sigma_obs, sigma_min)`` (an exact sensor is taken as one of ``sigma_min``, the
floor the paper's belief already puts on ``sigma``). The normal prior is conjugate, so after
``n`` looks with values ``y_1..y_n``::

    1 / s_n^2 = 1 / s_0^2 + n / sigma_o^2
    m_n = s_n^2 (m_0 / s_0^2 + sum_i y_i / sigma_o^2)

kept as the two sums (precision and precision-weighted mean), so the update is exact and
independent of the order of looks. ``mu = m_n`` and ``sigma = max(s_n, sigma_min)``; the rate
``lambda = exp(l)`` is then log-normal as in the paper, with the same closed forms for its
mean, variance and ``lambda_risk``. A look that reports coverage only (no log-rates) moves no
cell. The paper's coverage layer is kept for display (``cov <- 1 - (1 - cov)(1 - p_obs)``).

**Entropy: the information one more look would give.** The reward needs a per-cell value
that is 1 where nothing was seen and falls toward 0 as looks add up. The Bayesian analogue of
the paper's coverage entropy is the mutual information between the next look and the cell's
log-rate, ``I(s) = 1/2 log(1 + s^2 / sigma_o^2)``, normalised by its prior value:
``H = I(s_n) / I(s_0)``. It is 1 unobserved, and after ``n`` looks of an exact sensor ~ ``log(1
+ 1/n) / I(s_0)``, falling like the paper's ``h_b((1 + cov) / 2)`` (0.15 vs 0.29 after one
look of the default prior, 0.09 vs 0.05 after two); a noisier sensor (larger ``sigma_o``)
keeps cells worth looking at longer, as it should.

**Zones: tracks with an existence probability.** A detection is a centre, a radius and a
multiplier with a confidence score ``c``; it may be a false alarm, a real zone may be missed,
and its centre is off by ``N(0, position_sigma_m^2)`` per axis. The belief keeps a *track* per
candidate zone: a centre estimate (the mean of its detections, variance ``position_sigma_m^2 /
n``), radius and multiplier (mean and geometric mean of its detections) and the log-odds ``L``
that a zone exists there. Detections are associated by position only (a real detector gives
no stable ids; the ids they carry are kept as a label): within one look, greedy nearest pairs
whose distance ``d`` satisfies ``d^2 <= G (position_sigma_m^2 + var_track)`` (``G`` the
chi-square gate of ``gate_probability`` with 2 degrees of freedom; at least ``gate_min_m``).
A detection left over starts a new track. Two tracks whose centres come within the gate of
each other (``d^2 <= G (var_1 + var_2)``: one zone, a detection once outside the first gate)
become one: centres, radii and multipliers weighted by their detections, the larger log-odds,
the detections and labels pooled.

Each look updates every track it could have detected (its centre within the look's detection
range ``D = R + r + edge/2`` for ``detection = "overlap"``, ``R`` for ``"centre"``, less a
margin of a cell and two standard deviations of the track's centre). With ``p = p_d(d, D, r)``
of the sensor model, false alarms a Poisson process of density ``lam`` per m^2 and the gate's
area ``A``, the events "a detection in the gate" (hit) and "none" (miss) have::

    P(hit | zone)    = 1 - (1 - p) exp(-lam A)       P(hit | no zone)  = 1 - exp(-lam A)
    P(miss | zone)   = (1 - p) exp(-lam A)           P(miss | no zone) = exp(-lam A)

so a hit adds ``log[(1 - (1 - p) e^(-lam A)) / (1 - e^(-lam A))]`` to ``L`` and a miss adds
``log(1 - p)``. A track with a detection in its gate that another track took had no miss (there
was a detection in its gate), and a look some of whose detections were lost on the way
(``complete`` False) counts no miss at all. The detection's confidence is a further likelihood
ratio: the sensor's score is ``Beta`` with mean ``confidence_true`` for a real zone and
``confidence_false`` for a false alarm (concentration ``kappa``), so a hit also adds ``log
Beta(c; a_t, b_t) - log Beta(c; a_f, b_f)`` (not used when ``confidence_true`` is 1: a score of
exactly 1 then says nothing more). A new track starts from the prior odds that an undetected
zone lies in the gate, ``rho_u A``: ``rho_u`` is the density of zones not detected yet, the
prior ``rho`` (``expected_zones`` over the grid's area) lowered by ``(1 - p_d)`` at each cell by
every look that could have seen a zone of the typical radius centred there (the undetected
intensity of a Poisson point process of zones). After one hit in a place never looked at the
odds are ~ ``rho p / lam``, independent of the gate, and without false alarms (``lam = 0``) one
hit makes the zone certain. ``L`` is kept within ``+-log_odds_cap``.

A track's effective multiplier is the expected one: ``k_eff = 1 + P (k - 1)``, ``P =
sigmoid(L)``, and ``k_tau`` is the largest ``k_eff`` over the tracks covering a cell, as in the
paper. A track below ``p_drop`` is refuted: it leaves ``k_tau`` (and :attr:`threats`) and the
UGV's route may come back through it; a later hit can bring it back. :meth:`look` returns the
tracks whose ``k_eff`` moved by more than ``k_change`` of ``k - 1`` (born, confirmed, weakened,
refuted), which the controller treats as the paper treats a new detection: a replan.

**Confirmation value** (``confirm_weight`` > 0, off by default): the entropy layer is at least
``confirm_weight * h_b(P)`` over each candidate track's disc, the information one look there
would give about whether the zone exists, so the UAV reward (gated by the route's corridor:
"near the route") values resolving it (docs/results/robustness, the ablation).

Deterministic: a pure function of the looks in the order given.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from planners.belief import BeliefParams, ExposureBelief, Threat, risk_surrogate
from planners.errors import ValidationError
from planners.grid import Grid
from planners.sensor import SensorModel

__all__ = ["BELIEF_MODELS", "BayesParams", "BayesianBelief", "ZoneTrack"]

BELIEF_MODELS = ("paper", "bayes")
DETECTION_MODES = ("overlap", "centre")
TRACK_ID0 = 1 << 40  # a track whose founding detection's id another track already has


@dataclass(frozen=True)
class BayesParams:
    """The measurement-likelihood belief's own parameters (the sensor's are
    :class:`~planners.sensor.SensorModel`'s).

    expected_zones : how many threat zones the grid is expected to hold (PARAMETERS.md: 10 per
        trial); their prior density is this over the grid's area...
    zone_density_per_km2 : ... unless given here (per km^2).
    zone_radius_m : a typical zone's radius [m], for the density of zones not yet detected.
    p_drop : a track below this existence probability is refuted (leaves k_tau).
    k_change : a track's k_eff moving by more than this share of (k - 1) is a change (replan).
    gate_probability : the association gate's chi-square probability (2 degrees of freedom).
    gate_min_m : the gate's smallest radius [m] (an exact sensor's repeated detections).
    log_odds_cap : |L| is kept at most this.
    confirm_weight : the reward's value of looking again at a candidate zone: the entropy
        layer is at least ``confirm_weight * h_b(P)`` over a track's disc (0: off, the default).
    detection : the sensor's detection rule, as the world's: "overlap" or "centre".
    zone_edge_m : the zones' soft edge [m] ("overlap" reaches r + edge / 2).
    """

    expected_zones: float = 10.0
    zone_density_per_km2: float | None = None
    zone_radius_m: float = 250.0
    p_drop: float = 0.05
    k_change: float = 0.05
    gate_probability: float = 0.99
    gate_min_m: float = 10.0
    log_odds_cap: float = 30.0
    confirm_weight: float = 0.0
    detection: str = "overlap"
    zone_edge_m: float = 50.0

    def __post_init__(self) -> None:
        def num(name: str) -> float:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValidationError(f"bayes.{name} must be a finite number, got {v!r}")
            return float(v)

        if num("expected_zones") <= 0:
            raise ValidationError(f"bayes.expected_zones must be > 0, got {self.expected_zones}")
        if self.zone_density_per_km2 is not None and num("zone_density_per_km2") <= 0:
            raise ValidationError(
                f"bayes.zone_density_per_km2 must be > 0, got {self.zone_density_per_km2}"
            )
        for name in ("p_drop", "gate_probability"):
            if not 0.0 < num(name) < 1.0:
                raise ValidationError(f"bayes.{name} must be in (0, 1), got {getattr(self, name)}")
        if num("zone_radius_m") <= 0:
            raise ValidationError(f"bayes.zone_radius_m must be > 0, got {self.zone_radius_m}")
        if not 0.0 <= num("confirm_weight") <= 1.0:
            raise ValidationError(
                f"bayes.confirm_weight must be in [0, 1], got {self.confirm_weight}"
            )
        for name in ("k_change", "gate_min_m", "zone_edge_m"):
            if num(name) < 0:
                raise ValidationError(f"bayes.{name} must be >= 0, got {getattr(self, name)}")
        if num("log_odds_cap") <= 0:
            raise ValidationError(f"bayes.log_odds_cap must be > 0, got {self.log_odds_cap}")
        if self.detection not in DETECTION_MODES:
            raise ValidationError(
                f"bayes.detection must be one of {', '.join(DETECTION_MODES)}, "
                f"got {self.detection!r}"
            )


@dataclass
class ZoneTrack:
    """A candidate zone: centre estimate, size, and the log-odds that it exists."""

    track_id: int
    x_m: float
    y_m: float
    pos_var_m2: float
    radius_m: float
    log_multiplier: float
    log_odds: float
    hits: int = 1
    misses: int = 0
    labels: set[int] = field(default_factory=set)  # the detections' ids (a label, not a key)

    @property
    def p_exists(self) -> float:
        return _sigmoid(self.log_odds)

    @property
    def multiplier(self) -> float:
        return math.exp(self.log_multiplier)

    def k_eff(self, p_drop: float) -> float:
        p = self.p_exists
        return 1.0 if p < p_drop else 1.0 + p * (self.multiplier - 1.0)


def _sigmoid(x: float) -> float:
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


@dataclass(frozen=True)
class _Disc:
    """A disc painted into a layer with a value (``multiplier``: as a Threat's field)."""

    x_m: float
    y_m: float
    radius_m: float
    multiplier: float


def _log_beta_pdf(c: float, a: float, b: float) -> float:
    """log Beta(c; a, b) (scipy.stats.beta.logpdf, without its per-call overhead)."""
    log_norm = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
    return log_norm + (a - 1.0) * math.log(c) + (b - 1.0) * math.log1p(-c)


def _hb(p: float) -> float:
    """Binary entropy in bits."""
    if p <= 0.0 or p >= 1.0:
        return 0.0
    return -(p * math.log2(p) + (1.0 - p) * math.log2(1.0 - p))


def _intersect(a: slice, b: slice) -> slice | None:
    lo, hi = max(a.start, b.start), min(a.stop, b.stop)
    return slice(lo, hi) if lo < hi else None


class BayesianBelief(ExposureBelief):
    """The measurement-likelihood belief (module docstring); reads like :class:`ExposureBelief`.

    sensor : the sensor model its looks are weighed with (``sigma_obs``, ``p_d``, false alarms,
        position error, confidences).
    """

    def __init__(
        self,
        grid: Grid,
        mu_prior: NDArray[np.float64],
        sigma_prior: NDArray[np.float64],
        params: BeliefParams | None = None,
        *,
        sensor: SensorModel | None = None,
        bayes: BayesParams | None = None,
    ) -> None:
        p = params or BeliefParams()
        self.sensor = sensor or SensorModel()
        self.bayes = bayes or BayesParams()
        self.sigma_o = max(self.sensor.sigma_obs, p.sigma_min)
        if self.sigma_o <= 0:
            raise ValidationError(
                "the Bayesian belief needs sensor.sigma_obs > 0 or belief.sigma_min > 0"
            )
        s0 = np.maximum(np.asarray(sigma_prior, dtype=np.float64), p.sigma_min)
        if not np.all(s0 > 0):
            raise ValidationError(
                "the Bayesian belief needs prior sigma > 0 everywhere (or belief.sigma_min > 0)"
            )
        self._prec = 1.0 / (s0 * s0)  # 1 / s_n^2
        self._wmean = np.asarray(mu_prior, dtype=np.float64) * self._prec  # m_n / s_n^2
        self._info0 = np.log1p(s0 * s0 / (self.sigma_o * self.sigma_o))
        self.tracks: dict[int, ZoneTrack] = {}
        # the tracks' centres, variances and radii as arrays (row k: self._ids[k]), so a look
        # finds the few tracks near it without a Python loop over all of them
        self._ids: list[int] = []
        self._row: dict[int, int] = {}
        self._xyvr = np.zeros((16, 4))
        self._certain: set[int] = set()  # operator-reported zones: never weighed by looks
        self._painted: dict[int, Threat] = {}  # tracks in k_tau, with their k_eff
        self._repainted: list[tuple[slice, slice]] = []  # windows k_tau changed in, not taken
        # confirm_weight > 0: the largest h_b(P) of the candidate tracks over each cell, and
        # the h_b each track was painted with
        self._zone_h = np.zeros(grid.shape) if self.bayes.confirm_weight > 0 else None
        self._h_painted: dict[int, _Disc] = {}
        b, s = self.bayes, self.sensor
        self._gate_g = float(stats.chi2.ppf(b.gate_probability, 2))
        self._lam = s.false_alarms_per_km2 / 1e6  # per m^2
        area_m2 = grid.width_m * grid.height_m
        self._rho = (
            b.expected_zones / area_m2
            if b.zone_density_per_km2 is None
            else b.zone_density_per_km2 / 1e6
        )
        # the density of zones not detected yet [1/m^2]: each look lowers it by (1 - p_d)
        self._rho_u = np.full(grid.shape, self._rho, dtype=np.float64)
        self._conf_beta: tuple[tuple[float, float], tuple[float, float]] | None = None
        if s.confidence_true < 1.0:
            k = s.confidence_concentration
            self._conf_beta = (
                (s.confidence_true * k, (1.0 - s.confidence_true) * k),
                (s.confidence_false * k, (1.0 - s.confidence_false) * k),
            )
        self.last_hits: tuple[int, ...] = ()  # the tracks the last look's detections went to
        self.counts = {
            "looks": 0, "hits": 0, "misses": 0, "tracks": 0, "refuted": 0, "merged": 0,
        }  # fmt: skip
        super().__init__(grid, mu_prior, sigma_prior, p)

    # ---- cells ---------------------------------------------------------------------------
    def _refresh(self, rs: slice, cs: slice) -> None:
        p = self.params
        prec = self._prec[rs, cs]
        var = 1.0 / prec
        mu = self._wmean[rs, cs] * var
        sigma = np.maximum(np.sqrt(var), p.sigma_min)
        h = np.log1p(var / (self.sigma_o * self.sigma_o)) / self._info0[rs, cs]
        if self._zone_h is not None:
            h = np.maximum(h, self.bayes.confirm_weight * self._zone_h[rs, cs])
        self._entropy[rs, cs] = h
        self._sigma[rs, cs] = sigma
        self._mu[rs, cs] = mu
        self._lambda_risk[rs, cs] = risk_surrogate(mu, sigma, self._k_tau[rs, cs], p.alpha)

    def _observe_cells(
        self, rs: slice, cs: slice, m: NDArray[np.bool_], obs: NDArray[np.float64]
    ) -> None:
        """The conjugate update of a footprint's cells from their log-rates (a look that
        reports coverage only moves no cell)."""
        w = 1.0 / (self.sigma_o * self.sigma_o)
        self._prec[rs, cs][m] += w
        self._wmean[rs, cs][m] += w * obs[m]
        self._mu_obs[rs, cs][m] = obs[m]

    def lambda_risk_floor(self, *, margin_sigmas: float = 4.0) -> NDArray[np.float64]:
        """A per-cell lower bound of later lambda_risk: the posterior mean is a weighted mean
        of the prior and the looks, so it falls no lower than the current one or a look
        ``margin_sigmas`` marginal standard deviations (``sqrt(s_0^2 + sigma_o^2)``) below the
        prior; sigma no lower than sigma_min; k_tau no lower than 1."""
        p = self.params
        s0 = np.sqrt(1.0 / self._prec_prior)
        mu_lo = np.minimum(
            self._mu_prior - margin_sigmas * np.sqrt(s0 * s0 + self.sigma_o**2), self._mu
        )
        sigma_lo = np.full_like(mu_lo, p.sigma_min)
        return risk_surrogate(mu_lo, sigma_lo, np.ones_like(mu_lo), p.alpha)

    @property
    def _prec_prior(self) -> NDArray[np.float64]:
        s0 = np.maximum(self._sigma_prior, self.params.sigma_min)
        return np.asarray(1.0 / (s0 * s0), dtype=np.float64)

    # ---- zones ---------------------------------------------------------------------------
    def existence(self) -> dict[int, float]:
        """Each track's existence probability, by track id."""
        return {i: t.p_exists for i, t in self.tracks.items()}

    def add_threat(self, threat: Threat) -> bool:
        """A zone known for certain (an operator's report): a track of its own that exists,
        associated with no detection's track. False if that id was already known as given."""
        old = self.tracks.get(threat.threat_id)
        if old is not None and self._painted.get(threat.threat_id) == threat:
            return False
        before = {i: self._painted[i].multiplier for i in self._painted}
        self.tracks[threat.threat_id] = ZoneTrack(
            threat.threat_id, threat.x_m, threat.y_m, 0.0, threat.radius_m,
            math.log(threat.multiplier), self.bayes.log_odds_cap, labels={threat.threat_id},
        )  # fmt: skip
        self._certain.add(threat.threat_id)
        self._put(self.tracks[threat.threat_id])
        before.pop(threat.threat_id, None)  # repainted whatever it was
        self._repaint_changed(before, [threat.threat_id])
        self.version += 1
        return old is None

    def look(
        self,
        x_m: float,
        y_m: float,
        radius_m: float,
        detections: Sequence[Threat],
        confidences: Sequence[float] = (),
        *,
        complete: bool = True,
    ) -> list[int]:
        """One look of footprint radius ``radius_m`` at ``(x_m, y_m)`` that reported
        ``detections`` (with ``confidences``; () = all 1): associates them, updates every
        track the look could have seen, and returns the ids of the tracks whose k_eff changed
        (k_tau is brought up to date). ``complete`` False: some of the look's detections were
        lost on the way, so no miss is counted. Radius 0: detections only."""
        if confidences and len(confidences) != len(detections):
            raise ValidationError(
                f"look: {len(confidences)} confidences for {len(detections)} detections"
            )
        self.counts["looks"] += 1
        b = self.bayes
        before = {i: self._painted[i].multiplier for i in self._painted}
        pairs, in_gate = self._associate(detections)
        hit_tracks: dict[int, None] = {}  # in order
        for j, det in enumerate(detections):
            conf = float(confidences[j]) if confidences else 1.0
            tid = pairs.get(j)
            if tid is None:
                tid = self._new_track(det)
                t = self.tracks[tid]
                t.log_odds = math.log(self._undetected(det.x_m, det.y_m) * self._gate_area(t))
            else:
                t = self.tracks[tid]
                self._merge(t, det)
            hit_tracks[tid] = None
            p = self._p_detect(t, x_m, y_m, radius_m, hit=True)
            self._add(t, self._hit_llr(p, t) + self._conf_llr(conf))
            t.hits += 1
            self.counts["hits"] += 1
        touched = list(hit_tracks)
        for tid in list(hit_tracks):  # two tracks of one zone (a detection far off) become one
            touched += self._merge_near(tid)
        if complete and radius_m > 0:
            for tid in self._in_range(x_m, y_m, radius_m):
                if tid in hit_tracks or tid in in_gate or tid in self._certain:
                    continue  # a detection in its gate (a neighbour took it): not a miss
                if tid not in self.tracks:
                    continue  # merged away in this look
                t = self.tracks[tid]
                p = self._p_detect(t, x_m, y_m, radius_m, hit=False)
                if p <= 0.0:
                    continue
                self._add(t, math.log1p(-p) if p < 1.0 else -b.log_odds_cap)
                t.misses += 1
                self.counts["misses"] += 1
                touched.append(tid)
            self._searched(x_m, y_m, radius_m)
        self.last_hits = tuple(hit_tracks)
        changed = self._repaint_changed(before, touched)
        if self._zone_h is not None:
            self._repaint_uncertainty(touched)
        if changed:
            self.version += 1
        return changed

    def _in_range(self, x_m: float, y_m: float, radius_m: float) -> list[int]:
        """The tracks whose centre a look could have detected (a superset: the exact test is
        :meth:`_p_detect`'s)."""
        n = len(self._ids)
        if n == 0:
            return []
        a = self._xyvr[:n]
        pad = a[:, 3] + self.bayes.zone_edge_m / 2 if self.bayes.detection == "overlap" else 0.0
        d2 = (a[:, 0] - x_m) ** 2 + (a[:, 1] - y_m) ** 2
        reach = radius_m + pad
        return [self._ids[k] for k in np.flatnonzero(d2 <= reach * reach)]

    def _put(self, t: ZoneTrack) -> None:
        """The track's row of the arrays, added or brought up to date."""
        k = self._row.get(t.track_id)
        if k is None:
            k = self._row[t.track_id] = len(self._ids)
            self._ids.append(t.track_id)
            if k >= len(self._xyvr):
                self._xyvr = np.concatenate([self._xyvr, np.zeros_like(self._xyvr)])
        self._xyvr[k] = (t.x_m, t.y_m, t.pos_var_m2, t.radius_m)

    def _undetected(self, x_m: float, y_m: float) -> float:
        """The density of zones not detected yet at a point (floored: never certain)."""
        r, c = self.grid.world_to_cell(x_m, y_m, clip=True)
        return max(float(self._rho_u[r, c]), 1e-6 * self._rho)

    def _searched(self, x_m: float, y_m: float, radius_m: float) -> None:
        """A look that missed: a zone of the typical radius centred at each cell in range
        would have been detected with p_d, so the density of undetected ones falls by
        (1 - p_d) there."""
        b, s = self.bayes, self.sensor
        r0 = b.zone_radius_m
        reach = radius_m + (r0 + b.zone_edge_m / 2 if b.detection == "overlap" else 0.0)
        window = self.grid.disc_window(x_m, y_m, reach)
        if window is None:
            return
        rs, cs, m = window
        rr = np.arange(rs.start, rs.stop)
        cc = np.arange(cs.start, cs.stop)
        x, y = self.grid.cell_to_world(rr[:, None], cc[None, :])
        frac = np.minimum(1.0, np.hypot(x - x_m, y - y_m) / reach)
        p = (s.p_d_nadir + (s.p_d_edge - s.p_d_nadir) * frac) * (
            min(1.0, r0 / s.size_full_m) if s.size_full_m > 0 else 1.0
        )
        rho = self._rho_u[rs, cs]
        rho[m] *= 1.0 - p[m]

    def _add(self, t: ZoneTrack, dl: float) -> None:
        cap = self.bayes.log_odds_cap
        t.log_odds = min(cap, max(-cap, t.log_odds + max(-cap, min(cap, dl))))

    def _gate_r2(self, t: ZoneTrack) -> float:
        var = self.sensor.position_sigma_m**2 + t.pos_var_m2
        return max(self._gate_g * var, self.bayes.gate_min_m**2)

    def _gate_area(self, t: ZoneTrack) -> float:
        return math.pi * self._gate_r2(t)

    def _associate(self, detections: Sequence[Threat]) -> tuple[dict[int, int], set[int]]:
        """Detection index -> track id: greedy nearest pairs inside each track's gate; and
        every track with a detection in its gate (paired or not: not missed)."""
        n = len(self._ids)
        if not detections or n == 0:
            return {}, set()
        a = self._xyvr[:n]
        gate = np.maximum(
            self._gate_g * (self.sensor.position_sigma_m**2 + a[:, 2]), self.bayes.gate_min_m**2
        )
        cand: list[tuple[float, int, int]] = []
        for j, det in enumerate(detections):
            d2 = (a[:, 0] - det.x_m) ** 2 + (a[:, 1] - det.y_m) ** 2
            for k in np.flatnonzero(d2 <= gate):
                tid = self._ids[k]
                if tid not in self._certain:
                    cand.append((float(d2[k]), j, tid))
        cand.sort()
        out: dict[int, int] = {}
        used: set[int] = set()
        for _, j, tid in cand:
            if j in out or tid in used:
                continue
            out[j] = tid
            used.add(tid)
        return out, {tid for _, _, tid in cand}

    def _new_track(self, det: Threat) -> int:
        tid = det.threat_id
        if tid in self.tracks:
            tid = TRACK_ID0 + self.counts["tracks"]
        self.tracks[tid] = ZoneTrack(
            tid, det.x_m, det.y_m, self.sensor.position_sigma_m**2, det.radius_m,
            math.log(det.multiplier), 0.0, hits=0, labels={det.threat_id},
        )  # fmt: skip
        self.counts["tracks"] += 1
        self._put(self.tracks[tid])
        return tid

    def _merge(self, t: ZoneTrack, det: Threat) -> None:
        n = t.hits
        t.x_m += (det.x_m - t.x_m) / (n + 1)
        t.y_m += (det.y_m - t.y_m) / (n + 1)
        t.pos_var_m2 = self.sensor.position_sigma_m**2 / (n + 1)
        t.radius_m += (det.radius_m - t.radius_m) / (n + 1)
        t.log_multiplier += (math.log(det.multiplier) - t.log_multiplier) / (n + 1)
        t.labels.add(det.threat_id)
        self._put(t)

    def _merge_near(self, tid: int) -> list[int]:
        """Fold into track ``tid`` (if it still exists) the tracks whose centres lie inside
        the gate of the two (the same zone seen twice, a detection once falling outside the
        first gate): positions and sizes weighted by their detections, the larger log-odds,
        hits and labels added. Returns the ids merged away (and ``tid`` if it was)."""
        t = self.tracks.get(tid)
        if t is None or tid in self._certain:
            return []
        n = len(self._ids)
        a = self._xyvr[:n]
        sigma2 = self.sensor.position_sigma_m**2
        # two estimates of one centre differ by N(0, var_t + var_o) (each var = sigma^2 / n)
        gate = np.maximum(self._gate_g * (t.pos_var_m2 + a[:, 2]), self.bayes.gate_min_m**2)
        d2 = (a[:, 0] - t.x_m) ** 2 + (a[:, 1] - t.y_m) ** 2
        near = [self._ids[k] for k in np.flatnonzero(d2 <= gate)]
        near = [i for i in near if i != tid and i in self.tracks and i not in self._certain]
        if not near:
            return []
        group = sorted([tid, *near], key=lambda i: (-self.tracks[i].hits, self._row[i]))
        keep, gone = self.tracks[group[0]], group[1:]
        for i in gone:
            o = self.tracks.pop(i)
            n0, n1 = keep.hits, o.hits
            w = n1 / (n0 + n1) if n0 + n1 > 0 else 0.5
            keep.x_m += w * (o.x_m - keep.x_m)
            keep.y_m += w * (o.y_m - keep.y_m)
            keep.radius_m += w * (o.radius_m - keep.radius_m)
            keep.log_multiplier += w * (o.log_multiplier - keep.log_multiplier)
            keep.log_odds = max(keep.log_odds, o.log_odds)
            keep.hits, keep.misses = n0 + n1, min(keep.misses, o.misses)
            keep.pos_var_m2 = sigma2 / max(keep.hits, 1)
            keep.labels |= o.labels
            self._xyvr[self._row[i]] = np.nan  # never near anything again
            self.counts["merged"] += 1
        self._put(keep)
        return [keep.track_id, *gone]

    def _p_detect(
        self, t: ZoneTrack, x_m: float, y_m: float, radius_m: float, *, hit: bool
    ) -> float:
        """p_d of the look for the track (0 outside its range; a miss also needs the centre a
        margin inside it)."""
        b = self.bayes
        reach = radius_m + (t.radius_m + b.zone_edge_m / 2 if b.detection == "overlap" else 0.0)
        d = math.hypot(t.x_m - x_m, t.y_m - y_m)
        if not hit:
            margin = self.grid.cell_size_m + 2.0 * math.sqrt(
                t.pos_var_m2 + self.sensor.position_sigma_m**2
            )
            if radius_m <= 0 or d > reach - margin:
                return 0.0
        return self.sensor.p_d(min(d, reach), reach, t.radius_m)

    def _hit_llr(self, p: float, t: ZoneTrack) -> float:
        q = math.exp(-self._lam * self._gate_area(t))  # no false alarm in the gate
        if q >= 1.0:
            return self.bayes.log_odds_cap if p > 0 else 0.0
        return math.log((1.0 - (1.0 - p) * q) / (1.0 - q))

    def _conf_llr(self, c: float) -> float:
        if self._conf_beta is None:
            return 0.0
        c = min(max(c, 1e-6), 1.0 - 1e-6)
        (at, bt), (af, bf) = self._conf_beta
        return _log_beta_pdf(c, at, bt) - _log_beta_pdf(c, af, bf)

    def _repaint_changed(self, before: dict[int, float], touched: Iterable[int]) -> list[int]:
        """Bring k_tau up to date with the ``touched`` tracks' k_eff; the ids that changed."""
        b = self.bayes
        changed: list[int] = []
        for tid in sorted(set(touched), key=self._row.__getitem__):  # in the tracks' order
            t = self.tracks.get(tid)
            if t is None:  # merged into another
                if tid in self._painted:
                    changed.append(tid)
                continue
            k = t.k_eff(b.p_drop)
            old = before.get(tid, 1.0)
            scale = max(t.multiplier - 1.0, 1e-12)
            if abs(k - old) > b.k_change * scale or (k == 1.0) != (old == 1.0):
                changed.append(tid)
        windows = []
        for tid in changed:
            t = self.tracks.get(tid)
            old_threat = self._painted.pop(tid, None)
            if old_threat is not None:
                windows.append(old_threat)
                self._threats.pop(tid, None)
            k = 1.0 if t is None else t.k_eff(b.p_drop)
            if t is not None and k > 1.0:
                new = Threat(tid, t.x_m, t.y_m, t.radius_m, k)
                self._painted[tid] = new
                self._threats[tid] = new
                windows.append(new)
            elif old_threat is not None:
                self.counts["refuted"] += 1
        for w in windows:
            self._repaint(w)
        return changed

    def _repaint_uncertainty(self, touched: Iterable[int]) -> None:
        """Bring the candidates' existence entropy layer up to date (confirm_weight > 0): a
        track's h_b(P) over its disc, refuted and operator tracks 0; only the windows of the
        ``touched`` tracks whose h_b moved by more than 0.01 bit are painted again."""
        assert self._zone_h is not None
        moved: list[_Disc] = []  # where each moved track was painted, and is now
        for tid in sorted(set(touched), key=self._row.__getitem__):
            t = self.tracks.get(tid)
            p = 0.0 if t is None else t.p_exists  # None: merged into another
            h = 0.0 if p < self.bayes.p_drop or tid in self._certain else _hb(p)
            old = self._h_painted.get(tid)
            if abs(h - (old.multiplier if old else 0.0)) <= 0.01:
                continue
            if old is not None:
                moved.append(old)
            if t is None:
                self._h_painted.pop(tid, None)
                continue
            now = _Disc(t.x_m, t.y_m, t.radius_m, h)
            self._h_painted[tid] = now
            moved.append(now)
        discs = [d for d in self._h_painted.values() if d.multiplier > 0.0]
        for area in moved:
            window = self.grid.disc_window(area.x_m, area.y_m, area.radius_m)
            if window is None:
                continue
            rs, cs, _ = window
            self._paint_max(self._zone_h, rs, cs, 0.0, area, discs)
            self._refresh(rs, cs)
            self._repainted.append((rs, cs))
        if moved:
            self.version += 1

    def take_repainted(self) -> list[tuple[slice, slice]]:
        """The windows k_tau changed in since the last call (for a caller's own caches)."""
        out, self._repainted = self._repainted, []
        return out

    def _repaint(self, area: Threat) -> None:
        """k_tau over ``area``'s window again: 1, raised to each painted track's k_eff."""
        window = self.grid.disc_window(area.x_m, area.y_m, area.radius_m)
        if window is None:
            return
        rs, cs, _ = window
        self._repainted.append((rs, cs))
        self._paint_max(self._k_tau, rs, cs, 1.0, area, self._painted.values())
        self._refresh(rs, cs)

    def _paint_max(
        self,
        layer: NDArray[np.float64],
        rs: slice,
        cs: slice,
        floor: float,
        area: Threat | _Disc,
        discs: Iterable[Threat | _Disc],
    ) -> None:
        """``layer`` over the window set to ``floor``, then raised to each disc's
        ``multiplier`` over the cells the disc covers (only discs near ``area`` looked at)."""
        layer[rs, cs] = floor
        reach = area.radius_m + 2.0 * self.grid.cell_size_m
        for t in discs:
            if (
                abs(t.x_m - area.x_m) > reach + t.radius_m
                or abs(t.y_m - area.y_m) > reach + t.radius_m
            ):
                continue
            tw = self.grid.disc_window(t.x_m, t.y_m, t.radius_m)
            if tw is None:
                continue
            trs, tcs, tm = tw
            r2, c2 = _intersect(rs, trs), _intersect(cs, tcs)
            if r2 is None or c2 is None:
                continue
            sub = tm[
                r2.start - trs.start : r2.stop - trs.start,
                c2.start - tcs.start : c2.stop - tcs.start,
            ]
            v = layer[r2, c2]
            v[sub] = np.maximum(v[sub], t.multiplier)
