"""Exact scores of any policy on ``fence_patrol_v0``: :func:`score_policy`.

A policy that acts on the robots' observations, from any library, is a function
``policy(agent, observations) -> probabilities or actions``. Its observations are finitely many
(own observations: a robot's states; team observations: the joint states reachable from the
start), so asking it every one of them once reads it off *exactly* as straight-probability tables,
and the long-run detection probabilities of docs/model.md follow from :mod:`analytic.team`
(per-robot tables) and :mod:`analytic.team_optimize` (a joint table). Where the joint chain is
too large for the exact value, the engine simulates the policy instead and the score carries a
Monte Carlo :class:`Estimate` (a float with a 95% interval, printed as an estimate everywhere).

Adapters for the actors of the MARL libraries (TorchRL, SB3 and SuperSuit, Tianshou, RLlib,
AgileRL, BenchMARL, a plain ``torch.nn.Module``) are in :mod:`agents.adapters`; the report
(:meth:`PolicyScore.report`) is rendered by :mod:`fence_patrol.reports.score`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError
from analytic.model import (
    DEFAULT_STRAIGHT,
    FenceModel,
    FloatArray,
    IntArray,
    flat_state,
    state_parts,
    turn_axis,
)
from fence_env.engine import encode_observation
from fence_env.intruders import INTRUDER_REGISTRY, intruder_traits

__all__ = ["DRAWS", "INTRUDER_OBJECTIVES", "MAX_JOINT_STATES", "Estimate", "PolicyScore",
           "ScoreReportWriter", "decode_observations", "env_observations",
           "read_tables", "score_policy"]

#: how the robots' draws are combined: ``"independent"`` (each robot samples its own action
#: given its observation, as a library's policy does) or ``"env"`` (the env's coupling: under
#: ``coupling="coordinated"`` one shared uniform per step, as the env's own policies and
#: train.py's trainers draw)
DRAWS: tuple[str, ...] = ("independent", "env")
#: the objective of docs/model.md each intruder realises (the registry's, a snapshot at import:
#: the scorer itself asks :data:`fence_env.intruders.INTRUDER_REGISTRY`)
INTRUDER_OBJECTIVES: dict[str, str] = dict(INTRUDER_REGISTRY.objectives())
#: the objectives of a score, in order (``patient`` follows with ``patience``)
OBJECTIVES: tuple[str, ...] = ("strong", "strong_avg", "weak", "blind")
#: joint states a team-observing policy is asked and scored on, at most (as the MARL trainers)
MAX_JOINT_STATES = 200_000
#: rows per call of the policy
DEFAULT_BATCH = 65_536
#: tolerance of a probability row: in [-TOL, 1 + TOL], summing to 1 within _SUM_TOL (float32)
_TOL = 1e-6
_SUM_TOL = 1e-4
#: fences and arrival steps of :meth:`PolicyScore.monte_carlo_check` unless given
MC_CHECK_FENCES = 200
MC_CHECK_STEPS = 160
_Z95 = 1.959963984540054

Policy = Callable[[str, NDArray[np.float32]], Any]


class Estimate(float):
    """A Monte Carlo estimate: a float that also carries its 95% interval and sample size.

    Exact values of a score are plain floats; an estimate prints as one (``repr``: ``0.81
    (estimate, 95% CI 0.79-0.83)``) and its JSON form says so.
    """

    low: float
    high: float
    intruders: int
    fences: int

    def __new__(cls, value: float, low: float, high: float, intruders: int,
                fences: int) -> Estimate:
        out = super().__new__(cls, value)
        out.low, out.high, out.intruders, out.fences = float(low), float(high), int(intruders), \
            int(fences)
        return out

    def __repr__(self) -> str:
        return (f"{float(self):.4g} (estimate, 95% CI {self.low:.4g}-{self.high:.4g}, "
                f"{self.intruders} intruders)")

    def covers(self, value: float) -> bool:
        """Whether the interval holds ``value``."""
        return bool(self.low <= value <= self.high)

    def to_json(self) -> dict[str, Any]:
        """Plain values; None for the NaN of an estimate without intruders."""
        def plain(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {"value": plain(float(self)), "estimate": True, "low": plain(self.low),
                "high": plain(self.high), "intruders": self.intruders, "fences": self.fences}


def _value_json(value: float | None) -> Any:
    if value is None or isinstance(value, Estimate):
        return None if value is None else value.to_json()
    return float(value)


class ScoreReportWriter(Protocol):
    """Writes a :class:`PolicyScore`'s report into a folder and returns the files written.

    :data:`fence_patrol.reports.score.SCORE_REPORT` implements it: the report layer sits above
    this package (docs/development.md), so the score computes and the writer renders.
    """

    def __call__(self, folder: Path, score: PolicyScore,
                 check: Mapping[str, Estimate]) -> list[Path]: ...


@dataclass
class PolicyScore:
    """The exact (or, out of reach, estimated) score of a policy on a fence.

    Attributes
    ----------
    model : FenceModel
        The env's fence (its coupling is the env's; see ``draws``).
    observe : {"own", "team"}
    draws : {"independent", "env"}
    objectives : dict
        ``strong``, ``strong_avg``, ``weak``, ``blind`` (and ``patient`` with a patience):
        a float (exact), an :class:`Estimate` (Monte Carlo) or None (neither in reach; see
        ``notes``).
    by_intruder : dict
        The env's intruder names (``random``, ``full_knowledge``, ``full_knowledge_timed``,
        ``blind``; ``patient``) -> the value of the objective each realises.
    tables : tuple of ndarray (d_r, 2) or None
        Own observations: each robot's straight-probability in every free state.
    joint_table, joint_states : ndarray (n, k) and (n, k, 3), or None
        Team observations: each robot's straight-probability in every joint state reachable
        from the start (:func:`analytic.team_optimize.joint_states`' order).
    objective : str
        The objective of the references and the share (the env's intruder's by default).
    references : dict or None
        :func:`analytic.team_references.team_references` for ``objective``: ``independent``,
        ``coordinated``, ``joint`` (k = 2), ``sections`` (None where not defined); None when
        not computed.
    patience : int or None
    notes : list of str
        Why a value is an estimate or missing.
    fence_ppd : dict or None
        ``average`` and ``worst`` ppd of every global segment (exact; None out of reach).
    """

    model: FenceModel
    observe: str
    draws: str
    objectives: dict[str, float | None]
    tables: tuple[FloatArray, ...] | None
    joint_table: FloatArray | None
    joint_states: IntArray | None
    objective: str
    references: dict[str, float | None] | None = None
    patience: int | None = None
    notes: list[str] = field(default_factory=list)
    fence_ppd: dict[str, FloatArray] | None = None
    reference_settings: dict[str, int] | None = None

    @property
    def by_intruder(self) -> dict[str, float | None]:
        out = {name: self.objectives.get(obj)
               for name, obj in INTRUDER_REGISTRY.objectives().items()}
        if "patient" in self.objectives:
            out["patient"] = self.objectives["patient"]
        return out

    @property
    def exact(self) -> bool:
        """Whether every value is exact (none estimated, none missing)."""
        return all(v is not None and not isinstance(v, Estimate)
                   for v in self.objectives.values())

    @property
    def value(self) -> float | None:
        """The value under :attr:`objective`."""
        return self.objectives.get(self.objective)

    @property
    def share(self) -> dict[str, float | None] | None:
        """The value under :attr:`objective` over each reference and over the best of them
        (``best``); None without references."""
        if self.references is None:
            return None
        value = self.value
        refs = {k: v for k, v in self.references.items() if v is not None}
        out: dict[str, float | None] = {}
        for name, ref in [*refs.items(), ("best", max(refs.values()) if refs else None)]:
            out[name] = None if value is None or ref is None or ref <= 0 else float(value) / ref
        return out

    def to_json(self) -> dict[str, Any]:
        """Plain values (estimates as ``{"value", "estimate": true, "low", "high", ...}``)."""
        m = self.model
        return {
            "model": {"num_segments": m.num_segments, "num_robots": m.num_robots, "tau": m.tau,
                      "penetration_time": m.penetration_time, "p_detect": m.p_detect,
                      "topology": m.topology, "territories": [list(t) for t in m.territories],
                      "sensing": [[o, q] for o, q in sorted(m.sensing_profile.items())],
                      "coupling": m.coupling},
            "observe": self.observe, "draws": self.draws, "exact": self.exact,
            "objectives": {k: _value_json(v) for k, v in self.objectives.items()},
            "by_intruder": {k: _value_json(v) for k, v in self.by_intruder.items()},
            "patience": self.patience, "objective": self.objective,
            "tables": None if self.tables is None else [t.tolist() for t in self.tables],
            "joint_table": None if self.joint_table is None else self.joint_table.tolist(),
            "joint_states": None if self.joint_states is None else self.joint_states.tolist(),
            "references": None if self.references is None else dict(self.references),
            "reference_settings": self.reference_settings,
            "share": self.share, "notes": list(self.notes),
            "fence_ppd": None if self.fence_ppd is None else
            {k: [float(x) for x in v] for k, v in self.fence_ppd.items()},
        }

    def monte_carlo_check(self, *, fences: int = MC_CHECK_FENCES, steps: int = MC_CHECK_STEPS,
                          seed: int = 0) -> dict[str, Estimate]:
        """The engine's own estimate of the random intruder's detected share (``weak``) and,
        for per-robot tables, the full-knowledge intruder's (``strong_avg``): ``fences`` fences
        from the start, ``steps`` arrival steps after a burn-in, the policy's read-off
        probabilities drawn as :attr:`draws` says (the same law as the policy's own draws)."""
        intruders = ["random"] if self.tables is None else ["random", "full_knowledge"]
        sampler = _table_sampler(self.model, self.tables, self.joint_table, self.joint_states)
        return {name: _engine_estimate(self.model, sampler, self.tables, name, self.draws,
                                       fences, steps, seed + i)
                for i, name in enumerate(intruders)}

    def report(self, folder: str | Path, writer: ScoreReportWriter, *,
               fences: int = MC_CHECK_FENCES, steps: int = MC_CHECK_STEPS,
               seed: int = 0) -> list[Path]:
        """Write the evaluation report of this score into ``folder``; returns the files.

        ``writer`` renders it: pass :data:`fence_patrol.reports.score.SCORE_REPORT` (the
        report layer is above this package, which never imports it). The references are
        computed first if they were not; the Monte Carlo check (:meth:`monte_carlo_check`)
        runs here, before anything is written, and every file is written atomically.
        """
        if self.references is None:
            self._compute_references()
        check = self.monte_carlo_check(fences=fences, steps=steps, seed=seed)
        path = Path(folder)
        path.mkdir(parents=True, exist_ok=True)
        return writer(path, self, check)

    def _compute_references(self, settings: dict[str, int] | None = None) -> None:
        from analytic.team_references import team_references

        if self.model.topology == "ring":
            self.notes.append("no references: the team optimisers are for the line")
            self.references = {}
            return
        refs = team_references(self.model, self.objective, settings)
        self.references = refs.as_dict()
        self.reference_settings = dict(refs.settings)


# ----------------------------------------------------------------------------- the env
@dataclass(frozen=True)
class EnvView:
    """What the scorer reads of a ``fence_patrol_v0`` env (:func:`env_view`)."""

    model: FenceModel
    robots: tuple[str, ...]
    observe: str
    padded: int | None           # the adversary env's padded length (layout="padded")
    intruder: str                # the env's intruder (its objective is the default one)


def env_view(env: object) -> EnvView:
    """The :class:`EnvView` of a parallel or AEC ``fence_patrol_v0`` env (else ParameterError
    naming ``env``): its model, robots, observation mode, padded length and intruder."""
    from fence_env.adversary import INTRUDER_AGENT, AdversarialFenceEnv
    from fence_env.patrol import FencePatrolEnv

    base = getattr(env, "unwrapped", env)
    if not isinstance(base, FencePatrolEnv):
        raise ParameterError("env", f"env must be a fence_patrol_v0 env (parallel or AEC), "
                                    f"got {type(env).__name__}")
    robots = tuple(a for a in base.possible_agents if a != INTRUDER_AGENT)
    if isinstance(base, AdversarialFenceEnv):
        # the robots of the two-sided game observe their own state (whatever observe says)
        padded = base.padded_size if base.layout == "padded" else None
        intruder = "full_knowledge_timed" if base.intruder_view == "full" else "blind"
        return EnvView(base.model, robots, "own", padded, intruder)
    name = intruder_traits(base.engine.intruder).name or "random"
    return EnvView(base.model, robots, base.observe, None, name)


#: the name agents.adapters imports
_env_view = env_view


def env_observations(env: object, joint: ArrayLike) -> dict[str, NDArray[np.float32]]:
    """Every robot's observation, as the env emits it, in each of the joint states ``joint``.

    Parameters
    ----------
    env : a fence_patrol_v0 env
    joint : int array (M, k)
        Flat robot states ``(pos * 2 + h) * max(tau, 1) + c``.

    Returns
    -------
    dict of robot name -> float32 array (M, obs_dim)
        The adversary env's padded layout: the ``"observation"`` entry of its Dict.
    """
    view = env_view(env)
    return {agent: _observations(view, np.asarray(joint, dtype=np.int64), r)
            for r, agent in enumerate(view.robots)}



def _observations(view: EnvView, joint: IntArray, robot: int) -> NDArray[np.float32]:
    """Robot ``robot``'s observations (M, obs_dim) in the joint states ``joint`` (M, k)."""
    model = view.model
    d = max(model.territory_lengths)
    pos, h, c = state_parts(joint, model.tau)
    blocks = encode_observation(pos, h, c, d, model.tau)          # (M, k, size)
    own = blocks[:, robot]
    if view.observe == "team":  # own block, then every robot's block
        return np.ascontiguousarray(np.concatenate(
            [own, blocks.reshape(joint.shape[0], -1)], axis=1))
    if view.padded is not None:  # zero-padded, then the role flag 0.0 of a robot
        out = np.zeros((joint.shape[0], view.padded + 1), dtype=np.float32)
        out[:, :own.shape[1]] = own
        return out
    return np.ascontiguousarray(own)


def decode_observations(env: object, observations: ArrayLike) -> IntArray:
    """The states behind observations of the env's robots (the inverse of the encoding).

    Parameters
    ----------
    env : a fence_patrol_v0 env
    observations : float array (M, obs_dim)
        As the env emits them (own or team observations; the padded layout's vector).

    Returns
    -------
    int array (M,) or (M, k)
        Own observations: the robot's flat state ``(pos * 2 + h) * max(tau, 1) + c``; team
        observations: every robot's flat state (its blocks after the robot's own).
    """
    view = env_view(env)
    model = view.model
    d, width = max(model.territory_lengths), turn_axis(model.tau)
    size = d + 2 + width
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim != 2:
        raise ParameterError("observations", f"observations must be an array (M, obs_dim), "
                                             f"got shape {obs.shape}")

    def flat(block: NDArray[np.float32]) -> IntArray:
        pos = block[:, :d].argmax(axis=1)
        h = block[:, d:d + 2].argmax(axis=1)
        c = block[:, d + 2:size].argmax(axis=1)
        return flat_state(pos, h, c, width).astype(np.int64)

    if view.observe == "team":
        k = model.num_robots
        return np.stack([flat(obs[:, size * (r + 1):size * (r + 2)]) for r in range(k)],
                        axis=1)
    return flat(obs[:, :size])


# ----------------------------------------------------------------------------- asking
class _Asker:
    """Calls the policy in batches and checks every answer (one ValueError naming it)."""

    def __init__(self, policy: Policy, batch_size: int, time_limit: float | None) -> None:
        self.policy = policy
        self.batch_size = batch_size
        self.time_limit = time_limit
        self.seconds = 0.0
        self.calls = 0

    def straight(self, agent: str, observations: NDArray[np.float32]) -> FloatArray:
        """The straight-probability of each observation row, shape (M,)."""
        out = np.empty(observations.shape[0])
        for first in range(0, observations.shape[0], self.batch_size):
            rows = observations[first:first + self.batch_size]
            out[first:first + rows.shape[0]] = self._one(agent, rows)
        return out

    def _one(self, agent: str, rows: NDArray[np.float32]) -> FloatArray:
        what = f"the policy's output for {agent!r} on observations of shape {rows.shape}"
        begin = time.perf_counter()
        try:
            answer = self.policy(agent, rows.copy())  # a copy: the policy may write into it
        except Exception as err:
            raise ParameterError("policy", f"policy: calling it for {agent!r} on observations "
                                           f"of shape {rows.shape} raised "
                                           f"{type(err).__name__}: {err}") from err
        self.seconds += time.perf_counter() - begin
        self.calls += 1
        if self.time_limit is not None and self.seconds > self.time_limit:
            raise ParameterError("policy", f"policy: {self.calls} calls took "
                                           f"{self.seconds:.3g} s, over time_limit="
                                           f"{self.time_limit:g} s")
        return _straight_of_answer(answer, rows.shape[0], what)


def _as_array(answer: object, what: str) -> NDArray[Any]:
    detach = getattr(answer, "detach", None)  # a torch tensor
    if callable(detach):
        answer = detach().cpu().numpy()
    try:
        arr = np.asarray(answer)
    except Exception as err:
        raise ParameterError("policy", f"policy: {what} is not an array "
                                       f"({type(err).__name__}: {err})") from None
    if arr.dtype.kind not in "biuf":
        raise ParameterError("policy", f"policy: {what} must be numbers (probabilities (M, 2) "
                                       f"or actions (M,)), got dtype {arr.dtype} "
                                       f"({type(answer).__name__})")
    return arr


def _straight_of_answer(answer: object, rows: int, what: str) -> FloatArray:
    """Straight-probabilities (M,) of a policy's answer: probabilities (M, 2) or actions (M,)."""
    arr = _as_array(answer, what)
    if arr.shape == (rows, 2):
        probs = arr.astype(np.float64)
        bad = ~np.isfinite(probs).all(axis=1) | (probs < -_TOL).any(axis=1) \
            | (probs > 1 + _TOL).any(axis=1) | (np.abs(probs.sum(axis=1) - 1.0) > _SUM_TOL)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ParameterError("policy", f"policy: {what} must be probabilities in [0, 1] "
                                           f"summing to 1 per row; row {i} is "
                                           f"{probs[i].tolist()}")
        return np.clip(probs[:, 0], 0.0, 1.0)
    if arr.shape == (rows,):
        actions = arr.astype(np.float64)
        if not (np.isfinite(actions).all() and np.isin(actions, (0.0, 1.0)).all()):
            i = int(np.flatnonzero(~np.isin(actions, (0.0, 1.0)))[0])
            raise ParameterError("policy", f"policy: {what} of shape ({rows},) must be actions "
                                           f"0 (straight) or 1 (turn); entry {i} is "
                                           f"{arr[i]!r} (probabilities have shape ({rows}, 2))")
        return (actions == 0.0).astype(np.float64)
    raise ParameterError("policy", f"policy: {what} must have shape ({rows}, 2) "
                                   f"(probabilities, column 0 = straight) or ({rows},) "
                                   f"(actions), got shape {arr.shape}")


# ----------------------------------------------------------------------------- scoring
def score_policy(env: object, policy: Policy, *, patience: int | None = None,
                 draws: str = "independent", objective: str | None = None,
                 references: bool = True, reference_settings: dict[str, int] | None = None,
                 estimate: bool = True,
                 batch_size: int = DEFAULT_BATCH, time_limit: float | None = None,
                 mc_fences: int = 400, mc_steps: int = 400, seed: int = 0) -> PolicyScore:
    """The exact long-run score of a policy acting on a ``fence_patrol_v0`` env's robots.

    The policy is asked every distinct observation once per robot, in batches: with
    ``observe="own"`` every state of the robot's territory (read off as a ``(d_r, 2)``
    straight-probability table), with ``observe="team"`` every joint state reachable from the
    start (every robot at ``(0, 0, 0)``, the env's default reset; read off as a joint table).
    The values are those of docs/model.md from that start: per-robot tables by
    :func:`analytic.team_value`, a joint table by
    :func:`analytic.team_optimize.joint_policy_values`.

    **Draws.** A library's policy samples each robot's action from its own output given the
    robot's observation: the robots draw *independently given the observations*, also on an
    env with ``coupling="coordinated"``, whose shared uniform applies only to the env's own
    policies. That is ``draws="independent"`` (the default). ``draws="env"`` scores per-robot
    tables under the env's coupling instead: the shared draw of a coordinated fence, as
    train.py's trainers sample and score their own policies (on the paper's layout that is the
    one-section value of its reports).

    Parameters
    ----------
    env : a fence_patrol_v0 env
        Parallel or AEC (``fence_patrol_v0.parallel_env``, ``env``, ``raw_env``); any
        territories, sensing, coupling, topology and tau; with ``intruder="agent"`` its robots
        are scored as a patrol (their own observations, the padded layout's ``observation``
        vector).
    policy : callable ``policy(agent, observations)``
        ``agent`` a robot's name, ``observations`` float32 ``(M, obs_dim)`` as the env emits
        them; returns probabilities ``(M, 2)`` (column 0 = straight, the env's action 0) or
        actions ``(M,)`` (0 straight, 1 turn: a deterministic policy). Numpy arrays, lists or
        torch tensors.
    patience : int, optional
        Adds ``patient``: the timed intruder that waits at most ``patience`` steps (a value of
        one section: the paper's layout with a team in lockstep, or one robot).
    draws : {"independent", "env"}
    objective : str, optional
        Of the references and :attr:`PolicyScore.share`; default: the env's intruder's
        (``random``: weak, ``full_knowledge``: strong_avg, the timed one: strong; the
        two-sided game: strong for the full view, blind for the blind one).
    references : bool
        Compute :attr:`PolicyScore.references` (the team optimisers: seconds to minutes).
    reference_settings : dict, optional
        ``seed``, ``restarts``, ``iterations`` of the team optimisers (default
        :data:`analytic.team_references.TEAM_OPTIMIZE`, those of the team report).
    estimate : bool
        Where an exact value is out of reach (its joint chain over the limits of
        :mod:`analytic.team`, checked before anything is built), estimate it by Monte Carlo
        (``weak`` and ``strong_avg``; the others stay None with a note). False: refuse instead.
    batch_size : int
        Rows per call of the policy.
    time_limit : float, optional
        Seconds the policy may take in all; a slower one is refused.
    mc_fences, mc_steps, seed : int
        Size and seed of the Monte Carlo estimates.

    Returns
    -------
    PolicyScore

    Raises
    ------
    ValueError (ParameterError)
        One clear error naming the policy's output for a policy that raises, returns NaN, the
        wrong shape or dtype, probabilities outside [0, 1], or is too slow; naming ``env``,
        ``draws``, ``patience`` or ``observe`` for what cannot be scored.
    """
    view = env_view(env)
    model = view.model
    if draws not in DRAWS:
        raise ParameterError("draws", f"draws must be one of {DRAWS}, got {draws!r}")
    if not callable(policy):
        raise ParameterError("policy", f"policy must be callable as policy(agent, "
                                       f"observations), got {type(policy).__name__}")
    for name, value in (("batch_size", batch_size), ("mc_fences", mc_fences),
                        ("mc_steps", mc_steps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ParameterError(name, f"{name} must be an integer >= 1, got {value!r}")
    if patience is not None and (isinstance(patience, bool) or not isinstance(patience, int)
                                 or patience < 0):
        raise ParameterError("patience", f"patience must be an integer >= 0 or None, "
                                         f"got {patience!r}")
    objective = objective or INTRUDER_REGISTRY.objectives().get(view.intruder, "strong")
    if objective not in OBJECTIVES:
        raise ParameterError("objective", f"objective must be one of {OBJECTIVES}, "
                                          f"got {objective!r}")
    k = model.num_robots
    if model.topology == "ring" and k > 1 and (draws == "independent" or view.observe == "team"):
        raise ParameterError("draws", "draws: on the ring the exact values are those of robots "
                                      "that move in unison (one shared draw, one table); score "
                                      "own observations with draws='env'")
    asker = _Asker(policy, batch_size, time_limit)
    if view.observe == "team":
        if draws == "env" and model.coupling == "coordinated" and k > 1:
            raise ParameterError("draws", "draws='env' scores per-robot tables under the shared "
                                          "draw; a team-observing policy is a joint policy, "
                                          "whose robots draw independently given the joint "
                                          "state: use draws='independent'")
        score = _score_team(view, asker, objective, patience, estimate, mc_fences, mc_steps,
                            seed)
    else:
        score = _score_own(view, asker, objective, patience, draws, estimate, mc_fences,
                           mc_steps, seed)
    if references:
        score._compute_references(reference_settings)
    return score


def _value_model(model: FenceModel, draws: str) -> FenceModel:
    """The model whose coupling is the draws' (independent, or the env's)."""
    if draws == "independent" and model.coupling != "independent":
        return dataclasses.replace(model, coupling="independent")
    return model


def _read_tables(view: EnvView, asker: _Asker) -> tuple[FloatArray, ...]:
    model = view.model
    width = turn_axis(model.tau)
    tables = []
    for r, (agent, d_r) in enumerate(zip(view.robots, model.territory_lengths, strict=True)):
        joint = np.zeros((2 * d_r * width, model.num_robots), dtype=np.int64)
        joint[:, r] = np.arange(2 * d_r * width)
        straight = asker.straight(agent, _observations(view, joint, r))
        tables.append(straight.reshape(d_r, 2, width)[:, :, 0].copy())  # the free states
    return tuple(tables)


def read_tables(env: object, policy: Policy, *, batch_size: int = DEFAULT_BATCH
                ) -> tuple[FloatArray, ...]:
    """Each robot's straight-probability table (d_r, 2) of its free states, read off a policy
    over its own observations (as :func:`score_policy` reads it, with the same checks of the
    policy's answers).

    Parameters
    ----------
    env : a fence_patrol_v0 env
    policy : callable
        ``policy(agent, observations)`` as for :func:`score_policy`.

    Returns
    -------
    tuple of float arrays (d_r, 2)
    """
    view = env_view(env)
    if view.observe != "own":
        raise ParameterError("env", "read_tables reads per-robot tables: the env must have "
                                    f"observe='own', got {view.observe!r}")
    return _read_tables(view, _Asker(policy, batch_size, None))


def _is_size_refusal(err: ParameterError) -> bool:
    return err.parameter == "num_robots" and "joint chain" in str(err)


def _lockstep(model: FenceModel, tables: Sequence[FloatArray], draws: str) -> bool:
    """A team that moves as one section: one robot, or the paper's layout with one table under
    the shared draw (every robot starts at (0, 0, 0))."""
    if model.num_robots == 1:
        return True
    shared = draws == "env" and model.coupling == "coordinated"
    return bool(model.is_partition and shared
                and all(np.array_equal(tables[0], t) for t in tables[1:]))


def _score_own(view: EnvView, asker: _Asker, objective: str, patience: int | None,
               draws: str, estimate: bool, fences: int, steps: int, seed: int) -> PolicyScore:
    from analytic.coordinated import beyond_joint_chain
    from analytic.team import team_value

    model = view.model
    tables = _read_tables(view, asker)
    valued = _value_model(model, draws)
    if patience is not None and not _lockstep(model, tables, draws):
        raise ParameterError("patience", "patience: the patient intruder's value is a value of "
                                         "one section: it needs one robot, or the paper's "
                                         "layout with one table under draws='env' (the shared "
                                         "draw of a coordinated fence)")
    values: dict[str, float | None] = {}
    notes: list[str] = []
    out_of_reach: list[str] = []
    for name in OBJECTIVES:
        try:
            values[name] = float(team_value(valued, list(tables), name))
        except ParameterError as err:
            if not _is_size_refusal(err):
                raise
            known = beyond_joint_chain(valued, list(tables), name)
            if isinstance(known, float):
                values[name] = known
                continue
            bounds = "" if known is None else f"; {known.describe()}"
            if not estimate:
                raise ParameterError("num_robots", f"{err}{bounds} (pass estimate=True for a "
                                                   f"Monte Carlo estimate)") from None
            values[name] = None
            out_of_reach.append(name)
            notes.append(f"{name}: exact value out of reach ({err}){bounds}")
    if patience is not None:
        from analytic.objectives import PolicyChain

        section = model.robot_section(0)
        values["patient"] = float(PolicyChain(section, tables[0]).value("patient",
                                                                        patience=patience))
    score = PolicyScore(model, "own", draws, values, tables, None, None, objective,
                        patience=patience, notes=notes)
    if out_of_reach:
        _estimate_missing(score, out_of_reach, fences, steps, seed)
    else:
        score.fence_ppd = _fence_ppd(valued, tables, None)
    return score


def _score_team(view: EnvView, asker: _Asker, objective: str, patience: int | None,
                estimate: bool, fences: int, steps: int, seed: int) -> PolicyScore:
    from analytic.team_optimize import MAX_JOINT_WORK, joint_policy_values, joint_states

    model = view.model
    k = model.num_robots
    if patience is not None:
        raise ParameterError("patience", "patience: the patient intruder's value is a value of "
                                         "one section; a team-observing policy is a joint one")
    width = turn_axis(model.tau)
    bound = math.prod(2 * d * width for d in model.territory_lengths)
    work = bound * 2 ** k * model.num_segments * model.penetration_time
    if bound > MAX_JOINT_STATES or work > 4 * MAX_JOINT_WORK:
        why = (f"observe='team': the policy is a joint policy, asked in every reachable joint "
               f"state; k={k} robots on territories {list(model.territories)} have up to "
               f"{bound} joint states (about {work:.2e} float64 entries per evaluation), over "
               f"the limits of {MAX_JOINT_STATES} states and {4 * MAX_JOINT_WORK:.0e} entries")
        if not estimate:
            raise ParameterError("observe", why)
        score = PolicyScore(model, "team", "independent", dict.fromkeys(OBJECTIVES), None,
                            None, None, objective, notes=[f"exact values out of reach: {why}"])
        sampler = _online_sampler(view, asker)
        score.objectives["weak"] = _engine_estimate(model, sampler, None, "random",
                                                    "independent", fences, steps, seed)
        return score
    triples = joint_states(model)
    flat = flat_state(triples[..., 0], triples[..., 1], triples[..., 2], width).astype(np.int64)
    table = np.empty(flat.shape, dtype=np.float64)
    for r, agent in enumerate(view.robots):
        table[:, r] = asker.straight(agent, _observations(view, flat, r))
    values = joint_policy_values(model, table, list(OBJECTIVES))
    score = PolicyScore(model, "team", "independent", {n: float(values[n]) for n in OBJECTIVES},
                        None, table, triples, objective)
    score.fence_ppd = _fence_ppd(model, None, table)
    return score


def _fence_ppd(model: FenceModel, tables: Sequence[FloatArray] | None,
               joint: FloatArray | None) -> dict[str, FloatArray] | None:
    """The ppd along the fence (:func:`analytic.team_optimize.team_fence_ppd`), None when its
    joint chain is too large or on the ring."""
    from analytic.team_optimize import team_fence_ppd

    if model.topology == "ring":
        return None
    try:
        return team_fence_ppd(model, None if tables is None else list(tables),
                              joint_policy=joint)
    except ParameterError as err:
        if err.parameter == "num_robots":
            return None
        raise


def _estimate_missing(score: PolicyScore, missing: Sequence[str], fences: int, steps: int,
                      seed: int) -> None:
    """Monte Carlo estimates of the missing ``weak`` and ``strong_avg`` values."""
    sampler = _table_sampler(score.model, score.tables, None, None)
    by_objective = {"weak": "random", "strong_avg": "full_knowledge"}
    for i, name in enumerate(missing):
        intruder = by_objective.get(name)
        if intruder is None:
            continue
        try:
            score.objectives[name] = _engine_estimate(score.model, sampler, score.tables,
                                                      intruder, score.draws, fences, steps,
                                                      seed + i)
        except ParameterError as err:  # the engine's intruder cannot be built either
            score.notes.append(f"{name}: no estimate ({err})")


# ----------------------------------------------------------------------------- Monte Carlo
Sampler = Callable[[IntArray], FloatArray]


def _table_sampler(model: FenceModel, tables: Sequence[FloatArray] | None,
                   joint: FloatArray | None, triples: IntArray | None) -> Sampler:
    """Straight-probabilities (B, k) of joint flat states (B, k), from the read-off tables."""
    width = turn_axis(model.tau)
    k = model.num_robots
    if tables is not None:
        flat_tables = [np.repeat(t.reshape(-1), width) for t in tables]  # by flat state

        def own(states: IntArray) -> FloatArray:
            return np.stack([flat_tables[r][states[:, r]] for r in range(k)], axis=1)

        return own
    assert joint is not None and triples is not None
    flat = flat_state(triples[..., 0], triples[..., 1], triples[..., 2], width).astype(np.int64)
    size = 2 * max(model.territory_lengths) * width
    codes = (flat * size ** np.arange(k)).sum(axis=1)
    order = np.argsort(codes)

    def team(states: IntArray) -> FloatArray:
        found = np.searchsorted(codes[order], (states * size ** np.arange(k)).sum(axis=1))
        return joint[order[found]]

    return team


def _online_sampler(view: EnvView, asker: _Asker) -> Sampler:
    """Straight-probabilities (B, k) asked of the policy at every step (too many joint states
    to read it off)."""
    def online(states: IntArray) -> FloatArray:
        return np.stack([asker.straight(agent, _observations(view, states, r))
                         for r, agent in enumerate(view.robots)], axis=1)

    return online


def _engine_estimate(model: FenceModel, sampler: Sampler,
                     tables: Sequence[FloatArray] | None, intruder: str, draws: str,
                     fences: int, steps: int, seed: int) -> Estimate:
    """Detected share of the intruders arriving (one per step and fence) in a window of
    ``steps`` steps after a burn-in, every fence started at (0, 0, 0); the 95% interval is the
    between-fence (cluster) one of the ratio estimator, fences being independent."""
    from fence_env.engine import FenceEngine

    valued = _value_model(model, draws)
    shared = draws == "env" and model.coupling == "coordinated"
    policy: Any = DEFAULT_STRAIGHT if tables is None else (
        list(tables) if len(tables) > 1 else tables[0])
    if tables is not None and len({t.shape for t in tables}) == 1 and len(tables) > 1 \
            and all(np.array_equal(tables[0], t) for t in tables[1:]):
        policy = tables[0]
    engine = FenceEngine(valued, num_envs=fences, intruder=intruder, attack_rate=1.0,
                         defender_policy=policy)
    rng = np.random.default_rng(seed)
    period = 2 * max(model.territory_lengths) + 2 * max(model.tau, 1)
    burn = max(64, 4 * period)
    engine.reset(rng)
    detected = np.zeros(fences, dtype=np.int64)
    finished = np.zeros(fences, dtype=np.int64)
    k = model.num_robots
    for _ in range(burn + steps + model.penetration_time):
        straight = sampler(engine.state)
        u = rng.random((fences, 1) if shared else (fences, k))
        engine.step(u >= straight, rng)
        arrival = engine.intruder_arrival
        counted = (arrival >= burn) & (arrival < burn + steps)
        detected += (engine.last_detected & counted).sum(axis=1)
        finished += ((engine.last_detected | engine.last_penetrated) & counted).sum(axis=1)
    total = int(finished.sum())
    if total == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0, fences)
    share = int(detected.sum()) / total
    resid = detected - share * finished
    scale = fences / (fences - 1) if fences > 1 else 1.0
    se = math.sqrt(scale * float(np.sum(resid ** 2))) / total
    return Estimate(share, max(0.0, share - _Z95 * se), min(1.0, share + _Z95 * se), total,
                    fences)
