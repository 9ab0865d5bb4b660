"""What an intruder model is: its protocol, its optional hooks, a base class and its registry entry.

An intruder model is an object with two methods, :meth:`Intruder.bind` and
:meth:`Intruder.choose` (the :class:`Intruder` protocol). The engine reads a few *optional*
hooks besides, declared here once:

| hook | default | what the engine does with it |
|---|---|---|
| ``name`` | None | names the model in messages and in the scorer |
| ``uses_ppd`` | True | False: no ppd table is built for :meth:`Intruder.bind` |
| ``team_models`` | False | True: it handles the engine's team code paths |
| ``watches`` | False | True: ``watch`` every step, ``forget`` at resets |
| ``set_team_values`` | (absent) | the MARL trainer gives a joint policy's ppd |
| ``set_joint_policy`` | (absent) | the MARL trainer gives a joint policy (exact joint values) |

The team code paths are territories, sensing and a table per robot; a watching intruder is a
:class:`WatchingIntruder` (asked every step instead of ``choose``), one with
``set_team_values`` a :class:`TeamValuesIntruder` (``set_joint_policy``: the built-in
knowledge-based models of :mod:`fence_env.intruders`, told a joint policy itself).

:class:`IntruderHooks` declares the first four and :func:`intruder_traits` reads them with
these defaults (the one place that does); :class:`IntruderBase` is a base class with the
defaults and the bookkeeping of ``bind``.

Adding a model is one module and one registry line: subclass :class:`IntruderBase`, then
register an :class:`IntruderSpec` with :data:`fence_env.intruders.INTRUDER_REGISTRY` (the
built-in models are registered at the end of :mod:`fence_env.intruders`). This module imports
no other module of :mod:`fence_env`, so a new model's module can import it freely.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from analytic.errors import ParameterError
from analytic.model import FenceModel, FloatArray, IntArray, flat_state, turn_axis
from analytic.objective_registry import objective_spec
from analytic.objectives import Objective, check_objective

if TYPE_CHECKING:
    from analytic.objectives import PolicyChain

#: ppd values closer than this are treated as equal (ties are then broken uniformly)
TIE_TOLERANCE = 1e-12
#: the timed intruder's default slack on the strong value: it strikes in the states whose strong
#: value is at most the patrol's least plus this
TIMED_TOLERANCE = 1e-9


@runtime_checkable
class Intruder(Protocol):
    """What the engine needs from an intruder model (the optional hooks: module docstring)."""

    def bind(self, model: FenceModel, policy: FloatArray, table: FloatArray) -> None:
        """Learn the fence and the defenders' policy.

        Parameters
        ----------
        model : FenceModel
        policy : ndarray, float64, shape (d, 2), or a tuple of k arrays (d_r, 2)
            Straight-probabilities of the defenders: one table for every robot on the paper's
            layout; one per robot on the engine's team code paths (``team_models``).
        table : ndarray, float64, shape (d, 2, max(tau, 1), d)
            ``analytic.ppd.ppd_table`` of that policy; empty (size 0) on the team code paths
            and for an intruder whose ``uses_ppd`` is False (the engine then does not build it).
        """
        ...

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        """Pick a segment for each arriving intruder.

        Parameters
        ----------
        states : ndarray, int64, shape (m, k, 3)
            Joint state of the robots of each of the m fences where an intruder arrives.
        rng : numpy.random.Generator

        Returns
        -------
        ndarray, int64, shape (m,)
            Global segment, or -1 where the intruder does not strike now.
        """
        ...


@runtime_checkable
class IntruderHooks(Protocol):
    """The optional attributes of an intruder model (each may be absent: the engine then uses
    the default of the module table, through :func:`intruder_traits`);
    :class:`IntruderBase` declares all of them."""

    name: str
    uses_ppd: bool
    team_models: bool
    watches: bool


@runtime_checkable
class WatchingIntruder(Intruder, Protocol):
    """An intruder that watches the patrol before it strikes (``watches`` True).

    The engine then calls :meth:`watch` at every step of every fence instead of
    :meth:`Intruder.choose`, and :meth:`forget` for the fences it resets.
    """

    watches: bool

    def watch(self, fences: IntArray, states: IntArray, arrived: NDArray[np.bool_],
              time: IntArray, rng: np.random.Generator) -> IntArray:
        """One step of the watchers: who arrives (``arrived``), who strikes where.

        Parameters
        ----------
        fences : ndarray int64, shape (m,)
            The engine's fence indices of this call.
        states : ndarray int64, shape (m, k, 3)
            Their joint states now.
        arrived : ndarray bool, shape (m,)
            Where a new watcher arrives now.
        time : ndarray int64, shape (m,)
            The fences' times.

        Returns
        -------
        ndarray int64, shape (m,)
            Global segment of the watcher that strikes now, or -1.
        """
        ...

    def forget(self, fences: IntArray) -> None:
        """Drop the watchers of ``fences`` (the engine resets them)."""
        ...


@runtime_checkable
class TeamValuesIntruder(Intruder, Protocol):
    """An intruder that can be told the team's ppd in given joint states (a joint policy's,
    which no per-robot table describes); ``team`` is True once bound on the team code paths."""

    team: bool

    def set_team_values(self, states: IntArray, values: FloatArray) -> None:
        """Use ``values`` (n, N) as the team's ppd in the joint states ``states`` (n, k, 3)."""
        ...


