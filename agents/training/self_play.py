"""Both sides trained: fictitious self-play of a learning patrol against best-response attackers.

Each round:

1. the *oracle*: the exact best observing attacker of the current patrol
   (:class:`agents.best_response.FullBestResponse`, what a full-view attacker can force) joins
   the attacker population; the round records the patrol's exact ``strong`` value and its
   exploitability, ``optimum - strong``, with ``optimum`` the ``strong`` value of the optimised
   per-state policy;
2. the patrol learns for a few updates against the population, every fence facing an attacker
   drawn uniformly from it (fictitious play: the average of the best responses so far).

Why fictitious self-play rather than PSRO. A robot sees only its own state, so a patrol is a
per-state table, and the attacker's best response to a table is known exactly: there is no need
to learn the attacker's side, the oracle gives it. PSRO would keep a population of *patrols*
too and play a mixture of them found by a meta-game solver; a mixture of tables is not a
per-state table (it is a patrol with a hidden random choice, i.e. memory), so its value is not
the per-state optimum we compare with. Fictitious play keeps one patrol, trained against the
uniform mixture of past best responses, which is what makes its average-play convergence
guarantee apply in two-player zero-sum games, and it damps the cycling of plain best-response
dynamics (the weakest state moves each time the patrol covers the last one).

How the patrol learns, told nothing about the intruders. The robots share one table of logits
(p = sigmoid); they act in the batched engine, and their only signal is the env's section
reward, +1 when an intruder in their section is detected and -1 when it penetrates. A decision
taken while an attack is under way in the robot's section gets the outcome of that attack as
its return (REINFORCE with a per-state mean baseline); decisions outside attack windows cannot
change an attack that the attacker starts from a state of its choice, so they get none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agents.best_response import Attacker, FullBestResponse, strong_value
from analytic.model import FenceModel, FloatArray, as_policy, check_int, forced_turns
from fence_env.adversary import AttackCore, stationary_starts
from fence_env.engine import FenceEngine


@dataclass
class SelfPlayConfig:
    """Hyper-parameters of :func:`self_play` (defaults: about a minute on 2 CPU cores)."""

    rounds: int = 14
    updates_per_round: int = 10
    num_envs: int = 128
    rollout: int = 64
    learning_rate: float = 0.05
    initial: float = 0.5
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class SelfPlayRound:
    """One round: the patrol's exact strong value before it trains, its exploitability."""

    round: int
    strong: float
    exploitability: float
    table: list[list[float]]
    detected_share: float  # of the attacks met while training this round (Monte Carlo)
    #: issue 25: the exact exploitability (optimum - strong) of the fictitious-play average,
    #: the mean of the tables of rounds 0..round (NaN in records of earlier versions)
    average_exploitability: float = float("nan")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class SelfPlayResult:
    """Rounds, the final table and its exact value, the optimum it is compared with."""

    rounds: list[SelfPlayRound] = field(default_factory=list)
    final_table: list[list[float]] = field(default_factory=list)
    final_strong: float = float("nan")
    optimum: float = float("nan")
    config: dict[str, Any] = field(default_factory=dict)
    #: issue 25: the fictitious-play average of every round's table, and its exact strong value
    average_table: list[list[float]] = field(default_factory=list)
    average_strong: float = float("nan")

    def to_json(self) -> dict[str, Any]:
        return {"rounds": [r.to_json() for r in self.rounds], "final_table": self.final_table,
                "final_strong": self.final_strong, "optimum": self.optimum,
                "config": self.config, "average_table": self.average_table,
                "average_strong": self.average_strong}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SelfPlayResult:
        rounds = [SelfPlayRound(**r) for r in data["rounds"]]
        return cls(rounds, data["final_table"], data["final_strong"], data["optimum"],
                   data["config"], data.get("average_table", []),
                   float(data.get("average_strong", float("nan"))))


def optimum_strong(model: FenceModel, seed: int = 0) -> tuple[float, FloatArray]:
    """The optimised per-state policy's ``strong`` value and table (``optimize_policy``)."""
    from analytic.optimize import optimize_policy

    section = model.section
    res = optimize_policy(section.d, section.t, section.tau, section.p_d, "strong",
                          section.topology, None, seed=seed, restarts=8, iterations=200)
    table = np.asarray(res.straight, dtype=np.float64)
    return strong_value(section, table), table


