"""The registry of objectives: each one a declared :class:`ObjectiveSpec`, registered here.

An objective of docs/model.md ("Objectives") is the value of a patrol against one kind of
intruder. Every evaluator of the project (one section: :mod:`analytic.objectives` and the
optimiser's batched and relaxed forms; teams: :mod:`analytic.team`,
:mod:`analytic.team_optimize`, :mod:`analytic.structured`) computes it from the same few
pieces, and reads which pieces from the objective's spec, never from its name:

* the **state value** (:class:`StateValue`) the intruder faces when it strikes at a state:
  the *strong* value (the least ppd over the unoccupied segments: it knows the state and picks
  the weakest segment) or the *weak* value (their mean: a random segment); ``None`` for an
  intruder that never sees the state;
* the **long-run aggregation** (:class:`LongRun`) over the patrol's long run: the worst
  recurrent state, the time average, the blind intruder's least average ppd over segments, or
  optimal stopping with a patience ``H`` (the intruder waits up to H steps for a good state).

The five objectives of the paper and the model are registered at the end of this module, one
line each. A new objective that combines these pieces in a new way is one more
:func:`register_objective` line (in its own module or here); every evaluator then accepts its
name. An objective needing a new kind of aggregation adds a :class:`LongRun` member and its
branch in each evaluator (they dispatch on :class:`LongRun` in one place each).

Names stay plain strings at the public boundary (``policy_value(..., "strong")``):
:func:`objective_spec` turns a name into its spec and raises a ``ParameterError`` naming
``objective`` and the value for a name nobody registered.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Literal

from analytic.errors import ParameterError


class StateValue(enum.Enum):
    """What one strike at a state is worth to the intruder (docs/model.md, "Objectives")."""

    #: the least ppd over the segments the robots do not occupy (it picks the weakest)
    STRONG = "strong"
    #: the mean ppd over the unoccupied segments (it picks one at random)
    WEAK = "weak"


class LongRun(enum.Enum):
    """How the state values are aggregated over the patrol's long run."""

    #: the least state value over the recurrent states (the intruder waits for the worst one)
    WORST_RECURRENT = "worst_recurrent"
    #: the time average of the state value (the intruder arrives at a random moment)
    AVERAGE = "average"
    #: ``min_j sum_s pi(s) ppd_j(s)``: the intruder never sees the state (no state value)
    BLIND = "blind"
    #: optimal stopping on the state values with patience H, time-averaged (needs ``patience``)
    STOPPING = "stopping"


#: how a team value splits over the fence's segments: ``"min"`` (a minimum over segments of
#: sub-team values), ``"sum"`` (a sum over segments: exact when every joint state leaves the
#: same number of segments unoccupied) or None (it needs the whole team's joint chain)
SegmentSplit = Literal["min", "sum"] | None


@dataclass(frozen=True)
class ObjectiveSpec:
    """One objective: its name and the pieces every evaluator computes it from.

    Parameters
    ----------
    name : str
        The name callers pass (``objective="strong"``); unique in the registry.
    state_value : StateValue or None
        The value of a strike at a state; None only with ``long_run=LongRun.BLIND``.
    long_run : LongRun
        The aggregation over the long run.
    summary : str
        One line for listings and docs.
    """

    name: str
    state_value: StateValue | None
    long_run: LongRun
    summary: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ParameterError(
                "name", f"name must be a non-empty identifier-like string, got {self.name!r}")
        if not isinstance(self.long_run, LongRun):
            raise ParameterError(
                "long_run", f"long_run must be a LongRun member, got {self.long_run!r}")
        if self.state_value is not None and not isinstance(self.state_value, StateValue):
            raise ParameterError(
                "state_value", f"state_value must be a StateValue member or None, got "
                               f"{self.state_value!r}")
        if (self.state_value is None) != (self.long_run is LongRun.BLIND):
            raise ParameterError(
                "state_value", f"state_value={self.state_value!r} with long_run="
                               f"{self.long_run!r}: the blind aggregation and only it has no "
                               f"state value")

    @property
    def takes_patience(self) -> bool:
        """Whether the objective needs ``patience=H`` (and refuses it otherwise)."""
        return self.long_run is LongRun.STOPPING

    @property
    def sees_state(self) -> bool:
        """Whether the intruder sees the robots' state (False: ``start`` is only where the
        patrol starts, and there is no per-location value)."""
        return self.state_value is not None

    @property
    def strong(self) -> bool:
        """Whether strikes are valued by the strong value (the least ppd of a state)."""
        return self.state_value is StateValue.STRONG

    @property
    def for_teams(self) -> bool:
        """Whether the team evaluators compute it (optimal stopping on a joint chain does not
        decompose along the fence: teams get bounds, :func:`analytic.team.team_patient_bounds`)."""
        return not self.takes_patience

    @property
    def segment_split(self) -> SegmentSplit:
        """How a team value splits over segments (see :data:`SegmentSplit`).

        The worst recurrent strong value is a minimum over segments of each sub-team's worst
        recurrent ppd; the blind value a minimum over segments of their average ppd; the time
        average of the weak value, with disjoint territories, a sum over segments. The others
        need the joint chain.
        """
        if self.long_run is LongRun.BLIND or (self.long_run is LongRun.WORST_RECURRENT
                                              and self.strong):
            return "min"
        if self.long_run is LongRun.AVERAGE and self.state_value is StateValue.WEAK:
            return "sum"
        return None

    def max_min(self, at_state: bool) -> bool:
        """Whether the value is a minimum of strong values (of ppd over states and segments):
        the worst recurrent strong value, or the strong value at one state (``at_state``, the
        per-location view). The optimiser's max-min steps and zero certificate use it."""
        if not self.strong or self.takes_patience:
            return False
        return at_state or self.long_run is LongRun.WORST_RECURRENT

    def uses_frequencies(self, at_state: bool) -> bool:
        """Whether the value depends on the long-run state frequencies (not with
        ``at_state``, the per-location view of an intruder that sees the state)."""
        if not self.sees_state:
            return True
        return not at_state and self.long_run is not LongRun.WORST_RECURRENT


