"""Monte Carlo validation of a team's exact values: both simulators against ``analytic.team``.

For a model with territories, sensing or either coupling (docs/model.md, "Segments watched by
several robots") and the team's policies, :func:`validate_team` sets side by side

* **cells**: ``analytic.team_ppd`` of every global segment from sampled joint start states,
  against (a) the numba team simulator :func:`fence_env.team_batch.team_estimate_ppd` and (b)
  the environment's engine (:class:`fence_env.engine.FenceEngine`, one intruder placed in each
  segment at time 0 of a fence, the robots drawn by
  :meth:`~fence_env.engine.FenceEngine.policy_turns`);
* **objectives**: ``analytic.team_value`` for ``strong``, ``strong_avg``, ``weak`` and ``blind``
  against the detected share of long patrols in both simulators, with an intruder of each kind
  arriving at every step after a burn-in: the full-knowledge intruder (argmin of the exact team
  ppd of the joint state; in the engine :class:`fence_env.intruders.FullKnowledgeIntruder`), the
  random one (in the engine :class:`fence_env.intruders.RandomIntruder`), the timed
  full-knowledge one (strikes only in the joint states whose strong value is the ``strong``
  value; in the engine :class:`fence_env.intruders.FullKnowledgeTimedIntruder`) and the blind
  one (a segment of least long-run average ppd).

The exact joint chain reachable from the joint start is also built here, independently of
``analytic.team`` (breadth-first over joint states, its own coupling rule), to give the timed
and blind intruders their targets; its four objective values are reported beside
``team_value``'s as a cross-check.

Scores: a cell's ``z = (estimate - exact) / sqrt(exact (1 - exact) / n)`` (binomial standard
error); an objective's ``z = (estimate - exact) / se`` with ``se`` from the spread of the
independent patrols' shares. A check passes when ``|z| <= z_limit`` (default 5.5; exact values of
0 or 1 must be met exactly). Command line: ``fence-patrol validate --num-robots ...``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components

from analytic.errors import ParameterError
from analytic.model import (
    FenceModel,
    FloatArray,
    IntArray,
    flat_state,
    successor_indices,
    turn_axis,
)
from analytic.team import team_ppd, team_value
from fence_env.engine import FenceEngine, team_policies
from fence_env.intruders import TIE_TOLERANCE, FullKnowledgeTimedIntruder
from fence_env.team_batch import LONG_RUN_KINDS, team_estimate_ppd, team_long_run

__all__ = ["OBJECTIVES", "TeamValidation", "format_team_report", "validate_team"]

#: the objectives checked, in report order
OBJECTIVES: tuple[str, ...] = ("strong", "strong_avg", "weak", "blind")
_DEGENERATE = 1e-12
_WEAK_SLACK = 1e-9


@dataclass
class TeamValidation:
    """What :func:`validate_team` measured (plain values; :meth:`to_dict` is JSON-ready)."""

    model: dict[str, Any]
    z_limit: float
    n: int
    engine_n: int
    starts: list[list[list[int]]]
    exact_cells: FloatArray          # (m, N)
    batch_cells: FloatArray          # (m, N) estimates
    engine_cells: FloatArray         # (m, N) estimates
    objectives: dict[str, dict[str, float]] = field(default_factory=dict)

    def cell_z(self, which: str) -> FloatArray:
        """z of every cell for ``which`` in {"batch", "engine"}; 0 or inf for exact 0 / 1."""
        est = self.batch_cells if which == "batch" else self.engine_cells
        n = self.n if which == "batch" else self.engine_n
        exact = self.exact_cells
        var = exact * (1.0 - exact) / n
        degenerate = var < _DEGENERATE / n
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(degenerate, np.where(np.abs(est - exact) < 1e-12, 0.0, np.inf),
                         (est - exact) / np.sqrt(np.where(degenerate, 1.0, var)))
        return np.asarray(z, dtype=np.float64)

    @property
    def passed(self) -> bool:
        """Every cell and objective of both simulators within ``z_limit``."""
        cells = all(float(np.abs(self.cell_z(w)).max()) <= self.z_limit
                    for w in ("batch", "engine"))
        objectives = all(abs(row[f"{w}_z"]) <= self.z_limit for row in self.objectives.values()
                         for w in ("batch", "engine"))
        return cells and objectives

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "z_limit": self.z_limit, "n": self.n,
                "engine_n": self.engine_n, "starts": self.starts,
                "exact_cells": self.exact_cells.tolist(),
                "batch_cells": self.batch_cells.tolist(),
                "engine_cells": self.engine_cells.tolist(),
                "max_abs_z": {w: float(np.abs(self.cell_z(w)).max())
                              for w in ("batch", "engine")},
                "objectives": self.objectives, "passed": self.passed}


# ----------------------------------------------------------------------------- exact joint chain
@dataclass
class _JointChain:
    """The joint chain reachable from a start: states (R, k) of flat robot states, P (R, R)."""

    states: IntArray
    matrix: sp.csr_matrix
    recurrent: NDArray[np.bool_]
    frequencies: FloatArray


def _joint_chain(model: FenceModel, policies: list[FloatArray], start: IntArray) -> _JointChain:
    """Breadth-first search of the joint chain; time-average frequencies from ``start``.

    The moves: each robot's straight / turn successor (:func:`analytic.model.successor_indices`
    on its own territory); a free robot with a choice goes straight with its policy's
    probability, by one shared uniform (coordinated: robot r straight iff u < p_r) or one draw
    each (independent).
    """
    width = turn_axis(model.tau)
    robots = []
    for policy, d_r in zip(policies, model.territory_lengths, strict=True):
        straight_next, turn_next = successor_indices(d_r, model.tau, model.topology)
        flat = np.arange(straight_next.size)
        pos, h = flat // (2 * width), (flat // width) % 2
        threshold = np.where(straight_next == turn_next, 1.0, policy[pos, h])
        robots.append((straight_next, turn_next, threshold))
    coordinated = model.coupling == "coordinated"
    first = tuple(int(v) for v in start)
    index = {first: 0}
    order = [first]
    rows, cols, vals = [], [], []
    head = 0
    while head < len(order):
        joint = order[head]
        moves: dict[tuple[int, ...], float] = {}
        theta = [robots[r][2][s] for r, s in enumerate(joint)]
        outcomes: list[tuple[list[bool], float]] = []
        if coordinated:
            cuts = sorted(set([0.0, 1.0, *theta]))
            for low, high in itertools.pairwise(cuts):
                outcomes.append(([th >= high for th in theta], high - low))
        else:
            for combo in itertools.product((True, False), repeat=len(joint)):
                prob = math.prod(th if g else 1.0 - th for g, th in zip(combo, theta, strict=True))
                outcomes.append((list(combo), prob))
        for straight, prob in outcomes:
            if prob <= 0.0:
                continue
            nxt = tuple(int(robots[r][0][s] if g else robots[r][1][s])
                        for r, (s, g) in enumerate(zip(joint, straight, strict=True)))
            moves[nxt] = moves.get(nxt, 0.0) + prob
        for nxt, prob in moves.items():
            if nxt not in index:
                index[nxt] = len(order)
                order.append(nxt)
            rows.append(head)
            cols.append(index[nxt])
            vals.append(prob)
        head += 1
    size = len(order)
    matrix = sp.csr_matrix((vals, (rows, cols)), shape=(size, size))
    n_comp, labels = connected_components(matrix, directed=True, connection="strong")
    leaves = np.ones(n_comp, dtype=bool)
    coo = matrix.tocoo()
    leaves[labels[coo.row[labels[coo.row] != labels[coo.col]]]] = False
    recurrent = leaves[labels]
    closed = np.unique(labels[recurrent])
    if closed.size != 1:
        raise ParameterError("start", f"start: the joint chain from {first} reaches "
                                      f"{closed.size} closed classes; validate needs one")
    members = np.flatnonzero(recurrent)
    block = matrix[members][:, members].toarray()
    # pi (P - I) = 0, sum pi = 1 on the closed class (unique: it is irreducible)
    a = np.vstack([block.T - np.eye(members.size), np.ones((1, members.size))])
    b = np.zeros(members.size + 1)
    b[-1] = 1.0
    pi_members, *_ = np.linalg.lstsq(a, b, rcond=None)
    frequencies = np.zeros(size)
    frequencies[members] = np.clip(pi_members, 0.0, None)
    frequencies /= frequencies.sum()
    return _JointChain(np.array(order, dtype=np.int64), matrix, recurrent, frequencies)


def _unflatten(flat: IntArray, width: int) -> list[tuple[int, int, int]]:
    return [(int(s) // (2 * width), (int(s) // width) % 2, int(s) % width) for s in flat]


# ----------------------------------------------------------------------------- engine intruders
class _TableIntruder:
    """An engine intruder choosing from exact tables keyed by the joint state (validation only).

    ``kind="blind"``: a uniform pick from ``blind``; ``"cells"``: the preset ``targets``.
    """

    uses_ppd = False
    team_models = True

    def __init__(self, kind: str, blind: IntArray | None = None,
                 targets: IntArray | None = None) -> None:
        self.kind = kind
        self.blind, self.targets = blind, targets

    def bind(self, model: FenceModel, policy: Any, table: Any) -> None:
        """Nothing to learn: the tables are given."""

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        if self.kind == "cells":
            assert self.targets is not None
            return self.targets.copy()
        assert self.blind is not None
        return np.asarray(self.blind[rng.integers(self.blind.size, size=states.shape[0])],
                          dtype=np.int64)


def _engine_cells(model: FenceModel, policies: list[FloatArray], starts: IntArray, n: int,
                  seed: int) -> FloatArray:
    """Engine estimate of every cell: n fences per (start, segment), one intruder at time 0."""
    m, big_n, t = starts.shape[0], model.num_segments, model.penetration_time
    fences = m * big_n * n
    segments = np.tile(np.repeat(np.arange(big_n), n), m)
    start_rows = np.repeat(starts, big_n * n, axis=0)
    intruder = _TableIntruder("cells", targets=segments)
    engine = FenceEngine(model, num_envs=fences, intruder=intruder, attack_rate=1.0,
                         defender_policy=policies)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(5,)))
    detected = engine.reset(rng, start=start_rows).detected.copy()
    engine.attack_rate = 0.0  # the one intruder per fence has arrived
    for _ in range(t - 1):
        detected += engine.step(engine.policy_turns(rng), rng).detected
    return np.asarray(detected.reshape(m, big_n, n).mean(axis=2), dtype=np.float64)


def _engine_long_run(model: FenceModel, policies: list[FloatArray], kind: str,
                     intruder: Any, chains: int, arrivals: int, burn_in: int, seed: int,
                     start: IntArray) -> tuple[float, float]:
    """Detected share of one intruder kind arriving at every step of ``chains`` fences."""
    engine = FenceEngine(model, num_envs=chains, intruder=intruder, attack_rate=0.0,
                         defender_policy=policies, record=True)
    stream = np.random.SeedSequence(seed, spawn_key=(6, LONG_RUN_KINDS.index(kind)))
    rng = np.random.default_rng(stream)
    engine.reset(rng, start=start)
    for _ in range(burn_in):
        engine.step(engine.policy_turns(rng), rng)
    engine.attack_rate = 1.0
    detected = np.zeros(chains)
    total = np.zeros(chains)
    for step in range(arrivals + model.penetration_time - 1):
        if step == arrivals:
            engine.attack_rate = 0.0  # let the last intruders finish
        events = engine.step(engine.policy_turns(rng), rng)
        assert events.records is not None
        for fence, records in enumerate(events.records):
            for record in records:
                total[fence] += 1
                detected[fence] += record["detected"]
    keep = total > 0
    shares = detected[keep] / total[keep]
    se = float(shares.std(ddof=1) / math.sqrt(shares.size)) if shares.size > 1 else math.inf
    return float(detected.sum() / max(total.sum(), 1.0)), se


# ----------------------------------------------------------------------------- the validation
def validate_team(model: FenceModel, policies: ArrayLike | list[ArrayLike] = 0.6, *,
                  samples: int = 6, n: int = 20_000, engine_n: int = 2_000, chains: int = 40,
                  arrivals: int = 4_000, burn_in: int | None = None, seed: int = 0,
                  z_limit: float = 5.5, start: ArrayLike | None = None) -> TeamValidation:
    """Validate ``analytic.team_ppd`` and ``team_value`` against both simulators.

    Parameters
    ----------
    model : FenceModel
    policies : float, array_like (d, 2), or one (d_r, 2) per robot
    samples : int
        Joint start states drawn uniformly (the first is the joint start) for the cells.
    n, engine_n : int
        Patrols per (start, segment) cell in the batch simulator / the engine.
    chains, arrivals, burn_in : int
        Long-run patrols (>= 10: their spread gives the standard error, and fewer give too
        rough an estimate of it), arrival steps per patrol, steps before the first arrival
        (default ``50 * max(d_r) * max(tau, 1)``).
    seed : int
    z_limit : float
        Largest |z| that passes.
    start : array_like (k, 3), optional
        The joint start (default every robot at (0, 0, 0)).

    Returns
    -------
    TeamValidation
    """
    for name, value, low in (("samples", samples, 1), ("n", n, 1), ("engine_n", engine_n, 1),
                             ("chains", chains, 10), ("arrivals", arrivals, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ParameterError(name, f"{name} must be an integer >= {low}, got {value!r}")
    pols = list(team_policies(policies, model.territory_lengths, "policies"))
    k, big_n, width = model.num_robots, model.num_segments, turn_axis(model.tau)
    lengths = model.territory_lengths
    joint_start = (np.zeros((k, 3), dtype=np.int64) if start is None
                   else np.asarray(start, dtype=np.int64).reshape(k, 3))
    if burn_in is None:
        burn_in = 50 * max(lengths) * width
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
    # ---- cells
    starts = [joint_start]
    for _ in range(samples - 1):
        if model.topology == "ring":  # the robots move in unison: one state for all
            one = [rng.integers(lengths[0]), rng.integers(2), rng.integers(width)]
            starts.append(np.array([one] * k, dtype=np.int64))
        else:
            starts.append(np.array([[rng.integers(d_r), rng.integers(2), rng.integers(width)]
                                    for d_r in lengths], dtype=np.int64))
    start_arr = np.stack(starts)
    exact_cells = np.stack([np.asarray(team_ppd(model, pols, [tuple(int(v) for v in row)
                                                              for row in s]))
                            for s in start_arr])
    batch_cells = team_estimate_ppd(model, pols, start_arr, n, seed) / n
    engine_cells = _engine_cells(model, pols, start_arr, engine_n, seed)
    # ---- exact joint chain, targets of the intruders
    start_flat = flat_state(joint_start[:, 0], joint_start[:, 1], joint_start[:, 2], width)
    chain = _joint_chain(model, pols, start_flat)
    first = np.array([a for a, _ in model.territories], dtype=np.int64)
    ppd = np.stack([np.asarray(team_ppd(model, pols, _unflatten(row, width)))
                    for row in chain.states])                      # (R, N)
    occupied = np.zeros(ppd.shape, dtype=bool)
    occupied[np.arange(ppd.shape[0])[:, None], first[None, :] + chain.states // (2 * width)] = True
    free_ppd = np.where(occupied, np.inf, ppd)
    strong_of = free_ppd.min(axis=1)
    weak_of = np.where(occupied, 0.0, ppd).sum(axis=1) / np.maximum((~occupied).sum(axis=1), 1)
    average = chain.frequencies @ ppd
    own = {"strong": float(strong_of[chain.recurrent].min()),
           "strong_avg": float(chain.frequencies @ strong_of),
           "weak": float(chain.frequencies @ weak_of),
           "blind": float(average.min())}
    span = max(lengths)
    states_per_robot = 2 * span * width
    codes = (chain.states * states_per_robot ** np.arange(k)).sum(axis=1)
    strong_targets = np.zeros((states_per_robot ** k, big_n), dtype=bool)
    strong_targets[codes] = free_ppd <= strong_of[:, None] + TIE_TOLERANCE
    weak_states = np.zeros(states_per_robot ** k, dtype=bool)
    timed = chain.recurrent & (strong_of <= own["strong"] + _WEAK_SLACK)
    weak_states[codes[timed]] = True
    blind_targets = average <= average.min() + TIE_TOLERANCE
    batch_run = team_long_run(model, pols, strong_targets, weak_states, blind_targets, chains,
                              arrivals, burn_in, seed, joint_start)
    engine_intruders: dict[str, Any] = {
        "strong_avg": "full_knowledge", "weak": "random",
        # the env's own timed intruder (its threshold: team_value's strong from this start)
        "strong": FullKnowledgeTimedIntruder(
            start=[tuple(int(v) for v in row) for row in joint_start]),
        "blind": _TableIntruder("blind", blind=np.flatnonzero(blind_targets))}
    objectives: dict[str, dict[str, float]] = {}
    for objective in OBJECTIVES:
        exact = float(team_value(model, pols, objective,
                                 [tuple(int(v) for v in row) for row in joint_start]))
        b_est, b_se = batch_run.share(objective)
        e_est, e_se = _engine_long_run(model, pols, objective, engine_intruders[objective],
                                       chains, arrivals, burn_in, seed, joint_start)
        objectives[objective] = {
            "exact": exact, "joint_chain": own[objective],
            "batch": b_est, "batch_se": b_se, "batch_z": _z(b_est, exact, b_se),
            "engine": e_est, "engine_se": e_se, "engine_z": _z(e_est, exact, e_se)}
    description = {"num_segments": big_n, "num_robots": k, "tau": model.tau,
                   "penetration_time": model.penetration_time, "topology": model.topology,
                   "territories": [list(p) for p in model.territories],
                   "sensing": [[int(o), float(q)] for o, q in model.sensing_profile.items()],
                   "coupling": model.coupling,
                   "policies": [p.tolist() for p in pols], "start": joint_start.tolist(),
                   "seed": seed, "chains": chains, "arrivals": arrivals, "burn_in": burn_in}
    return TeamValidation(description, float(z_limit), n, engine_n, start_arr.tolist(),
                          exact_cells, batch_cells, engine_cells, objectives)


def _z(estimate: float, exact: float, se: float) -> float:
    if se > 0.0 and math.isfinite(se):
        return (estimate - exact) / se
    return 0.0 if abs(estimate - exact) < 1e-12 else math.inf


def format_team_report(result: TeamValidation) -> str:
    """The validation as a short table."""
    m = result.model
    lines = [f"team validation: N={m['num_segments']}, k={m['num_robots']}, tau={m['tau']}, "
             f"t={m['penetration_time']}, {m['topology']}, territories {m['territories']}, "
             f"sensing {dict((int(o), p) for o, p in m['sensing'])}, {m['coupling']}",
             f"cells: {len(result.starts)} joint start states x {m['num_segments']} segments",
             f"  batch simulator  n={result.n:,} per cell: max |z| "
             f"{np.abs(result.cell_z('batch')).max():.2f}",
             f"  engine           n={result.engine_n:,} per cell: max |z| "
             f"{np.abs(result.cell_z('engine')).max():.2f}",
             f"objectives ({m['chains']} patrols x {m['arrivals']:,} arrival steps after "
             f"{m['burn_in']:,}):",
             "  objective    team_value  joint chain      batch (z)          engine (z)"]
    for name, row in result.objectives.items():
        lines.append(f"  {name:<11} {row['exact']:.6f}    {row['joint_chain']:.6f}    "
                     f"{row['batch']:.4f} ({row['batch_z']:+.2f})   "
                     f"{row['engine']:.4f} ({row['engine_z']:+.2f})")
    lines.append(f"PASSED: every |z| <= {result.z_limit}" if result.passed
                 else f"FAILED: some |z| > {result.z_limit}")
    return "\n".join(lines)
