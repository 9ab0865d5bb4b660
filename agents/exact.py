"""Exact long-run detected share of each intruder model against a policy (one section).

For one robot in its section (or the coordinated team, whose robots share one state, so the
fence is k copies of the section) the long-run share of intruders detected is:

* ``random``: the ``weak`` objective of :func:`analytic.objectives.policy_value`;
* ``full_knowledge``: ``strong_avg``;
* ``full_knowledge_timed``: ``strong``;
* ``partial_knowledge``: :func:`fence_env.intruders.partial_knowledge_share` (its registry
  entry's exact value; no objective describes it);
* ``blind``: the ``blind`` objective, ``min_j a_j`` over *all* segments: the blind intruder is
  not bound to unoccupied segments, so the robot's position does not restrict its pick.

Each model's share comes from its entry in :data:`fence_env.intruders.INTRUDER_REGISTRY` (its
objective, or its exact value): a newly registered model is scored here with no change.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from numpy.typing import ArrayLike

from analytic.model import SectionModel, as_policy
from fence_env.intruders import INTRUDER_REGISTRY, IntruderSpec, partial_knowledge_share

if TYPE_CHECKING:
    from analytic.objectives import PolicyChain


def exact_intruders() -> tuple[str, ...]:
    """The registered intruder models whose exact detected share is known (an objective or an
    exact value of their :class:`~fence_env.intruder_base.IntruderSpec`), in registry order."""
    return tuple(spec.name for spec in INTRUDER_REGISTRY if spec.has_exact_value)


#: the intruders the trainer trains against and the evaluation report measures: every model of
#: :data:`fence_env.intruders.INTRUDER_REGISTRY` with an exact share (a snapshot at import;
#: :func:`exact_intruders` for the models registered later too)
INTRUDERS: tuple[str, ...] = exact_intruders()
#: the long-run objective of docs/model.md that each intruder model realises (a snapshot at
#: import of :meth:`~fence_env.intruder_base.IntruderRegistry.objectives`)
INTRUDER_OBJECTIVE: dict[str, str] = dict(INTRUDER_REGISTRY.objectives())
#: the key of the timed intruder with a finite patience in :func:`all_intruder_values`
PATIENT = "patient"


def check_intruder(intruder: object) -> str:
    """``intruder`` if it names a model of :func:`exact_intruders`, else ``ValueError``."""
    names = exact_intruders()
    if not isinstance(intruder, str) or intruder not in names:
        raise ValueError(f"intruder must be one of {names}, got {intruder!r}")
    return intruder


def partial_knowledge_value(section: SectionModel, straight: ArrayLike) -> float:
    """Long-run detected share of the partial-knowledge intruder
    (:func:`fence_env.intruders.partial_knowledge_share`).

    Parameters
    ----------
    section : SectionModel
    straight : float or array_like, shape (d, 2)

    Returns
    -------
    float
    """
    from analytic.objectives import PolicyChain

    return partial_knowledge_share(PolicyChain(section, as_policy(straight, section.d)))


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
    intruder : str
        A model of :func:`exact_intruders` (``"random"``, ``"full_knowledge"``,
        ``"full_knowledge_timed"``, ``"partial_knowledge"``, ``"blind"``, ...).

    Returns
    -------
    float
        The share for one section; also the coordinated team's, whose robots share one state.
    """
    from analytic.objectives import PolicyChain, model_value

    spec = INTRUDER_REGISTRY.spec(check_intruder(intruder))
    if spec.exact_value is None and spec.objective is not None:
        return model_value(section, straight, spec.objective)
    return _share(spec, PolicyChain(section, as_policy(straight, section.d)))


def all_intruder_values(section: SectionModel, straight: ArrayLike,
                        patience: int | None = None) -> dict[str, float]:
    """:func:`intruder_value` for every intruder model of :func:`exact_intruders`, in its order.

    The table is checked once, here, for all of them. With ``patience`` H the values end with
    :data:`PATIENT`: the timed intruder that waits at most H steps (the ``patient`` objective).
    """
    from analytic.objectives import PolicyChain

    # one chain for all: its ppd table and long-run frequencies are solved once (this runs
    # after every training update)
    chain = PolicyChain(section, as_policy(straight, section.d))
    values = {spec.name: _share(spec, chain) for spec in INTRUDER_REGISTRY
              if spec.has_exact_value}
    if patience is not None:
        values[PATIENT] = float(chain.value("patient", patience=patience))
    return values


def _share(spec: IntruderSpec, chain: PolicyChain) -> float:
    """The exact share of the model ``spec`` against the policy of ``chain``."""
    if spec.exact_value is not None:
        return float(spec.exact_value(chain))
    if spec.objective is None:
        raise ValueError(f"intruder {spec.name!r} has no exact detected share (its registry "
                         f"entry gives neither an objective nor an exact value)")
    return float(chain.value(spec.objective))


def trained_value(values: Mapping[str, float], intruder: str, patience: int | None) -> float:
    """The value a run is trained for, of :func:`all_intruder_values`' ``values``: the patient
    intruder's with a patience, else ``intruder``'s."""
    return float(values[PATIENT] if patience is not None else values[intruder])