@dataclass(frozen=True)
class IntruderTraits:
    """The optional hooks of an intruder object, resolved with their defaults.

    Attributes
    ----------
    name : str or None
        Its ``name`` (None: the object has none).
    uses_ppd : bool
        Whether :meth:`Intruder.bind` needs the ppd table (else it gets an empty one).
    team_models : bool
        Whether it handles the engine's team code paths.
    watches : bool
        Whether it is a :class:`WatchingIntruder` the engine asks every step.
    """

    name: str | None
    uses_ppd: bool
    team_models: bool
    watches: bool


def intruder_traits(intruder: object) -> IntruderTraits:
    """The :class:`IntruderTraits` of ``intruder``: its optional hooks or their defaults."""
    name = getattr(intruder, "name", None)
    return IntruderTraits(
        name=None if name is None else str(name),
        uses_ppd=bool(getattr(intruder, "uses_ppd", IntruderBase.uses_ppd)),
        team_models=bool(getattr(intruder, "team_models", IntruderBase.team_models)),
        watches=bool(getattr(intruder, "watches", IntruderBase.watches)),
    )


class IntruderBase:
    """A base class for intruder models: the hooks' defaults and the bookkeeping of ``bind``.

    :meth:`bind` stores :attr:`model`, :attr:`policy` and :attr:`table` (on the paper's
    layout) or :attr:`policies` (one table per robot, on the team code paths, where
    :attr:`team` is True), then calls :meth:`_on_bind`; a subclass implements :meth:`choose`
    and, where it precomputes something per policy, :meth:`_on_bind`. A subclass that handles
    the team code paths sets ``team_models = True``; one that never reads the ppd table sets
    ``uses_ppd = False``.
    """

    #: the model's name (the registry's name of the built-in models)
    name = "intruder"
    #: whether :meth:`bind` needs the ppd table (False: the engine passes an empty one)
    uses_ppd = True
    #: whether this intruder handles territories and sensing (models that are no partition)
    team_models = False
    #: whether the engine must call ``watch`` every step (:class:`WatchingIntruder`)
    watches = False

    def __init__(self) -> None:
        self.team = False
        self.model: FenceModel | None = None
        self.policy: FloatArray | None = None
        self.table: FloatArray | None = None

    def bind(self, model: FenceModel, policy: FloatArray, table: FloatArray) -> None:
        """Store the fence and the policy (:meth:`Intruder.bind`), then :meth:`_on_bind`.

        Raises
        ------
        ParameterError
            Naming ``intruder``, on the team code paths for a class without ``team_models``.
        """
        self.model = model
        # the engine's team paths bind a tuple of per-robot tables, also on the paper's layout
        # when each robot has a table of its own
        self.team = not model.is_partition or isinstance(policy, tuple)
        if self.team:
            if not self.team_models:
                raise ParameterError(
                    "intruder", f"intruder={self.name!r} needs the paper's layout (equal "
                                f"disjoint sections, sensing {{0: p_detect}}, one table for "
                                f"every robot); with territories, sensing or a table per robot "
                                f"use another intruder")
            self.policies: tuple[FloatArray, ...] = tuple(
                np.array(q, dtype=np.float64) for q in policy)
            self.policy = None
            self.table = np.zeros(0)
            self._territory_first = np.array([a for a, _ in model.territories], dtype=np.int64)
        else:
            self.policy = np.array(policy, dtype=np.float64)
            self.table = np.array(table, dtype=np.float64)
        self._on_bind()

    def _occupied(self, states: IntArray) -> NDArray[np.bool_]:
        """(m, N) mask of the segments some robot stands on (team code paths)."""
        model = self._require_model()
        m = states.shape[0]
        occupied = np.zeros((m, model.num_segments), dtype=bool)
        occupied[np.arange(m)[:, None], self._territory_first[None, :] + states[..., 0]] = True
        return occupied

    def _on_bind(self) -> None:
        """Precompute what :meth:`choose` needs (subclasses)."""

    def choose(self, states: IntArray, rng: np.random.Generator) -> IntArray:
        """:meth:`Intruder.choose` (subclasses)."""
        raise NotImplementedError

    def _require_model(self) -> FenceModel:
        if self.model is None:
            raise RuntimeError(f"{type(self).__name__}.choose called before bind()")
        return self.model

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def argmin_uniform(values: FloatArray, rng: np.random.Generator) -> IntArray:
    """Index of a minimal entry of each row, ties (within :data:`TIE_TOLERANCE`) broken
    uniformly at random.

    Parameters
    ----------
    values : ndarray, shape (m, n)
        ``inf`` marks entries that may not be chosen.

    Returns
    -------
    ndarray, int64, shape (m,)
        ``-1`` for rows without a finite entry.
    """
    m = values.shape[0]
    if m == 0 or values.shape[1] == 0:
        return np.full(m, -1, dtype=np.int64)
    lowest = values.min(axis=1, keepdims=True)
    candidate = values <= lowest + TIE_TOLERANCE
    # A uniform key per entry; the largest key among the candidates is a uniform pick.
    keys = np.where(candidate, rng.random(values.shape), -1.0)
    choice = np.argmax(keys, axis=1).astype(np.int64)
    choice[~np.isfinite(lowest[:, 0])] = -1
    return choice


