"""The settings of a ``train.py`` run, :class:`Args`: one field per command-line flag.

Below every trainer and below :mod:`agents.runs` (it imports only :mod:`agents.training.base`,
:mod:`agents.exact` and :mod:`analytic`), so that whatever reads a run folder's
``config.json`` (:func:`agents.runs.run_kind`, the MARL trainer's ``load_actor``, the adapters)
reads its settings without importing the command line (:mod:`agents.training.patrol`, which
parses, checks and trains them). A setting the run's trainer resolves is None by default
(``--flag auto``, :meth:`agents.training.base.BaseTrainer.resolve`).

The report's defaults are here too (the evaluation imports them), so that ``Args`` shows them
without importing the evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from agents.exact import INTRUDERS
from analytic.model import DEFAULT_FENCE

__all__ = ["AUTOMATIC_COUNTS", "AUTOMATIC_SETTINGS", "DEFAULT_MC_FENCES", "DEFAULT_MC_STEPS",
           "DEFAULT_OPTIMIZE_ITERATIONS", "DEFAULT_OPTIMIZE_RESTARTS", "DEFAULT_REPORT_WORKERS",
           "LEGACY_AUTOMATIC_ZERO", "REMOVED_SETTINGS", "Args"]

# ----------------------------------------------------------------------------- the report's
#: fences per Monte Carlo estimate when neither the run nor the command line says otherwise
#: (``train.py --mc-fences`` and ``fence-patrol evaluate --mc-fences``)
DEFAULT_MC_FENCES = 500
#: steps of intruder arrivals per Monte Carlo estimate (``--mc-steps``)
DEFAULT_MC_STEPS = 160
#: processes of the evaluation's pool (``train.py --report-workers``, ``evaluate --workers``)
DEFAULT_REPORT_WORKERS = 2
#: restarts and gradient iterations per restart of the report's optimiser
#: (:class:`agents.evaluation.EvaluationSettings`)
DEFAULT_OPTIMIZE_RESTARTS = 8
DEFAULT_OPTIMIZE_ITERATIONS = 300
#: settings that are gone, with the value that means today's behaviour: a saved run with that
#: value is read without it (``reward_centering``: an experiment that did not help,
#: docs/results/timed.md)
REMOVED_SETTINGS: dict[str, object] = {"weak_starts": False, "reward_centering": False}


@dataclass
class Args:
    """Settings of a training run (each field is a command-line flag)."""

    # --- the fence
    num_segments: int = field(default=DEFAULT_FENCE.num_segments, metadata={
        "help": "N, segments on the fence"})
    num_robots: int = field(default=DEFAULT_FENCE.num_robots, metadata={
        "help": "k, robots (sections of d = N/k)"})
    tau: int = field(default=DEFAULT_FENCE.tau, metadata={
        "help": "time steps a turn-around costs"})
    penetration_time: int = field(default=DEFAULT_FENCE.penetration_time, metadata={
        "help": "t, steps a penetration takes"})
    p_detect: float = field(default=DEFAULT_FENCE.p_detect, metadata={
        "help": "p_d, detection probability of one step in the intruder's segment"})
    topology: str = field(default="line", metadata={
        "help": "line: an open fence, robots turn at its ends; ring: a closed fence, each "
                "robot patrols a cycle of d segments"})
    territories: str = field(default="", metadata={
        "help": "FIRST-LAST global segments of each robot, comma-separated (e.g. "
                "0-9,6-15,12-23); empty: the equal sections, extended by --overlap"})
    overlap: int = field(default=0, metadata={
        "help": "segments each equal section is extended by at its inner ends"})
    sensing: str = field(default="", metadata={
        "help": "sensing profile OFFSET:PROBABILITY, comma-separated (e.g. 0:0.9,1:0.5,-1:0.2; "
                "offsets ahead in the heading); its offset-0 entry is the detection "
                "probability (replacing --p-detect); empty: {0: p_detect}; a first offset "
                "below 0 needs the form --sensing=-1:0.2,0:0.9"})
    coupling: str = field(default="coordinated", metadata={
        "help": "coordinated: one shared draw per step for the team; independent: one draw "
                "per robot"})
    # --- the training environment
    observe: str = field(default="auto", metadata={
        "help": "ippo / mappo: own: each robot sees its own state; team: every robot's state "
                "(a joint policy, read off and scored on the joint chain; small teams); auto: "
                "team for k >= 2 robots with at most 20,000 joint states against the "
                "full_knowledge, random or blind intruder, or full_knowledge_timed with strike "
                "episodes, else own (sb3-ppo and aggregated-ppo: own)"})
    policy_sharing: str = field(default="auto", metadata={
        "help": "ippo / mappo: shared: one actor for all robots (with the robot's index where "
                "territories differ); per-robot: one actor per robot; auto: per-robot for own "
                "observations under the independent coupling, else shared"})
    intruder: str = field(default="full_knowledge", metadata={
        "help": f"intruder model trained against, one of {', '.join(INTRUDERS)}, or 'all' "
                "(one run per model, in sequence; command line only)"})
    attack_rate: float = field(default=1.0, metadata={
        "help": "probability an intruder arrives at a fence per step (more arrivals, more "
                "signal; arrivals do not depend on the state, so the objective is unchanged)"})
    reward_mode: str = field(default="section", metadata={
        "help": "section: a robot is rewarded for intruders in its own section; team: all"})
    timed_episodes: str = field(default="strike", metadata={
        "help": "full_knowledge_timed only. strike: every episode is one intruder striking at "
                "time 0 from a recurrent state drawn by a soft minimum of the states' strong "
                "values (temperature --strike-temperature, annealed to 0 over the run); the "
                "return is its outcome. arrivals: the intruder waits for the weakest state in "
                "long episodes (the per-step reward then pays for making that state rare, "
                "docs/results/timed.md)"})
    strike_temperature: float = field(default=0.05, metadata={
        "help": "initial temperature of the strike starts (strong values are probabilities; "
                "0: only the weakest states, as the timed intruder)"})
    patience: int = field(default=-1, metadata={
        "help": "strike episodes only: the timed intruder waits at most this many steps: each "
                "episode's intruder arrives at a long-run random state and strikes at its best "
                "moment within them, and the run's exact value is the objective patient at "
                "this H; -1: infinite patience (strikes at the weakest states, objective "
                "strong)"})
    intruder_scope: str = field(default="section", metadata={
        "help": "section: each intruder plays its model against one random section (each robot "
                "faces the one-section game the exact analysis solves); fence: against the whole "
                "fence of independently moving robots"})
    num_fences: int = field(default=0, metadata={
        "help": "fence copies simulated in parallel (sub-environments = fences x robots); "
                "0 or auto: ceil(96 / k) (about 96 sub-environments for every k), at most 32 in "
                "strike episodes; with aggregated-ppo in arrival episodes ceil(192 / k)"})
    max_cycles: int = field(default=512, metadata={
        "help": "episode length in steps (episodes are truncated, never terminated)"})
    # --- PPO
    algorithm: str = field(default="auto", metadata={
        "help": "auto: the learner measured best on the fence, printed at the start: mappo on "
                "a coupled fence (territories, overlap, sensing beyond the segment) on the "
                "line; on the paper's layout aggregated-ppo against the random, full_knowledge "
                "and full_knowledge_timed intruders, sb3-ppo against the others; sb3-ppo: "
                "Stable-Baselines3's PPO, one shared policy, each robot a "
                "sub-environment; aggregated-ppo: the same PPO with the network evaluated once "
                "per distinct observation (agents.training.aggregated, docs/training.md); ippo "
                "/ mappo: TorchRL multi-agent PPO (mappo: a centralised critic), "
                "agents.training.marl"})
    total_timesteps: int = field(default=0, metadata={
        "help": "robot-steps to train for (summed over all sub-environments); 0 or auto: the "
                "default budget of the intruder model (agents.training.base.DEFAULT_BUDGET); "
                "ippo / mappo: 1,000,000, with --observe team 3,000,000"})
    learning_rate: float | None = field(default=None, metadata={
        "help": "Adam learning rate; auto: 1e-3 (sb3-ppo, ippo, mappo) or 3e-3 "
                "(aggregated-ppo)"})
    anneal_lr: bool = field(default=True, metadata={
        "help": "decay the learning rate linearly to 0 over the run"})
    n_steps: int = field(default=64, metadata={"help": "rollout steps per sub-environment"})
    batch_size: int | None = field(default=None, metadata={
        "help": "minibatch size (at most n_steps x sub-environments); auto: 1536 (sb3-ppo, "
                "ippo, mappo) or 3072 (aggregated-ppo), at most one rollout"})
    n_epochs: int = field(default=10, metadata={"help": "passes over each rollout"})
    gamma: float | None = field(default=None, metadata={
        "help": "discount factor in [0, 1] (ippo / mappo: (0, 1]); auto: 0.99, or 1 in strike "
                "episodes (whose return is the one intruder's outcome)"})
    gae_lambda: float | None = field(default=None, metadata={
        "help": "GAE lambda in [0, 1] (ippo / mappo: (0, 1]); auto: 1 in strike episodes (the "
                "critic does not see the intruder), else 0.95 (sb3-ppo) or exp(-1/(2t))/gamma "
                "(aggregated-ppo)"})
    clip_range: float = field(default=0.2, metadata={"help": "PPO clipping range"})
    ent_coef: float | None = field(default=None, metadata={
        "help": "entropy bonus coefficient; auto: 0.01, or 0 in strike episodes"})
    init_straight: float | None = field(default=None, metadata={
        "help": "straight-probability of the initial policy, the same at every state, in "
                "(0, 1); auto: 0.95, or in strike episodes at infinite patience SB3's "
                "initialisation (about 0.5)"})
    vf_coef: float = field(default=0.5, metadata={"help": "value loss coefficient"})
    hidden_size: int = field(default=32, metadata={"help": "units per hidden layer (model size)"})
    num_layers: int = field(default=1, metadata={
        "help": "hidden layers of the policy and value nets"})
    policy_head: str = field(default="auto", metadata={
        "help": "softmax: P(straight) is the softmax of the actor's two logits (never exactly "
                "0 or 1); certain: that probability stretched by clip((p - c) / (1 - 2c), 0, 1), "
                "c = --certainty, so that choices can be exactly certain (agents.learned); "
                "auto: certain in strike episodes (the timed intruder), softmax otherwise"})
    certainty: float = field(default=0.05, metadata={
        "help": "the certain head's threshold c, in (0, 0.5)"})
    torch_threads: int = field(default=1, metadata={
        "help": "torch threads during training (on 2 shared cores 1 is several times faster "
                "than torch's default; restored afterwards)"})
    # --- bookkeeping
    refresh_every: int = field(default=1, metadata={
        "help": "PPO updates between refreshes of the intruders' knowledge of the policy "
                "(and exact-value log points)"})
    checkpoint_every: int = field(default=100_000, metadata={
        "help": "robot-steps between checkpoints"})
    seed: int = field(default=1, metadata={"help": "seed of everything (numpy, torch, env)"})
    runs_dir: str = field(default="runs", metadata={"help": "folder the run folder is made in"})
    run_name: str = field(default="", metadata={
        "help": "run folder name, a new one; empty: <env>__<intruder>__<seed>__<time>-<pid>-"
                "<random>"})
    resume: str = field(default="", metadata={
        "help": "continue the stopped run in this run folder (its config is used; "
                "--total-timesteps may raise the budget)"})
    overwrite: bool = field(default=False, metadata={
        "help": "with --resume: allow replacing the run's existing evaluation report"})
    progress_bar: bool = field(default=True, metadata={"help": "show a progress bar"})
    evaluate: bool = field(default=True, metadata={
        "help": "write the evaluation report at the end"})
    mc_fences: int = field(default=DEFAULT_MC_FENCES, metadata={
        "help": "fences per Monte Carlo estimate in the report"})
    mc_steps: int = field(default=DEFAULT_MC_STEPS, metadata={
        "help": "steps of intruder arrivals per Monte Carlo estimate (after a burn-in)"})
    optimize_restarts: int = field(default=DEFAULT_OPTIMIZE_RESTARTS, metadata={
        "help": "restarts of analytic.optimize.optimize_policy for the report's optimum"})
    optimize_iterations: int = field(default=DEFAULT_OPTIMIZE_ITERATIONS, metadata={
        "help": "gradient iterations of optimize_policy per restart"})
    report_workers: int = field(default=DEFAULT_REPORT_WORKERS, metadata={
        "help": "processes for the report's optimiser and baseline Monte Carlo runs (1: none; "
                "the numbers do not depend on it)"})

    @classmethod
    def from_saved(cls, saved: Mapping[str, Any]) -> Args:
        """The settings of a ``config.json``'s ``args`` of any version, for reading the run's
        fence and networks: the settings that are gone (:data:`REMOVED_SETTINGS`) dropped,
        the rest as saved (``TypeError`` for an unknown one; a resume checks more,
        :func:`agents.training.patrol._resume_args`)."""
        return cls(**{name: value for name, value in saved.items()
                      if name not in REMOVED_SETTINGS})

    def __post_init__(self) -> None:
        """Read the "automatic" sentinels of earlier versions as automatic (None)."""
        for name in LEGACY_AUTOMATIC_ZERO:
            value = getattr(self, name)
            if type(value) in (int, float) and value == 0:
                setattr(self, name, None)
        ent_coef: Any = self.ent_coef
        if type(ent_coef) in (int, float) and math.isfinite(ent_coef) and ent_coef < 0:
            self.ent_coef = None


#: PPO settings whose 0 meant "automatic" before automatic became its own value (None,
#: ``--flag auto``): 0 is no value of theirs, so a 0 (a command line or a config.json of an
#: earlier version) is still read as automatic; a negative ``ent_coef`` too. ``gamma`` and
#: ``gae_lambda`` are not among them: 0 is a value of theirs now (a config.json of an earlier
#: version is migrated on resume, :func:`agents.training.patrol._resume_args`)
LEGACY_AUTOMATIC_ZERO: tuple[str, ...] = ("learning_rate", "batch_size", "init_straight")
#: counts whose 0 is "automatic" (no count of theirs is 0): ``--num-fences auto`` gives 0, which
#: prepare resolves before the run starts (so config.json and ``--dry-run`` show the count)
AUTOMATIC_COUNTS: tuple[str, ...] = ("num_fences", "total_timesteps")
#: the settings that are automatic by default and resolved by the run's trainer
#: (:meth:`BaseTrainer.resolve`), printed and recorded with what they became
AUTOMATIC_SETTINGS: tuple[str, ...] = ("learning_rate", "batch_size", "gamma", "gae_lambda",
                                       "ent_coef", "init_straight")
