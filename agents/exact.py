"""Exact long-run detected share of each intruder model against a policy (one section).

For one robot in its section (or the coordinated team, whose robots share one state, so the
fence is k copies of the section) the long-run share of intruders detected is:

* ``random``: the ``weak`` objective of :func:`analytic.objectives.policy_value`;
* ``full_knowledge``: ``strong_avg``;
* ``full_knowledge_timed``: ``strong``;
* ``partial_knowledge``: computed here. That intruder knows the policy, not the state, and picks
  the unoccupied segment of minimal long-run average ppd ``a_j = sum_s pi(s) ppd_j(s)``. Which
  segment that is depends on where the robot stands (it cannot pick the robot's own segment), so
  its detected share is ``sum_s pi(s) * mean_{j in J(s)} ppd_j(s)`` with ``J(s)`` the tied
  minimisers of ``a_j`` over ``j != pos(s)`` -- not ``min_j a_j``: when the robot stands on the
  overall weakest segment the intruder must take another one, and the ppd it meets there is
  the one *given* the robot's current state, not the average.
* ``blind``: the ``blind`` objective, ``min_j a_j`` over *all* segments: the blind intruder is
  not bound to unoccupied segments, so the robot's position does not restrict its pick.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from analytic.model import SectionModel, as_policy
from fence_env.intruders import INTRUDER_NAMES, TIE_TOLERANCE

if TYPE_CHECKING:
    from analytic.objectives import PolicyChain

#: the intruders the trainer trains against and the evaluation report measures (all of
#: fence_env's intruder models)
INTRUDERS: tuple[str, ...] = tuple(INTRUDER_NAMES)
#: the long-run objective of docs/model.md that each intruder model realises
INTRUDER_OBJECTIVE: dict[str, str] = {
    "random": "weak",
    "full_knowledge": "strong_avg",
    "full_knowledge_timed": "strong",
    "blind": "blind",
}
#: the key of the timed intruder with a finite patience in :func:`all_intruder_values`
PATIENT = "patient"


def check_intruder(intruder: object) -> str:
    if not isinstance(intruder, str) or intruder not in INTRUDER_NAMES:
        raise ValueError(f"intruder must be one of {INTRUDER_NAMES}, got {intruder!r}")
    return intruder


def partial_knowledge_value(section: SectionModel, straight: ArrayLike) -> float:
    """Long-run detected share of the partial-knowledge intruder (see the module docstring).

    Parameters
    ----------
    section : SectionModel
    straight : float or array_like, shape (d, 2)

    Returns
    -------
    float
    """
    from analytic.objectives import PolicyChain

    return _partial_knowledge_of(PolicyChain(section, as_policy(straight, section.d)))


def _partial_knowledge_of(chain: PolicyChain) -> float:
    d = chain.model.d
    if d == 1:
        return 1.0  # no free segment: nobody can enter (as analytic.objectives defines it)
    freq, table = chain.frequencies, chain.table  # (d, 2, tau), (d, 2, tau, d)
    # a_j with the robot's own segment excluded, for every robot position: (d, d)
    masked = np.where(np.eye(d, dtype=bool), np.inf, chain.average_ppd[None, :])
    lowest = masked.min(axis=1, keepdims=True)
    chosen = masked <= lowest + TIE_TOLERANCE  # (pos, j): tied minimisers J(pos)
    weights = chosen / chosen.sum(axis=1, keepdims=True)  # uniform over the ties
    per_state = np.einsum("phcj,pj->phc", table, weights)
    return float(np.sum(freq * per_state))


def blind_value(section: SectionModel, straight: ArrayLike) -> float:
    """Long-run detected share of the blind intruder: ``min_j a_j`` over every segment.

    The ``blind`` objective of :func:`analytic.objectives.model_value`.
    """
    from analytic.objectives import model_value

    return float(model_value(section, as_policy(straight, section.d), "blind"))


def intruder_value(section: SectionModel, straight: ArrayLike, intruder: str) -> float:
    """Exact long-run detected share of ``intruder`` against the policy ``straight``.

    Parameters
    ----------
    section : SectionModel
    straight : float or array_like, shape (d, 2)
    intruder : {"random", "full_knowledge", "full_knowledge_timed", "partial_knowledge", "blind"}

    Returns
    -------
    float
        The share for one section; also the coordinated team's, whose robots share one state.
    """
    from analytic.objectives import model_value

    intruder = check_intruder(intruder)
    if intruder == "partial_knowledge":
        return partial_knowledge_value(section, straight)
    if intruder == "blind":
        return blind_value(section, straight)
    return model_value(section, straight, INTRUDER_OBJECTIVE[intruder])


def all_intruder_values(section: SectionModel, straight: ArrayLike,
                        patience: int | None = None) -> dict[str, float]:
    """:func:`intruder_value` for every intruder model, in :data:`INTRUDERS` order.

    The table is checked once, here, for all of them. With ``patience`` H the values end with
    :data:`PATIENT`: the timed intruder that waits at most H steps (the ``patient`` objective).
    """
    from analytic.objectives import PolicyChain

    # one chain for all: its ppd table and long-run frequencies are solved once (this runs
    # after every training update)
    chain = PolicyChain(section, as_policy(straight, section.d))
    values = {name: _partial_knowledge_of(chain) if name == "partial_knowledge"
              else float(chain.value(INTRUDER_OBJECTIVE[name])) for name in INTRUDERS}
    if patience is not None:
        values[PATIENT] = float(chain.value("patient", patience=patience))
    return values


def trained_value(values: Mapping[str, float], intruder: str, patience: int | None) -> float:
    """The value a run is trained for, of :func:`all_intruder_values`' ``values``: the patient
    intruder's with a patience, else ``intruder``'s."""
    return float(values[PATIENT] if patience is not None else values[intruder])