def patrol_updates(model: FenceModel, logits: FloatArray, population: list[Attacker],
                   cfg: SelfPlayConfig, rng: np.random.Generator, optim_state: dict[str, Any]
                   ) -> float:
    """Train the patrol's logits in place for ``cfg.updates_per_round`` updates (Adam).

    Returns
    -------
    float
        Share of the attacks resolved during these updates that were detected.
    """
    section = model.section
    d, k = section.d, model.num_robots
    b, steps = cfg.num_envs, cfg.rollout
    forced = forced_turns(d, section.topology)  # (d, 2): no choice there
    detected_total = 0
    resolved_total = 0
    for _ in range(cfg.updates_per_round):
        table = 1.0 / (1.0 + np.exp(-logits))
        engine = FenceEngine(model, num_envs=b, attack_rate=0.0, defender_policy=table)
        core = AttackCore(engine, "full", None)
        engine.reset(rng, start=stationary_starts(engine, rng, b))
        core.reset()
        who = rng.integers(0, len(population), size=b)  # each fence's attacker
        grad_sum: FloatArray = np.zeros((d, 2))
        count = 0
        # decisions: (pos, h, turned) per fence and robot while an attack is under way there
        pending: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        samples_state: list[np.ndarray] = []
        samples_score: list[np.ndarray] = []
        samples_return: list[np.ndarray] = []
        for _step in range(steps):
            obs, mask = core.observations(), core.masks()
            action = np.zeros(b, dtype=np.int64)
            for i, attacker in enumerate(population):
                rows = who == i
                if rows.any():
                    action[rows] = attacker.act(obs[rows], mask[rows], rng)
            core.begin(action, rng)
            pos, head, phase = engine.pos, engine.heading, engine.phase
            turn = engine.policy_turns(rng)
            # a robot's decision counts if it is free, has a choice, and its section is attacked
            target = engine.owner(core.segment)  # the section (robot) each fence's attack is in
            attacked = core.active[:, None] & (np.arange(k)[None, :] == target[:, None])
            decides = attacked & (phase == 0) & ~forced[pos, head]
            fence, robot = np.nonzero(decides)
            if fence.size:
                p = table[pos[fence, robot], head[fence, robot]]
                turned = turn[fence, robot]
                score = np.where(turned, -p, 1.0 - p)  # d/dlogit of log-probability
                pending.append((fence, robot, pos[fence, robot], head[fence, robot], score))
            engine.step(turn, rng)
            out = core.advance(rng)
            done = out.detected | out.penetrated
            if done.any():
                detected_total += int(out.detected.sum())
                resolved_total += int(done.sum())
                outcome = np.where(out.detected, 1.0, -1.0)
                keep = []
                for fence_i, robot_i, pos_i, head_i, score_i in pending:
                    fin = done[fence_i]
                    if fin.any():
                        samples_state.append(pos_i[fin] * 2 + head_i[fin])
                        samples_score.append(score_i[fin])
                        samples_return.append(outcome[fence_i[fin]])
                    if (~fin).any():
                        keep.append((fence_i[~fin], robot_i[~fin], pos_i[~fin], head_i[~fin],
                                     score_i[~fin]))
                pending = keep
        if samples_state:
            state = np.concatenate(samples_state)
            score = np.concatenate(samples_score)
            ret = np.concatenate(samples_return)
            # per-state mean baseline
            total = np.bincount(state, weights=ret, minlength=2 * d)
            n = np.bincount(state, minlength=2 * d)
            baseline = np.where(n > 0, total / np.maximum(n, 1), 0.0)
            adv = ret - baseline[state]
            grad_sum = np.bincount(state, weights=adv * score,
                                   minlength=2 * d).reshape(d, 2).astype(np.float64)
            count = state.size
        if count:
            _adam_step(logits, grad_sum / count, cfg.learning_rate, optim_state)
    return detected_total / resolved_total if resolved_total else float("nan")


def _adam_step(params: FloatArray, grad: FloatArray, lr: float, state: dict[str, Any],
               beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8) -> None:
    """One Adam ascent step on ``params`` in place."""
    state["t"] = state.get("t", 0) + 1
    m = state.setdefault("m", np.zeros_like(params))
    v = state.setdefault("v", np.zeros_like(params))
    m *= beta1
    m += (1 - beta1) * grad
    v *= beta2
    v += (1 - beta2) * grad * grad
    m_hat = m / (1 - beta1 ** state["t"])
    v_hat = v / (1 - beta2 ** state["t"])
    params += lr * m_hat / (np.sqrt(v_hat) + eps)


def self_play(model: FenceModel, config: SelfPlayConfig | None = None,
              initial: ArrayLike | None = None, optimum: float | None = None,
              on_round: Callable[[SelfPlayRound], None] | None = None) -> SelfPlayResult:
    """Fictitious self-play of the patrol against exact best-response attackers.

    Parameters
    ----------
    model : FenceModel
    config : SelfPlayConfig, optional
    initial : float or array_like, shape (d, 2), optional
        The patrol's first table (default ``config.initial``, a constant).
    optimum : float, optional
        The optimised per-state policy's ``strong`` value (computed by :func:`optimum_strong`
        when not given).
    on_round : callable, optional
        Called with each round's record.

    Returns
    -------
    SelfPlayResult
    """
    cfg = config or SelfPlayConfig()
    for name in ("rounds", "updates_per_round", "num_envs", "rollout"):
        check_int(name, getattr(cfg, name))
    section = model.section
    rng = np.random.default_rng(cfg.seed)
    start = as_policy(cfg.initial if initial is None else initial, section.d)
    logits = np.log(np.clip(start, 1e-3, 1 - 1e-3) / (1 - np.clip(start, 1e-3, 1 - 1e-3)))
    if optimum is None:
        optimum, _ = optimum_strong(model, cfg.seed)
    result = SelfPlayResult(optimum=optimum, config=cfg.to_json())
    population: list[Attacker] = []
    optim_state: dict[str, Any] = {}
    total = np.zeros((section.d, 2))
    for r in range(cfg.rounds):
        table = 1.0 / (1.0 + np.exp(-logits))
        oracle = FullBestResponse(model, table)
        population.append(oracle)
        # the fictitious-play average patrol: the mean of the tables played so far (a per-state
        # table itself, so its exploitability is exact; the mixture of the tables would be a
        # patrol with memory instead)
        total += table
        average = total / (r + 1)
        average_gap = optimum - strong_value(section, average)
        share = patrol_updates(model, logits, population, cfg, rng, optim_state)
        record = SelfPlayRound(r, oracle.value, optimum - oracle.value, table.tolist(), share,
                               average_gap)
        result.rounds.append(record)
        if on_round is not None:
            on_round(record)
    final = 1.0 / (1.0 + np.exp(-logits))
    result.final_table = final.tolist()
    result.final_strong = strong_value(section, final)
    if cfg.rounds:
        result.average_table = (total / cfg.rounds).tolist()
        result.average_strong = strong_value(section, total / cfg.rounds)
    return result