_REGISTRY: dict[str, ObjectiveSpec] = {}
#: the names registered by this module (they cannot be unregistered)
_BUILT_IN: set[str] = set()


def register_objective(spec: ObjectiveSpec) -> ObjectiveSpec:
    """Add an objective to the registry; every evaluator accepts its name from then on.

    Parameters
    ----------
    spec : ObjectiveSpec

    Returns
    -------
    ObjectiveSpec
        ``spec`` (so a module can keep it: ``MINE = register_objective(ObjectiveSpec(...))``).

    Raises
    ------
    ParameterError
        Naming ``spec``: not an :class:`ObjectiveSpec`, or its name is taken.
    """
    if not isinstance(spec, ObjectiveSpec):
        raise ParameterError("spec", f"spec must be an ObjectiveSpec, got {spec!r}")
    if spec.name in _REGISTRY:
        raise ParameterError("spec", f"spec: an objective named {spec.name!r} is registered "
                                     f"already")
    _REGISTRY[spec.name] = spec
    return spec


def unregister_objective(name: str) -> None:
    """Remove an objective registered by :func:`register_objective` (not a built-in one).

    Raises
    ------
    ParameterError
        Naming ``name``: a built-in objective, or no objective of that name.
    """
    if name in _BUILT_IN:
        raise ParameterError("name", f"name={name!r} is a built-in objective; it stays")
    if name not in _REGISTRY:
        raise ParameterError("name", f"name={name!r}: no objective of that name is registered")
    del _REGISTRY[name]


def registered_objectives() -> tuple[str, ...]:
    """The names of every registered objective, in registration order."""
    return tuple(_REGISTRY)


def objective_spec(objective: object) -> ObjectiveSpec:
    """The spec of an objective given by name (or by its spec, returned as it is).

    Raises
    ------
    ParameterError
        Naming ``objective`` and its value, for anything but a registered name or spec.
    """
    if isinstance(objective, ObjectiveSpec):
        if _REGISTRY.get(objective.name) != objective:
            raise ParameterError(
                "objective", f"objective={objective!r} is not registered")
        return objective
    spec = _REGISTRY.get(objective) if isinstance(objective, str) else None
    if spec is None:
        raise ParameterError(
            "objective", f"objective must be one of {registered_objectives()}, got {objective!r}")
    return spec


def _built_in(spec: ObjectiveSpec) -> ObjectiveSpec:
    _BUILT_IN.add(spec.name)
    return register_objective(spec)


# ----------------------------------------------------------------------------- the registry
STRONG = _built_in(ObjectiveSpec(
    "strong", StateValue.STRONG, LongRun.WORST_RECURRENT,
    "full knowledge, waits for the weakest recurrent state"))
STRONG_AVG = _built_in(ObjectiveSpec(
    "strong_avg", StateValue.STRONG, LongRun.AVERAGE,
    "full knowledge, arrives at a random moment"))
WEAK = _built_in(ObjectiveSpec(
    "weak", StateValue.WEAK, LongRun.AVERAGE,
    "a random segment at a random moment"))
BLIND = _built_in(ObjectiveSpec(
    "blind", None, LongRun.BLIND,
    "knows the policy, never sees the robots: the least long-run average ppd"))
PATIENT_SPEC = _built_in(ObjectiveSpec(
    "patient", StateValue.STRONG, LongRun.STOPPING,
    "full knowledge, arrives at a random moment and waits at most H steps"))
