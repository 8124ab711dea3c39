"""The paper's §4.1 comparison (Tables 1-2): Hungarian vs auction vs random assignment over many trials.

For every cost (``"distance"``, ``"squared"``), trial count (the paper's 1,000 / 10,000 / 100,000) and method
(``hungarian`` = :func:`scipy.optimize.linear_sum_assignment`, ``auction`` =
:func:`formation4d.assignment.auction.auction_batch`, ``random`` =
:func:`formation4d.assignment.random.random_permutations`) it reports the mean / min / max total track length
(Table 1), the wall time (Table 2), and beyond the paper: how many trials hit the optimum of the cost, and the
minimum separation if the assignment were flown as synchronized straight lines (every pair moving linearly over
the same interval; :func:`formation4d.geometry.closest_approach` over all pairs).

Two kinds of run:

* :func:`compare_fixed` -- one start and one target formation, every trial solves the same instance (as in the
  paper). Hungarian and auction are deterministic, so their totals are the same in every trial; what the trial
  count changes is the time. Random assignment draws a fresh permutation per trial.
* :func:`compare_random_instances` -- a fresh random start and target formation per trial (see
  :func:`random_instances` for the distribution), so that the Hungarian result varies too.

**What ``time_s`` is.** The total wall-clock seconds (``time.perf_counter``) one method spent producing *all*
``trials`` assignments and their cost totals, from cost matrices already built (building them, and the
separation / statistics afterwards, is shared and not counted). Each trial is solved anew, never cached:
``hungarian`` is one ``linear_sum_assignment`` call per trial (a Python loop over a C solver); ``auction``
solves the trials in batches of :data:`CHUNK` instances at once (vectorised numpy bidding across the batch);
``random`` draws a batch of permutations with one Generator call. ``time_s / trials`` is the per-trial mean.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..formations import check_formation
from ..geometry import closest_approach
from .auction import DEFAULT_EPSILON, DEFAULT_THETA, auction_batch
from .costs import COSTS, cost_matrix
from .random import random_permutations

__all__ = [
    "METHODS",
    "PAPER_TRIALS",
    "CHUNK",
    "RANDOM_ALTITUDE_M",
    "MethodStats",
    "Comparison",
    "compare_fixed",
    "compare_random_instances",
    "random_instances",
    "straight_line_min_separation",
]

METHODS = ("hungarian", "auction", "random")
PAPER_TRIALS = (1000, 10000, 100000)
CHUNK = 5000
"""Trials solved per batch (bounds memory: a batch holds CHUNK cost matrices)."""
RANDOM_ALTITUDE_M = 20.0
"""Altitude of the random instances' formations (the paper's base altitude)."""


@dataclass(frozen=True)
class MethodStats:
    """One method's figures over one run of ``trials`` trials with one cost."""

    method: str
    """``"hungarian"``, ``"auction"`` or ``"random"``."""
    cost: str
    """The cost minimised: ``"distance"`` or ``"squared"``."""
    trials: int
    mean_total_m: float
    """Mean total track length (sum of straight-line distances start -> slot), metres: the paper's Table 1."""
    min_total_m: float
    max_total_m: float
    time_s: float
    """Total wall-clock seconds for all trials (see the module docstring): the paper's Table 2."""
    mean_cost: float
    """Mean total of the minimised cost (m for distance, m^2 for squared)."""
    mean_optimum_cost: float
    """Mean of each trial's optimum of the cost (the Hungarian total)."""
    mean_excess_cost: float
    """Mean of (trial's cost - that trial's optimum), >= 0."""
    optimal_trials: int
    """Trials whose cost equals the optimum (to 1e-9 relative)."""
    min_separation_m: float
    """Smallest, over all trials, of the minimum pairwise distance when flown as synchronized straight lines."""
    mean_min_separation_m: float
    """Mean over trials of that per-trial minimum."""

    @property
    def optimal_fraction(self) -> float:
        return self.optimal_trials / self.trials if self.trials else math.nan

    @property
    def time_per_trial_s(self) -> float:
        return self.time_s / self.trials if self.trials else math.nan


@dataclass(frozen=True)
class Comparison:
    """A whole comparison: one :class:`MethodStats` per (cost, trials, method), in that nesting order."""

    instance: str
    """``"fixed"`` (one start/target pair) or ``"random"`` (fresh random formations each trial)."""
    n_uavs: int
    costs: tuple
    trials: tuple
    epsilon: float
    """The auction's final epsilon (cost units); its totals are within n_uavs * epsilon of the optimum."""
    seed: int
    rows: tuple
    safe_distance_m: float | None = None
    """Random instances only: the minimum slot spacing they were drawn with."""

    def get(self, method: str, trials: int, cost: str | None = None) -> MethodStats:
        cost = self.costs[0] if cost is None else cost
        for r in self.rows:
            if r.method == method and r.trials == trials and r.cost == cost:
                return r
        raise KeyError((method, trials, cost))