def masked_state_table(model: FenceModel, table: FloatArray) -> FloatArray:
    """ppd row of every single-robot state with the robot's own segment set to ``inf``.

    Returns
    -------
    ndarray, float64, shape (2 * d * width, d), width = max(tau, 1)
        Indexed by the flat state (:func:`analytic.model.flat_state`).
    """
    d, width = model.section_length, turn_axis(model.tau)
    flat = np.array(table, dtype=np.float64).reshape(2 * d * width, d)
    own = np.arange(2 * d * width) // (2 * width)  # the position of each flat state
    flat[np.arange(2 * d * width), own] = np.inf
    return flat


def flat_states(states: IntArray, tau: int) -> IntArray:
    """Flat state indices of joint states ``(m, k, 3)`` -> ``(m, k)``."""
    return flat_state(states[..., 0], states[..., 1], states[..., 2], tau)


@dataclass(frozen=True)
class IntruderSpec:
    """One intruder model of the registry.

    Attributes
    ----------
    name : str
        The name the envs, the trainers and the command lines accept.
    factory : callable
        Makes a fresh intruder object (usually the class).
    description : str
        What the model does, in a few words (reports show it).
    objective : str, optional
        The long-run objective (a name of :mod:`analytic.objective_registry`, one without a
        patience) that is this model's exact detected share; None if it has none.
    exact_value : callable, optional
        ``exact_value(chain) -> float``: the exact detected share against the policy of an
        :class:`analytic.objectives.PolicyChain`, for a model whose share is no objective
        (the partial-knowledge one). Exact scoring takes it, else ``objective``.
    """

    name: str
    factory: Callable[[], Intruder]
    description: str = ""
    objective: Objective | None = None
    exact_value: Callable[[PolicyChain], float] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ParameterError("name", f"name must be an identifier such as 'random', "
                                         f"got {self.name!r}")
        if not callable(self.factory):
            raise ParameterError("factory", f"factory must be callable (an intruder class), "
                                            f"got {self.factory!r}")
        if self.objective is not None and objective_spec(
                check_objective(self.objective)).takes_patience:
            raise ParameterError("objective", f"objective={self.objective!r} needs a patience: "
                                              f"an intruder model's objective takes none (the "
                                              f"patient intruder is full_knowledge_timed with "
                                              f"patience=H)")

    @property
    def has_exact_value(self) -> bool:
        """Whether exact scoring knows this model's detected share."""
        return self.objective is not None or self.exact_value is not None

    def make(self) -> Intruder:
        """A fresh intruder object of this model.

        Raises
        ------
        ParameterError
            Naming ``intruder`` when the factory's object lacks ``bind`` or ``choose``.
        """
        made = self.factory()
        if not isinstance(made, Intruder):
            raise ParameterError("intruder", f"intruder {self.name!r}: its factory made "
                                             f"{made!r}, which has no bind() and choose()")
        return made


