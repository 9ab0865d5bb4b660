"""Choosing a patrol policy: FindP (best constant p), the table OpP, per-state optimisation.

``find_p``
    The constant straight-probability p maximising an objective of :mod:`analytic.objectives`,
    globally on [0, 1]. On the open interval every state is recurrent and each ppd is a
    polynomial in p of degree at most ``t - 1`` with values in [0, 1]; the long-run frequencies of
    a constant policy have a closed form (weight 1 on every free state and on the mid-turn states
    of forced turns, ``1 - p`` on those of optional turns, normalised). Bernstein's and Markov's
    inequalities then bound the slope of the objective on any sub-interval, which certifies
    which grid cells cannot hold the maximum. Surviving cells are bisected, then refined by a
    shrinking local grid. p = 0 and p = 1, where the recurrent states change, are evaluated
    separately with the exact engine.
``opp_table``
    The paper's table OpP (its Algorithm 3): the best constant p for every free start state.
``optimize_policy``
    The best per-state policy found (see its docstring for the method).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from analytic._batched import P_TOLERANCE, _Chain, _chain_of, _find_p, _Problem, _problem
from analytic._exact_batch import _exact_values, _recurrent_masks, _structure_key
from analytic._polish import _coordinate_polish, _maxmin_polish
from analytic._relaxation import _gradient_ascent, _logit, _mirror, _snap, _TorchObjective
from analytic.errors import ParameterError
from analytic.model import (
    FloatArray,
    SectionModel,
    check_int,
)
from analytic.objectives import model_value

__all__ = ["P_TOLERANCE", "RELAXATION_ENTRIES", "SEARCH_SEEDS", "SEARCH_SETTINGS",
           "OptimizedPolicy", "best_optimized_policy", "check_restarts", "find_p", "opp_table",
           "optimize_policy", "optimize_policy_runs"]

#: most float64 entries the gradient stage may hold (restarts x states x d x t; 400 MB):
#: torch's autograd keeps the ppd of every step of the recursion
RELAXATION_ENTRIES = 50_000_000
#: stage 5 tries the grids 1/2 .. 1/64
_ROUNDING_GRIDS = 64
#: distinct graphs whose best candidate gets the exact polish in optimize_policy
_POLISHED_GRAPHS = 3


def find_p(d: int, t: int, tau: int = 1, p_d: float = 1.0, objective: str = "strong",
           topology: str = "line", start: tuple[int, int, int] | None = None, *,
           patience: int | None = None) -> tuple[float, float]:
    """FindP: the constant straight-probability maximising an objective, globally.

    Parameters
    ----------
    d, t : int
        Segments per section (>= 2 when ``tau = 0``), penetration time (each >= 1).
    tau : int
        Turn cost, >= 0 (0: free turns).
    p_d : float
        Detection probability per step, in (0, 1].
    objective : {"strong", "strong_avg", "weak", "blind", "patient"}
        As in :func:`analytic.objectives.policy_value`.
    topology : {"line", "ring"}
    start : (pos, h, c), optional
        None: the long-run objective from ``(0, 0, 0)``; a state: the value at that state
        (one entry of the table OpP); for ``"blind"`` the patrol's start.
    patience : int, optional
        H >= 0 for ``"patient"`` (required there, refused elsewhere).

    Returns
    -------
    p : float
        The maximiser, within 1e-6 of the true one (values equal to 1e-12: an end point 0 or 1
        if one of them is among them, else the smallest such p).
    value : float
        Its exact objective value (:func:`analytic.objectives.policy_value`).
    """
    problem = _problem(d, t, tau, p_d, objective, topology, start, patience)
    check_find_p_size(problem.model)
    return _find_p(problem, _chain_of(problem.model))


#: FindP's certified search costs about this many ppd tables' work (measured on the shared
#: development machine: 2,000 to 19,000 for d = 8..64; the low end, so that what is refused
#: surely is over the limit)
FINDP_TABLES = 4096
#: FindP's peak memory in ppd tables (measured: 6.2 GB for d = 11000, whose table is 1.9 GB)
FINDP_TABLE_COPIES = 3


def check_find_p_size(model: SectionModel) -> None:
    """Refuse a FindP search over :data:`analytic.ppd.WORK_LIMIT` or the table memory limit.

    Raises
    ------
    ParameterError
        On ``d`` for memory (``FINDP_TABLE_COPIES`` tables over ``TABLE_BYTES_LIMIT``), on
        ``t`` for work (``FINDP_TABLES`` tables' ``t * 2 * d * d`` updates over ``WORK_LIMIT``).
    """
    from analytic.ppd import TABLE_BYTES_LIMIT, WORK_LIMIT, table_bytes, table_work

    memory = FINDP_TABLE_COPIES * table_bytes(model)
    if memory > TABLE_BYTES_LIMIT:
        raise ParameterError("d", f"d={model.d}: FindP would hold about {memory / 2**30:.1f} GiB "
                                  f"({FINDP_TABLE_COPIES} ppd tables), over the limit of "
                                  f"{TABLE_BYTES_LIMIT / 2**30:.1f} GiB")
    work = FINDP_TABLES * table_work(model)
    if work > WORK_LIMIT:
        raise ParameterError("t", f"t={model.t}, d={model.d}: FindP's search would take about "
                                  f"{work:.2e} state-target updates ({FINDP_TABLES} ppd tables "
                                  f"of t * 2 * d * d), over the limit of {WORK_LIMIT:.0e}")


def opp_table(d: int, t: int, tau: int = 1, p_d: float = 1.0, objective: str = "strong",
              topology: str = "line", *, patience: int | None = None
              ) -> tuple[FloatArray, FloatArray]:
    """The paper's table OpP: the best constant p at every free start state.

    Parameters
    ----------
    d, t, tau, p_d, objective, topology, patience
        As in :func:`find_p`.

    Returns
    -------
    best_p, value : ndarray, float64, shape (d, 2)
        ``[pos, h]``: :func:`find_p` with ``start=(pos, h, 0)``.
    """
    base = _problem(d, t, tau, p_d, objective, topology, None, patience)
    model = base.model
    chain = _chain_of(model)
    best_p = np.empty((model.d, 2))
    value = np.empty((model.d, 2))
    for pos in range(model.d):
        for h in range(2):
            problem = _Problem(model, base.objective, (pos, h, 0), base.patience)
            best_p[pos, h], value[pos, h] = _find_p(problem, chain)
    return best_p, value


@dataclass(frozen=True)
class OptimizedPolicy:
    """Result of :func:`optimize_policy`.

    Attributes
    ----------
    straight : ndarray, float64, shape (d, 2)
        The per-state straight-probabilities. The model ignores the entries of forced turns
        (outward-facing line ends); they are set to 0 here, since the robot always turns there.
        With free turns (``tau = 0``) the inward-facing ends cannot turn: set to 1.
    value : float
        Its exact value (:func:`analytic.objectives.policy_value`).
    objective : str
    find_p : float
        FindP's constant p for the same problem (the baseline).
    find_p_value : float
        Its value; ``value >= find_p_value`` always.
    source : str
        Which stage produced the winner: ``"find_p"``, ``"sweep"``, ``"gradient"``,
        ``"snapped"`` or ``"polished"``.
    evaluations : int
        Policies evaluated exactly.
    patience : int or None
        H of the objective ``"patient"`` (None for the others).
    """

    straight: FloatArray
    value: float
    objective: str
    find_p: float
    find_p_value: float
    source: str
    evaluations: int
    patience: int | None = None

    @property
    def improvement(self) -> float:
        """``value - find_p_value`` (>= 0)."""
        return self.value - self.find_p_value


def _initial_logits(problem: _Problem, best_p: float, restarts: int,
                    rng: np.random.Generator) -> FloatArray:
    """Restart points: FindP, near-sweep, random, their mirror images, FindP plus noise."""
    d = problem.model.d
    starts = [np.full((d, 2), best_p), np.full((d, 2), 0.95)]
    randoms = rng.uniform(0.05, 0.95, size=(max(1, restarts // 2), d, 2))
    mirrored = _mirror(randoms, problem.model.topology)
    for a, b in zip(randoms, mirrored, strict=True):
        starts.extend([a, b])
    while len(starts) < restarts:
        starts.append(np.clip(best_p + rng.normal(0.0, 0.15, size=(d, 2)), 0.02, 0.98))
    return _logit(np.stack(starts[:restarts]))


def optimize_policy(d: int, t: int, tau: int = 1, p_d: float = 1.0, objective: str = "strong",
                    topology: str = "line", start: tuple[int, int, int] | None = None, *,
                    seed: int = 0, restarts: int = 16, iterations: int = 300,
                    polish_sweeps: int = 4, patience: int | None = None) -> OptimizedPolicy:
    """The best per-state policy found for an objective (never worse than FindP).

    Method (the objective is a max-min of polynomials in the 2d choices, with kinks, and for
    ``"strong"`` it also depends on which states are recurrent, which only exact 0/1 choices
    change):

    1. FindP's constant policy and the deterministic sweep are the baseline candidates.
    2. Gradient ascent (torch float64, exact gradients by autograd) on a soft minimum whose
       temperature is annealed, over the logits of the choices, from ``restarts`` starting
       points (FindP, near-sweep, random and their mirror images, FindP plus noise), with every
       state counted as recurrent; for ``"strong"`` half of them let rarely visited states fade
       out of the soft minimum (a relaxation of transience).
    3. Each result is snapped at several thresholds (entries near 0 or 1 set exactly), which can
       make weak states transient; the best distinct graphs, and their mirror-symmetrised
       versions, are optimised again at lower temperature with the 0/1 entries frozen and only
       their recurrent states counted.
    4. The best candidates of three distinct graphs get an exact polish: for ``"strong"``, ascent
       along the least-norm point of the hull of the gradients of the nearly-active ppd
       polynomials (joint moves that pass the kinks), and for every objective a coordinate-wise
       search (0, 1 and a shrinking grid for each choice), evaluated by the exact numpy engine.
    5. The best policy rounded to the grids of step 1/n, n = 2..64, kept where strictly better
       (an optimum on a kink is often a simple fraction the polish only approaches).

    Every candidate is evaluated exactly; the best is returned with its value recomputed by
    :func:`analytic.objectives.policy_value`. It is a heuristic: with ``tau > 1`` in particular
    the result can depend on ``seed``.

    Parameters
    ----------
    d, t, tau, p_d, objective, topology, start, patience
        As in :func:`find_p`.
    seed : int
        Seeds the random restarts (the result is reproducible for a given seed).
    restarts : int
        Gradient-ascent starting points, >= 2.
    iterations : int
        Adam steps of the first gradient stage, >= 1.
    polish_sweeps : int
        Most passes of the coordinate polish over all choices, >= 0.

    Returns
    -------
    OptimizedPolicy
    """
    problem = _problem(d, t, tau, p_d, objective, topology, start, patience)
    seed = check_int("seed", seed, 0)
    restarts = check_int("restarts", restarts, 2)
    iterations = check_int("iterations", iterations, 1)
    polish_sweeps = check_int("polish_sweeps", polish_sweeps, 0)
    model = problem.model
    check_restarts(problem.model, restarts, problem.patience)
    chain = _chain_of(model)
    best_p, best_p_value = _find_p(problem, chain)
    baseline = np.full((model.d, 2), best_p)
    candidates: list[tuple[float, str, FloatArray]] = [(best_p_value, "find_p", baseline)]
    sweep = np.ones((model.d, 2))
    candidates.append((float(_exact_values(problem, chain, sweep[None])[0]), "sweep", sweep))
    evaluations = 1
    if model.d > 1 and model.t > 1:
        evaluations += _search(problem, chain, best_p, candidates, seed, restarts, iterations,
                               polish_sweeps)
    # Highest value first; among equal values keep the earlier (simpler) candidate.
    _, source, straight = max(candidates, key=lambda c: c[0])
    straight = straight.copy()
    straight[chain.free_pos[chain.forced], chain.free_h[chain.forced]] = 0.0  # ignored there
    inward = chain.is_free & ~chain.forced & ~chain.choice  # tau = 0: cannot turn there
    straight[chain.free_pos[inward], chain.free_h[inward]] = 1.0
    exact = model_value(model, straight, problem.objective, problem.start,
                        patience=problem.patience)
    if exact < best_p_value:  # pragma: no cover - the batched and exact engines agree
        straight, exact, source = baseline, best_p_value, "find_p"
    return OptimizedPolicy(straight=straight, value=exact, objective=problem.objective,
                           find_p=best_p, find_p_value=best_p_value, source=source,
                           evaluations=evaluations, patience=problem.patience)


#: the seeds and (restarts, iterations) settings of :func:`best_optimized_policy`: one run of
#: :func:`optimize_policy` per pair. On (d 12, t 20, tau 3, p_d 0.9) one run alone returned
#: 0.2457 to 0.3155 ``strong`` by seed and setting, on (8, 12, 2, 0.9) 0.2274 to 0.2473, and
#: the run with more restarts was not always the better (its random starts are others)
SEARCH_SEEDS: tuple[int, ...] = (0, 1, 2, 3)
SEARCH_SETTINGS: tuple[tuple[int, int], ...] = ((8, 150), (16, 300))


def optimize_policy_runs(d: int, t: int, tau: int = 1, p_d: float = 1.0,
                         objective: str = "strong", topology: str = "line",
                         start: tuple[int, int, int] | None = None, *,
                         seeds: Sequence[int] = SEARCH_SEEDS,
                         settings: Sequence[Sequence[int]] = SEARCH_SETTINGS,
                         patience: int | None = None
                         ) -> list[tuple[int, int, int, OptimizedPolicy]]:
    """:func:`optimize_policy` once per seed and ``(restarts, iterations)`` setting.

    Parameters
    ----------
    d, t, tau, p_d, objective, topology, start, patience
        As in :func:`optimize_policy`.
    seeds : sequence of int
        The seeds, each run with every setting (non-empty).
    settings : sequence of (int, int)
        ``(restarts, iterations)`` pairs (non-empty).

    Returns
    -------
    list of (seed, restarts, iterations, OptimizedPolicy)
        In the order seeds x settings.
    """
    checked = [check_int("seeds", s, 0) for s in seeds]
    pairs = [tuple(pair) for pair in settings]
    if not checked:
        raise ParameterError("seeds", "seeds must hold at least one seed, got none")
    if not pairs or any(len(pair) != 2 for pair in pairs):
        raise ParameterError("settings", f"settings must be a non-empty sequence of "
                                         f"(restarts, iterations) pairs, got {settings!r}")
    return [(seed, restarts, iterations,
             optimize_policy(d, t, tau, p_d, objective, topology, start, seed=seed,
                             restarts=restarts, iterations=iterations, patience=patience))
            for seed in checked for restarts, iterations in pairs]


def best_optimized_policy(d: int, t: int, tau: int = 1, p_d: float = 1.0,
                          objective: str = "strong", topology: str = "line",
                          start: tuple[int, int, int] | None = None, *,
                          seeds: Sequence[int] = SEARCH_SEEDS,
                          settings: Sequence[Sequence[int]] = SEARCH_SETTINGS,
                          patience: int | None = None) -> OptimizedPolicy:
    """The best of :func:`optimize_policy` over ``seeds`` x ``settings``
    (:func:`optimize_policy_runs`).

    :func:`optimize_policy` is a heuristic whose result depends on its seed and on how many
    random starts it draws, most where turns are expensive and sections long; a reference
    that others are measured against should not hang on one draw. The runs are independent,
    so the best value is never below that of any of them.

    Returns
    -------
    OptimizedPolicy
        The best run's result (the first of equal values, in the order seeds x settings).
    """
    runs = optimize_policy_runs(d, t, tau, p_d, objective, topology, start, seeds=seeds,
                                settings=settings, patience=patience)
    # max keeps the first of equal values
    return max((run[3] for run in runs), key=lambda result: result.value)


def check_restarts(model: SectionModel, restarts: int, patience: int | None = None,
                   parameter: str = "d") -> None:
    """Refuse ``optimize_policy``'s gradient stage over :data:`RELAXATION_ENTRIES` entries
    (autograd keeps every step), from the numbers alone: callers that start workers check it
    before their pool (``parameter``: the name to blame)."""
    if model.d < 2 or model.t < 2:
        return  # no gradient stage
    entries = restarts * model.num_states * (model.d * model.t + (patience or 0))
    if entries > RELAXATION_ENTRIES:
        lead = "" if parameter == "d" else f"{parameter}={restarts}: "
        raise ParameterError(
            parameter, f"{lead}d={model.d}, t={model.t}: the gradient stage of optimize_policy "
                       f"would hold about {entries:.2e} float64 entries "
                       f"({8 * entries / 2**30:.1f} GiB: restarts x states x d x t), over the "
                       f"limit of {RELAXATION_ENTRIES:.0e}; use find_p, or fewer restarts")


def _refine_graphs(problem: _Problem, chain: _Chain, engine: _TorchObjective,
                   seeds: FloatArray, candidates: list[tuple[float, str, FloatArray]],
                   iterations: int) -> int:
    """Gradient ascent with each seed's exact 0/1 entries frozen and its recurrent states only.

    Appends the results (and their snapped versions) to ``candidates``; returns evaluations.
    """
    frozen = (seeds <= 0.0) | (seeds >= 1.0)
    masks, single = _recurrent_masks(problem, chain, seeds)
    if problem.uses_frequencies:
        seeds, frozen, masks = seeds[single], frozen[single], masks[single]
    if not seeds.shape[0]:
        return 0
    refined = _gradient_ascent(engine, _logit(seeds), frozen, seeds, masks, iterations,
                               (5e-3, 2e-4), 0.02)
    refined = np.concatenate([refined] + [_snap(refined, th) for th in (0.01, 0.05)])
    values = _exact_values(problem, chain, refined)
    for v, pol in zip(values, refined, strict=True):
        candidates.append((float(v), "gradient", pol))
    return int(refined.shape[0])


def _search(problem: _Problem, chain: _Chain, best_p: float,
            candidates: list[tuple[float, str, FloatArray]], seed: int, restarts: int,
            iterations: int, polish_sweeps: int) -> int:
    """Stages 2-4 of :func:`optimize_policy`; appends to ``candidates``, returns evaluations."""
    import torch

    # Small tensors: intra-op threads only add contention (measured 20x slower on 2 busy cores).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _search_single_thread(problem, chain, best_p, candidates, seed, restarts,
                                     iterations, polish_sweeps)
    finally:
        torch.set_num_threads(threads)


def _search_single_thread(problem: _Problem, chain: _Chain, best_p: float,
                          candidates: list[tuple[float, str, FloatArray]], seed: int,
                          restarts: int, iterations: int, polish_sweeps: int) -> int:
    rng = np.random.default_rng(seed)
    engine = _TorchObjective(problem, chain)
    hot = (0.05, 1e-3)
    logits = _initial_logits(problem, best_p, restarts, rng)
    # every state recurrent but the inward ends with free turns (never re-entered)
    everything = np.repeat(chain.interior_recurrent[None, :], logits.shape[0], axis=0)
    nothing = np.zeros(logits.shape, dtype=bool)
    fading = None
    if problem.start is None and problem.spec.max_min(at_state=False):
        fading = np.arange(logits.shape[0]) % 2 == 1  # every other restart
    ascended = _gradient_ascent(engine, logits, nothing, np.zeros(logits.shape), everything,
                                iterations, hot, 0.08, fading)
    pool = [ascended] + [_snap(ascended, th) for th in (0.01, 0.05, 0.15, 0.3)]
    batch = np.concatenate(pool)
    values = _exact_values(problem, chain, batch)
    evaluations = batch.shape[0]
    labels = ["gradient"] * restarts + ["snapped"] * (batch.shape[0] - restarts)
    for v, label, pol in zip(values, labels, batch, strict=True):
        candidates.append((float(v), label, pol))
    # Stage 3: re-optimise the best distinct graphs with their exact 0/1 entries frozen.
    order = np.argsort(-values, kind="stable")
    chosen: list[int] = []
    seen: set[bytes] = set()
    for i in order:
        key = _structure_key(chain, batch[i])
        if key not in seen:
            seen.add(key)
            chosen.append(int(i))
        if len(chosen) == max(2, restarts // 4):
            break
    # The problem is mirror-symmetric (start aside): also try the symmetrised seeds.
    seeds = batch[chosen]
    symmetric = 0.5 * (seeds + _mirror(seeds, problem.model.topology))
    evaluations += _refine_graphs(problem, chain, engine, np.concatenate([seeds, symmetric]),
                                  candidates, max(50, iterations // 2))
    # Stage 4: exact polish of the best candidates of distinct graphs: joint max-min steps
    # (they pass kinks), coordinate-wise search (it reaches 0/1 choices), max-min again.
    max_min = problem.spec.max_min(at_state=problem.start is not None)
    ranked = sorted(candidates, key=lambda c: -c[0])
    polished_graphs: set[bytes] = set()
    for value, _, policy in ranked:
        if len(polished_graphs) == _POLISHED_GRAPHS or polish_sweeps == 0:
            break
        key = _structure_key(chain, policy)
        if key in polished_graphs:
            continue
        polished_graphs.add(key)
        new_policy, new_value = policy, value
        if max_min:
            new_policy, new_value, count = _maxmin_polish(problem, chain, new_policy, new_value)
            evaluations += count
        new_policy, new_value, count = _coordinate_polish(problem, chain, new_policy, new_value,
                                                          polish_sweeps)
        evaluations += count
        if max_min:
            new_policy, new_value, count = _maxmin_polish(problem, chain, new_policy, new_value)
            evaluations += count
        if new_value > value:
            candidates.append((new_value, "polished", new_policy))
    # Stage 5: a max-min optimum sits on a kink that the polish approaches but does not hit
    # (0.5036 where 0.5 is exact, 0.523810 where 11/21 is); the best policy rounded to the
    # grids of step 1/n often lands on it. A rounding replaces the best only if strictly better.
    best_policy = max(candidates, key=lambda c: c[0])[2]
    rounded = np.stack([np.round(best_policy * n) / n for n in range(2, _ROUNDING_GRIDS + 1)])
    values = _exact_values(problem, chain, rounded)
    evaluations += rounded.shape[0]
    for v, pol in zip(values, rounded, strict=True):
        candidates.append((float(v), "rounded", pol))
    return evaluations