def _check_run(trials, costs, epsilon, seed):
    trials = tuple(int(t) for t in trials)
    if not trials or any(t < 1 for t in trials):
        raise InputError(f"trials: expected one or more positive counts, got {list(trials)}")
    costs = tuple(costs)
    if not costs or any(c not in COSTS for c in costs):
        raise InputError(f"costs: expected one or more of {', '.join(COSTS)}, got {list(costs)}")
    if not (isinstance(epsilon, (int, float)) and math.isfinite(epsilon) and epsilon > 0):
        raise InputError(f"epsilon must be a positive finite number, got {epsilon!r}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    return trials, costs, float(epsilon), int(seed)


def straight_line_min_separation(starts, goals, slot_of_uav) -> np.ndarray:
    """Minimum pairwise distance of each assignment flown as synchronized straight lines.

    ``starts`` and ``goals`` are (N, 3) or (B, N, 3); ``slot_of_uav`` is (B, N). All UAVs leave together and
    arrive together, UAV i moving linearly from ``starts[i]`` to ``goals[slot_of_uav[i]]``. Returns (B,)
    distances (``inf`` for N < 2). All N(N-1)/2 pairs are tested: fine for the small fleets compared here.
    """
    perms = np.asarray(slot_of_uav, dtype=np.int64)
    nb, n = perms.shape
    s = np.broadcast_to(np.asarray(starts, dtype=float), (nb, n, 3))
    g = np.broadcast_to(np.asarray(goals, dtype=float), (nb, n, 3))
    if n < 2:
        return np.full(nb, math.inf)
    ends = np.take_along_axis(g, perms[:, :, None], axis=1)
    i, j = np.triu_indices(n, 1)
    d, _ = closest_approach(s[:, i], ends[:, i], s[:, j], ends[:, j])
    return d.min(axis=1)


def random_instances(
    n_uavs: int, count: int, safe_distance_m: float, rng: np.random.Generator, altitude_m: float = RANDOM_ALTITUDE_M
):
    """``count`` random (start, target) formation pairs of ``n_uavs`` slots each: two (count, N, 3) arrays.

    Distribution: a square grid of G x G cells, G = ceil(sqrt(2 N)), cell pitch 2 d (d = ``safe_distance_m``),
    centred on the origin at ``altitude_m``. A formation takes N distinct cells chosen uniformly at random and
    puts one slot in each, displaced from the cell centre by independent uniform offsets in [-d/2, d/2] in x and
    y. Start and target formations are drawn independently. Two slots of one formation differ by at least
    2d - d = d in some coordinate, so every formation's slots are at least the safe distance apart.
    """
    n = int(n_uavs)
    if n < 2:
        raise InputError(f"random instances: expected at least 2 UAVs, got {n_uavs}")
    if not (isinstance(safe_distance_m, (int, float)) and math.isfinite(safe_distance_m) and safe_distance_m > 0):
        raise InputError(f"random instances: safe distance must be a positive finite number, got {safe_distance_m!r}")
    d = float(safe_distance_m)
    g = math.ceil(math.sqrt(2 * n))
    cells = np.argsort(rng.random((count, 2, g * g)), axis=2)[:, :, :n]  # (count, 2 formations, N)
    ij = np.stack([cells % g, cells // g], axis=-1).astype(float)  # (count, 2, N, 2)
    xy = (ij - (g - 1) / 2.0) * (2.0 * d) + rng.uniform(-d / 2.0, d / 2.0, size=ij.shape)
    pts = np.concatenate([xy, np.full(xy.shape[:-1] + (1,), float(altitude_m))], axis=-1)
    return pts[:, 0], pts[:, 1]


def _batch_cost(starts, goals, cost):
    diff = starts[:, :, None, :] - goals[:, None, :, :]
    sq = np.einsum("bijk,bijk->bij", diff, diff)
    return np.sqrt(sq) if cost == "distance" else sq


def _totals(matrix, perms):
    m, n = perms.shape
    mat = np.broadcast_to(matrix, (m, n, n))
    return mat[np.arange(m)[:, None], np.arange(n)[None, :], perms].sum(axis=1)


class _Acc:
    """Per-method accumulator over chunks."""

    def __init__(self):
        self.total_m, self.cost, self.opt, self.sep, self.time_s = [], [], [], [], 0.0

    def stats(self, method, cost, trials) -> MethodStats:
        tot = np.concatenate(self.total_m)
        c = np.concatenate(self.cost)
        opt = np.concatenate(self.opt)
        sep = np.concatenate(self.sep)
        hit = c <= opt + 1e-9 * np.maximum(1.0, np.abs(opt))
        return MethodStats(
            method,
            cost,
            int(trials),
            float(tot.mean()),
            float(tot.min()),
            float(tot.max()),
            float(self.time_s),
            float(c.mean()),
            float(opt.mean()),
            float(np.maximum(c - opt, 0).mean()),
            int(hit.sum()),
            float(sep.min()),
            float(sep.mean()),
        )


def _run(instances, n, trials, cost, epsilon, theta, rng, progress):
    """One run: ``instances(m)`` gives the next m (starts, goals, cost matrices, distance matrices)."""
    from scipy.optimize import linear_sum_assignment  # slow to import: only when comparing

    acc = {m: _Acc() for m in METHODS}
    done = 0
    while done < trials:
        m = min(CHUNK, trials - done)
        starts, goals, C, D = instances(m)
        Cb = np.broadcast_to(C, (m, n, n))

        def hungarian():  # one scipy call per trial, solved anew every time
            p = np.empty((m, n), dtype=np.int64)
            for k in range(m):
                r, c = linear_sum_assignment(Cb[k])
                p[k, r] = c
            return p

        solvers = {
            "hungarian": hungarian,
            "auction": lambda: auction_batch(Cb, epsilon, theta),
            "random": lambda: random_permutations(n, m, rng),
        }
        perms = {}
        for meth, solve in solvers.items():
            t0 = time.perf_counter()
            p = solve()
            totals = _totals(C, p)
            acc[meth].time_s += time.perf_counter() - t0
            perms[meth] = (p, totals)
            _tick(progress, m)
        cost_h = perms["hungarian"][1]
        for meth, (p, c) in perms.items():
            a = acc[meth]
            a.cost.append(c)
            a.opt.append(cost_h)
            a.total_m.append(_totals(D, p))
            a.sep.append(straight_line_min_separation(starts, goals, p))
        done += m
    return [acc[m].stats(m, cost, trials) for m in METHODS]


def _tick(progress, k):
    if progress is not None:
        progress(k)


def _rng(seed, *key):
    return np.random.default_rng([seed, *key])


def compare_fixed(
    starts,
    goals,
    trials=PAPER_TRIALS,
    costs=("distance",),
    epsilon: float = DEFAULT_EPSILON,
    seed: int = 0,
    theta: float = DEFAULT_THETA,
    progress=None,
) -> Comparison:
    """Compare the three methods on one start formation (row i = UAV i) and one target formation.

    ``progress``, if given, is called with a number of trials each time one method finished a batch (the run
    makes ``3 * sum(trials) * len(costs)`` such units in all). Same arguments and seed, same figures (except
    ``time_s``).
    """
    trials, costs, epsilon, seed = _check_run(trials, costs, epsilon, seed)
    starts = check_formation(starts, len(np.asarray(starts)), 0.0, "start formation")
    n = len(starts)
    if n < 2:
        raise InputError(f"start formation: expected at least 2 UAVs, got {n}")
    goals = check_formation(goals, n, 0.0, "target formation")
    D = cost_matrix(starts, goals, "distance")
    rows = []
    for ci, cost in enumerate(costs):
        C = cost_matrix(starts, goals, cost)
        for ti, t in enumerate(trials):
            rng = _rng(seed, ti, ci, 1)
            rows += _run(lambda m: (starts, goals, C, D), n, t, cost, epsilon, theta, rng, progress)
    return Comparison("fixed", n, costs, trials, epsilon, seed, tuple(rows))


def compare_random_instances(
    n_uavs: int,
    trials=PAPER_TRIALS,
    costs=("distance",),
    safe_distance_m: float = 5.0,
    epsilon: float = DEFAULT_EPSILON,
    seed: int = 0,
    theta: float = DEFAULT_THETA,
    progress=None,
) -> Comparison:
    """Compare the three methods with fresh :func:`random_instances` in every trial.

    For one trial count the same instances are used for every cost (and every method).
    """
    trials, costs, epsilon, seed = _check_run(trials, costs, epsilon, seed)
    n = int(n_uavs)
    random_instances(n, 0, safe_distance_m, _rng(seed))  # argument checks only
    rows = []
    for ci, cost in enumerate(costs):
        for ti, t in enumerate(trials):
            inst_rng = _rng(seed, ti, 0)
            rng = _rng(seed, ti, ci, 1)

            def instances(m, inst_rng=inst_rng, cost=cost):
                s, g = random_instances(n, m, safe_distance_m, inst_rng)
                dist = _batch_cost(s, g, "distance")
                return s, g, (dist if cost == "distance" else _batch_cost(s, g, cost)), dist

            rows += _run(instances, n, t, cost, epsilon, theta, rng, progress)
    return Comparison("random", n, costs, trials, epsilon, seed, tuple(rows), float(safe_distance_m))