class IntruderRegistry:
    """The intruder models by name, in the order of registration."""

    def __init__(self) -> None:
        self._specs: dict[str, IntruderSpec] = {}

    def register(self, spec: IntruderSpec) -> IntruderSpec:
        """Add ``spec``; return it.

        Raises
        ------
        ParameterError
            Naming ``name`` when a model of that name is registered already, or when the
            factory (a class) declares another ``name`` (its objects would be known by it: the
            scorer and the messages read the object's name).
        """
        if not isinstance(spec, IntruderSpec):
            raise ParameterError("spec", f"spec must be an IntruderSpec, got {spec!r}")
        declared = getattr(spec.factory, "name", None)
        if isinstance(declared, str) and declared != spec.name:
            raise ParameterError("name", f"name {spec.name!r}: the factory {spec.factory!r} "
                                         f"declares name = {declared!r} (give both the same)")
        if spec.name in self._specs:
            raise ParameterError("name", f"name: an intruder {spec.name!r} is registered "
                                         f"already")
        self._specs[spec.name] = spec
        return spec

    def unregister(self, name: str) -> IntruderSpec:
        """Remove the model ``name`` (tests); return its spec."""
        return self._specs.pop(self.spec(name).name)

    @contextmanager
    def registered(self, spec: IntruderSpec) -> Iterator[IntruderSpec]:
        """Register ``spec`` for the duration of a ``with`` block (tests, examples)."""
        self.register(spec)
        try:
            yield spec
        finally:
            self._specs.pop(spec.name, None)

    def spec(self, name: object) -> IntruderSpec:
        """The spec of ``name``.

        Raises
        ------
        ParameterError
            Naming ``intruder``, for a name not registered.
        """
        if not isinstance(name, str) or name not in self._specs:
            raise ParameterError("intruder", f"intruder must be one of {self.names()}, "
                                             f"got {name!r}")
        return self._specs[name]

    def names(self) -> tuple[str, ...]:
        """Every registered name, in registration order."""
        return tuple(self._specs)

    def objectives(self) -> dict[str, Objective]:
        """``name -> objective`` of the models whose detected share is an objective."""
        return {s.name: s.objective for s in self._specs.values() if s.objective is not None}

    def make(self, name: str) -> Intruder:
        """A fresh intruder object of the model ``name``."""
        return self.spec(name).make()

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._specs

    def __iter__(self) -> Iterator[IntruderSpec]:
        return iter(list(self._specs.values()))

    def __len__(self) -> int:
        return len(self._specs)
