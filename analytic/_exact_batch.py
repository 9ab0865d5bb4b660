"""Exact objective values of a batch of policies, with recurrence handled per graph (private)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from analytic._batched import (
    _BATCH_ENTRIES,
    _batched_reductions,
    _Chain,
    _patient_values,
    _Problem,
    _straight_probabilities,
)
from analytic.errors import ParameterError
from analytic.model import FloatArray
from analytic.objective_registry import LongRun
from analytic.objectives import (
    CHAIN_STATES_LIMIT,
    PolicyChain,
    reachable_closed_classes,
    stationary_distribution,
)


def _structure_keys(chain: _Chain, policies: FloatArray) -> list[bytes]:
    """Per policy (B, d, 2): which choices are exactly 0, exactly 1 or between (its graph)."""
    p = policies[:, chain.free_pos[chain.is_free], chain.free_h[chain.is_free]]
    code = np.where(p <= 0.0, 0, np.where(p >= 1.0, 2, 1)).astype(np.int8)
    code[:, ~chain.choice[chain.is_free]] = 3  # no choice there: the entry does not matter
    return [row.tobytes() for row in code]


def _structure_key(chain: _Chain, policy: FloatArray) -> bytes:
    """:func:`_structure_keys` of one policy (d, 2)."""
    return _structure_keys(chain, policy[None])[0]


def _closed_mask(problem: _Problem, chain: _Chain, policy: FloatArray, key: bytes
                 ) -> tuple[NDArray[np.bool_], int]:
    """States of the closed classes reachable from the start, and how many classes (cached).

    Policies with the same graph (``key``, :func:`_structure_key`) have the same classes.
    """
    start = problem.patrol_start
    cached = chain.closed_classes.get((key, start))
    if cached is None:
        model = problem.model
        classes = reachable_closed_classes(model.d, model.tau, policy, model.topology, start)
        mask = np.zeros(chain.n, dtype=bool)
        for comp in classes:
            mask[comp] = True
        mask.setflags(write=False)
        cached = chain.closed_classes[(key, start)] = (mask, len(classes))
    return cached


def _exact_values(problem: _Problem, chain: _Chain, policies: FloatArray) -> FloatArray:
    """Exact objective of a batch of policies (B, d, 2) -> (B,), with recurrence handled.

    Policies that share a graph (the same entries at 0, at 1 and in between) share their
    recurrent states, so recurrence is worked out once per graph; long-run frequencies are
    then one batched GTH solve per graph on its closed class (or the general Cesàro
    computation when more than one closed class is reachable).
    """
    model = problem.model
    s = problem.start_index
    spec = problem.spec
    if s is not None:  # the per-location view: one state's value
        strong, weak, _ = _batched_reductions(model, chain, policies)
        values = strong if spec.strong else weak
        if spec.takes_patience:
            values = _patient_values(problem, chain, policies, values)
        return values[:, s].copy()
    batch = policies.shape[0]
    recurrent = np.zeros((batch, chain.n), dtype=bool)
    freq = np.zeros((batch, chain.n))
    groups: dict[bytes, list[int]] = {}
    for b, key in enumerate(_structure_keys(chain, policies)):
        groups.setdefault(key, []).append(b)
    for key, members in groups.items():
        idx = np.asarray(members)
        mask, count = _closed_mask(problem, chain, policies[members[0]], key)
        recurrent[idx] = mask
        if not problem.uses_frequencies:
            continue
        if count == 1:
            freq[idx] = _class_frequencies(chain, policies[idx], mask)
        else:  # several closed classes reachable: the general Cesàro computation
            freq[idx] = np.stack([
                PolicyChain(model, policies[b], problem.patrol_start).frequencies.ravel()
                for b in members])
    blind = spec.long_run is LongRun.BLIND
    strong, weak, average = _batched_reductions(model, chain, policies, freq if blind else None)
    if blind and average is not None:
        return average.min(axis=1)
    values = strong if spec.strong else weak
    if spec.long_run is LongRun.WORST_RECURRENT:
        return np.where(recurrent, values, np.inf).min(axis=1)
    if spec.takes_patience:
        values = _patient_values(problem, chain, policies, values)
    return np.sum(freq * values, axis=1)


def _class_frequencies(chain: _Chain, policies: FloatArray, mask: NDArray[np.bool_]
                       ) -> FloatArray:
    """Stationary distributions (B, n) of a batch sharing one closed class ``mask`` (GTH)."""
    members = np.nonzero(mask)[0]
    if members.size > CHAIN_STATES_LIMIT:
        raise ParameterError(
            "d", f"d={chain.d}: a closed class of {members.size} states is over the limit of "
                 f"{CHAIN_STATES_LIMIT} states for the dense stationary solve")
    p = _straight_probabilities(chain, policies)[:, members]  # (B, r)
    position = -np.ones(chain.n, dtype=np.int64)
    position[members] = np.arange(members.size)
    nxt_s = position[chain.straight_next[members]]
    nxt_t = position[chain.turn_next[members]]
    r = members.size
    batch = policies.shape[0]
    rows = np.arange(r)
    freq = np.zeros((batch, chain.n))
    step = max(1, _BATCH_ENTRIES // (r * r))  # the memory budget of the batched engine
    for lo in range(0, batch, step):
        chunk = p[lo:lo + step]
        matrix = np.zeros((chunk.shape[0], r, r))
        # rows are distinct, so each fancy-indexed += touches every entry at most once
        matrix[:, rows, nxt_s] += chunk
        matrix[:, rows, nxt_t] += 1.0 - chunk
        freq[lo:lo + step, members] = stationary_distribution(matrix)
    return freq


def _recurrent_masks(problem: _Problem, chain: _Chain, policies: FloatArray
                     ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Recurrent states (B, n) of each policy and whether it has a single closed class (B,)."""
    masks = np.zeros((policies.shape[0], chain.n), dtype=bool)
    single = np.zeros(policies.shape[0], dtype=bool)
    for b, key in enumerate(_structure_keys(chain, policies)):
        mask, count = _closed_mask(problem, chain, policies[b], key)
        masks[b], single[b] = mask, count == 1
    return masks, single
