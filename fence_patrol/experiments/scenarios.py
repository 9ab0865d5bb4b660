"""The scenario suite: named fences that span what users vary, with exact reference values.

Each :class:`Scenario` is a fence (N segments, k robots, tau, t, p_d, topology) and the intruders
that make sense against it: an intruder is left out where the optimum against it is 0 (every
policy is beaten by it, so a share of the optimum means nothing), e.g. the timed full-knowledge
intruder on the paper's Figure 4 section, where some state always leaves a segment out of reach.

Reference values: for every scenario and objective (``weak``, ``strong_avg``, ``strong``) the
exact long-run value (:func:`analytic.objectives.policy_value`) of the deterministic sweep, of
FindP's best constant p, of the paper's per-location table OpP and of the best per-state policy
:func:`analytic.optimize.best_optimized_policy` finds (seeded, so reproducible). The optimiser
takes seconds to minutes per scenario, so the values are computed once and stored in
``scenario_references.json`` next to this module (``python -m fence_patrol.experiments.scenarios
--regenerate`` rewrites it); :func:`reference_values` uses the stored entry when its section
matches and computes on demand otherwise. A test recomputes some of them.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from agents.fence_args import fence_from
from analytic.errors import ParameterError
from analytic.model import DEFAULT_FENCE, FenceModel, SectionModel
from analytic.objectives import OBJECTIVES as ALL_OBJECTIVES

__all__ = [
    "COUPLED_SCENARIOS",
    "INTRUDER_OBJECTIVE",
    "OBJECTIVES",
    "OPTIMIZER_SETTINGS",
    "REFERENCE_POLICIES",
    "SCENARIOS",
    "CoupledScenario",
    "Scenario",
    "compute_reference",
    "get_scenario",
    "parse_scenarios",
    "reference_values",
    "scenario_records",
]

#: The long-run objectives of the suite's reference values (docs/model.md, "Objectives").
OBJECTIVES: tuple[str, ...] = tuple(o for o in ("weak", "strong_avg", "strong")
                                    if o in ALL_OBJECTIVES)
#: The intruder a policy is trained against -> the objective its detected share is.
INTRUDER_OBJECTIVE: dict[str, str] = {
    "random": "weak",
    "full_knowledge": "strong_avg",
    "full_knowledge_timed": "strong",
}
#: The policies of the ``reference`` mapping of the ``scenarios --json`` output.
REFERENCE_POLICIES: tuple[str, ...] = ("sweep", "findp", "optimized")
#: Stored as well (for "the best paper baseline"): the paper's per-location table.
PAPER_POLICIES: tuple[str, ...] = ("sweep", "findp", "opp")
#: How the ``optimized`` references are computed (fixed so that they are reproducible): the
#: best of :func:`analytic.optimize.optimize_policy` over these seeds x (restarts, iterations)
#: (:func:`analytic.optimize.best_optimized_policy`). One run (seed 0, 16 x 300) left the
#: ``strong`` optima of ``tau2`` and ``short_t`` 5% and 9% below what the others found.
OPTIMIZER_SETTINGS: dict[str, Any] = {"seeds": [0, 1, 2, 3], "settings": [[8, 150], [16, 300]]}

REFERENCE_FILE = Path(__file__).with_name("scenario_references.json")
_ALL_INTRUDERS = ("random", "full_knowledge", "full_knowledge_timed")
_NOT_TIMED = ("random", "full_knowledge")


@dataclass(frozen=True)
class Scenario:
    """A named fence and the intruders trained against on it.

    Attributes
    ----------
    name : str
        Identifier used on the command line (``--scenarios NAME,...``).
    description : str
        What the scenario varies, one line.
    num_segments, num_robots, tau, penetration_time : int
        N, k, tau, t (``d = N / k``).
    p_detect : float
        p_d.
    topology : {"line", "ring"}
    intruders : tuple of str
        The intruder models a sweep trains against on this scenario.
    """

    name: str
    description: str
    num_segments: int
    num_robots: int
    tau: int
    penetration_time: int
    p_detect: float
    topology: str = "line"
    intruders: tuple[str, ...] = field(default=_ALL_INTRUDERS)

    def __post_init__(self) -> None:
        self.model  # noqa: B018 (validates the fence)
        for intruder in self.intruders:
            if intruder not in INTRUDER_OBJECTIVE:
                raise ParameterError("intruders", f"intruders must be among "
                                     f"{tuple(INTRUDER_OBJECTIVE)}, got {intruder!r}")

    @property
    def model(self) -> FenceModel:
        """The fence as a :class:`~analytic.model.FenceModel`."""
        return fence_from(self)

    @property
    def section(self) -> SectionModel:
        """One robot's section (what the exact values depend on)."""
        return self.model.section

    def section_dict(self) -> dict[str, Any]:
        """``{d, t, tau, p_d, topology}``, the section as summary.json writes it."""
        s = self.section
        return {"d": s.d, "t": s.t, "tau": s.tau, "p_d": s.p_d, "topology": s.topology}


def _s(name: str, description: str, n: int, k: int, tau: int, t: int, p_d: float,
       topology: str = "line", intruders: tuple[str, ...] = _ALL_INTRUDERS) -> Scenario:
    return Scenario(name, description, n, k, tau, t, p_d, topology, intruders)


_D = DEFAULT_FENCE
#: The suite, in the order it is listed. Derived scenarios change one thing of the default.
SCENARIOS: tuple[Scenario, ...] = (
    _s("default", "the project's default fence (N=24, k=3: d=8, t=12, tau=1, p_d=0.9)",
       _D.num_segments, _D.num_robots, _D.tau, _D.penetration_time, _D.p_detect),
    _s("figure4", "the paper's Figure 4 section: one robot, d=5, t=5, p_d=1 (strong optimum 0)",
       5, 1, 1, 5, 1.0, intruders=_NOT_TIMED),
    _s("tau2", "turns cost 2 steps", 24, 3, 2, 12, 0.9),
    _s("tau3", "turns cost 3 steps (constant p gives 0 against the timed intruder)",
       24, 3, 3, 12, 0.9),
    _s("pd05", "weak sensors: p_d=0.5", 24, 3, 1, 12, 0.5),
    _s("pd075", "p_d=0.75", 24, 3, 1, 12, 0.75),
    _s("pd1", "perfect sensors: p_d=1", 24, 3, 1, 12, 1.0),
    _s("d4", "short sections: d=4 (N=12, k=3), t=6", 12, 3, 1, 6, 0.9),
    _s("d16", "one robot on a long fence: d=16, t=24", 16, 1, 1, 24, 0.9),
    _s("k1", "one robot: N=8, k=1 (the default section)", 8, 1, 1, 12, 0.9),
    _s("k8", "eight robots: N=64, k=8 (the default section)", 64, 8, 1, 12, 0.9),
    _s("short_t", "short penetration time: t=10 with tau=2 (constant p gives 0 against the "
       "timed intruder)", 24, 3, 2, 10, 0.9),
    _s("long_t", "long penetration time: t=24", 24, 3, 1, 24, 0.9),
    _s("ring", "the closed perimeter (ring) with the default sections", 24, 3, 1, 12, 0.9,
       topology="ring"),
)


def get_scenario(name: str) -> Scenario:
    """The suite's scenario called ``name`` (:class:`~analytic.errors.ParameterError` if none)."""
    for scenario in SCENARIOS:
        if scenario.name == name:
            return scenario
    raise ParameterError("scenarios", f"unknown scenario {name!r}; the suite has "
                         + ", ".join(s.name for s in SCENARIOS))


def any_scenario(name: str) -> Scenario | CoupledScenario:
    """The scenario called ``name`` in the suite or in the coupled suite."""
    every: tuple[Scenario | CoupledScenario, ...] = (*SCENARIOS, *COUPLED_SCENARIOS)
    for scenario in every:
        if scenario.name == name:
            return scenario
    raise ParameterError("scenarios", f"unknown scenario {name!r}; the suite has "
                         + ", ".join(s.name for s in every))


def scenario_choices() -> str:
    """What ``--scenarios`` takes, as its help and its errors say it (one text for both)."""
    return ("'all' (the one-section suite: " + ", ".join(s.name for s in SCENARIOS)
            + "), 'coupled' (the coupled suite: " + ", ".join(s.name for s in COUPLED_SCENARIOS)
            + ") or names of either, comma-separated")


def parse_scenarios(text: str | Iterable[str]) -> list[Any]:
    """Scenarios from ``"A,B"`` (or names); ``"all"`` is the whole (one-section) suite,
    ``"coupled"`` the coupled suite (:data:`COUPLED_SCENARIOS`); coupled names may be mixed in.
    """
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text)]
    names = [n for n in names if n]
    if not names:
        raise ParameterError("scenarios", "scenarios must name at least one scenario")
    if names == ["all"]:
        return list(SCENARIOS)
    if names == ["coupled"]:
        return list(COUPLED_SCENARIOS)
    suites: tuple[Scenario | CoupledScenario, ...] = (*SCENARIOS, *COUPLED_SCENARIOS)
    every = {s.name: s for s in suites}
    out: list[Any] = []
    for name in names:
        if name not in every:
            raise ParameterError("scenarios", f"unknown scenario {name!r}; give "
                                              f"{scenario_choices()}")
        scenario = every[name]
        if scenario in out:
            raise ParameterError("scenarios", f"scenario {name!r} is given twice")
        out.append(scenario)
    return out


# ----------------------------------------------------------------------------- references
def _section_key(section: SectionModel) -> dict[str, Any]:
    return {"d": section.d, "t": section.t, "tau": section.tau, "p_d": section.p_d,
            "topology": section.topology}


def compute_reference(section: SectionModel, objectives: Sequence[str] = OBJECTIVES
                      ) -> dict[str, Any]:
    """Exact values of sweep, FindP, OpP and the optimised policy for each objective.

    Returns
    -------
    dict
        ``{"section": {...}, "reference": {policy: {objective: value}}, "findp_p":
        {objective: p}, "optimized_straight": {objective: d x 2 list}}`` with policies
        ``sweep``, ``findp``, ``opp``, ``optimized``. OpP uses the per-location ``strong``
        table for ``strong_avg`` (the paper's strong adversary), as the evaluation report does.
    """
    from analytic.objectives import policy_value
    from analytic.optimize import best_optimized_policy, find_p, opp_table

    s = section
    reference: dict[str, dict[str, float]] = {p: {} for p in ("sweep", "findp", "opp",
                                                               "optimized")}
    findp_p: dict[str, float] = {}
    tables: dict[str, list[list[float]]] = {}
    opp_cache: dict[str, Any] = {}
    for objective in objectives:
        reference["sweep"][objective] = policy_value(s.d, s.t, s.tau, s.p_d, 1.0, objective,
                                                     s.topology)
        p, value = find_p(s.d, s.t, s.tau, s.p_d, objective, s.topology)
        reference["findp"][objective] = value
        findp_p[objective] = p
        per_location = "weak" if objective == "weak" else "strong"
        if per_location not in opp_cache:
            opp_cache[per_location] = opp_table(s.d, s.t, s.tau, s.p_d, per_location,
                                                s.topology)[0]
        reference["opp"][objective] = policy_value(s.d, s.t, s.tau, s.p_d,
                                                   opp_cache[per_location], objective,
                                                   s.topology)
        result = best_optimized_policy(
            s.d, s.t, s.tau, s.p_d, objective, s.topology, None,
            seeds=OPTIMIZER_SETTINGS["seeds"], settings=OPTIMIZER_SETTINGS["settings"])
        reference["optimized"][objective] = result.value
        tables[objective] = result.straight.tolist()
    return {"section": _section_key(s), "reference": reference, "findp_p": findp_p,
            "optimized_straight": tables}


@cache
def _stored() -> dict[str, dict[str, Any]]:
    if not REFERENCE_FILE.is_file():
        return {}
    data = json.loads(REFERENCE_FILE.read_text())
    if data.get("optimizer") != OPTIMIZER_SETTINGS:
        return {}
    return dict(data["scenarios"])


_computed: dict[tuple[Any, ...], dict[str, Any]] = {}


def reference_entry(scenario: Scenario) -> dict[str, Any]:
    """The stored reference entry of ``scenario`` (see :func:`compute_reference`).

    Taken from ``scenario_references.json`` when its section is the scenario's; otherwise
    computed (once per process).
    """
    entry = _stored().get(scenario.name)
    if entry is not None and entry["section"] == _section_key(scenario.section):
        return entry
    return _reference_of_section(scenario.section)


def reference_values(scenario: Scenario) -> dict[str, dict[str, float]]:
    """``{policy: {objective: value}}`` for the policies sweep, findp, opp, optimized."""
    return {p: dict(v) for p, v in reference_entry(scenario)["reference"].items()}


def optimum_value(scenario: Scenario, intruder: str) -> float:
    """The optimised policy's exact value against ``intruder`` (the 100% of a share)."""
    return float(reference_values(scenario)["optimized"][INTRUDER_OBJECTIVE[intruder]])


def best_paper_baseline(scenario: Scenario, intruder: str) -> tuple[str, float]:
    """The best of sweep, FindP and OpP against ``intruder``: (policy name, exact value)."""
    objective = INTRUDER_OBJECTIVE[intruder]
    values = reference_values(scenario)
    return max(((p, float(values[p][objective])) for p in PAPER_POLICIES),
               key=lambda pv: pv[1])


def scenario_records(scenarios: Sequence[Scenario] = SCENARIOS) -> list[dict[str, Any]]:
    """The ``fence-patrol scenarios --json`` list (the schema of issue 8, docs/sweeps.md)."""
    records = []
    for s in scenarios:
        if isinstance(s, CoupledScenario):
            refs = coupled_reference_values(s)
            records.append({"name": s.name, "description": s.description, **s.key(),
                            "p_detect": s.p_detect, "topology": s.topology,
                            "intruders": list(s.intruders), "reference": refs})
            continue
        values = reference_values(s)
        records.append({
            "name": s.name, "description": s.description,
            "num_segments": s.num_segments, "num_robots": s.num_robots, "tau": s.tau,
            "penetration_time": s.penetration_time, "p_detect": s.p_detect,
            "topology": s.topology, "intruders": list(s.intruders),
            "reference": {p: {o: values[p][o] for o in OBJECTIVES} for p in REFERENCE_POLICIES},
        })
    return records


def regenerate(path: Path = REFERENCE_FILE, names: Sequence[str] | None = None) -> Path:
    """Recompute the stored reference values (all scenarios, or ``names``) and write them.

    The file is rewritten after every scenario (an interrupted run keeps what it computed),
    and scenarios with the same section share one computation.
    """
    from analytic.files import write_json_atomic

    stored = dict(_stored()) if names else {}
    done: dict[tuple[Any, ...], dict[str, Any]] = {}
    order = [get_scenario(n) for n in names] if names else list(SCENARIOS)
    for scenario in order:
        key = tuple(_section_key(scenario.section).values())
        start = time.perf_counter()
        if key not in done:
            done[key] = compute_reference(scenario.section)
        stored[scenario.name] = done[key]
        print(f"{scenario.name}: {time.perf_counter() - start:.1f} s", file=sys.stderr,
              flush=True)
        ordered = {s.name: stored[s.name] for s in SCENARIOS if s.name in stored}
        write_json_atomic(path, {"schema_version": 1, "optimizer": OPTIMIZER_SETTINGS,
                                 "scenarios": ordered}, indent=1)
    _stored.cache_clear()
    return path


# ----------------------------------------------------------------------------- patience
#: How the ``patient`` references are computed (the settings of docs/analytic.md's patience
#: figure; the timed scenarios at H = d and 4 d are stored in ``patient_references.json``).
PATIENT_OPTIMIZER_SETTINGS: dict[str, int] = {"seed": 0, "restarts": 8, "iterations": 150}
PATIENT_REFERENCE_FILE = Path(__file__).with_name("patient_references.json")
#: the patience rules of the stored references (sweeps' ``--patience``)
STORED_PATIENCE_RULES: tuple[str, ...] = ("d", "4d")


def check_patience_rule(rule: object) -> str:
    """Validate a patience rule: ``""`` (infinite), an integer H >= 0 (``"16"``), or a multiple
    of the section length (``"d"``, ``"4d"``). Raises :class:`ParameterError` naming it."""
    text = str(rule).strip() if isinstance(rule, str | int) and not isinstance(rule, bool) \
        else None
    # "", H, "d" or "<m>d" with m >= 1
    if text is None or not re.fullmatch(r"\d*|\d*[1-9]\d*d|d", text):
        raise ParameterError("patience", f"patience must be an integer >= 0 or a multiple of "
                                         f"the section length such as d or 4d, got {rule!r}")
    return text


def resolve_patience(rule: str, d: int) -> int | None:
    """The patience H of ``rule`` on a section of ``d`` segments (None: infinite)."""
    text = check_patience_rule(rule)
    if text == "":
        return None
    if text.endswith("d"):
        return (int(text[:-1]) if text[:-1] else 1) * d
    return int(text)


def compute_patient_reference(section: SectionModel, patience: int) -> dict[str, Any]:
    """Exact ``patient`` values at patience H of sweep, FindP (for that H), OpP and the best
    policy found for that H.

    The best policy found is the better of :func:`analytic.optimize.optimize_policy` for
    ``patient`` (:data:`PATIENT_OPTIMIZER_SETTINGS`) and the suite's stored ``strong`` and
    ``strong_avg`` optima measured at H (the patient value lies between those two objectives,
    so either can be the better start): every value is exact, the optimum is a lower bound.
    """
    from analytic.objectives import policy_value
    from analytic.optimize import find_p, opp_table, optimize_policy

    s = section

    def value(straight: Any) -> float:
        return float(policy_value(s.d, s.t, s.tau, s.p_d, straight, "patient", s.topology,
                                  patience=patience))

    p, findp_value = find_p(s.d, s.t, s.tau, s.p_d, "patient", s.topology, patience=patience)
    opp = opp_table(s.d, s.t, s.tau, s.p_d, "strong", s.topology)[0]
    result = optimize_policy(s.d, s.t, s.tau, s.p_d, "patient", s.topology, None,
                             patience=patience, **PATIENT_OPTIMIZER_SETTINGS)
    candidates = [("optimize_policy", float(result.value), result.straight.tolist())]
    stored = _reference_of_section(s)
    for objective in ("strong", "strong_avg"):
        table = stored["optimized_straight"][objective]
        candidates.append((f"optimized_{objective}", value(table), table))
    source, best, table = max(candidates, key=lambda c: c[1])
    return {"section": _section_key(s), "patience": patience,
            "reference": {"sweep": value(1.0), "findp": float(findp_value), "opp": value(opp),
                          "optimized": best},
            "findp_p": float(p), "optimized_source": source, "optimized_straight": table}


def _reference_of_section(section: SectionModel) -> dict[str, Any]:
    """The stored (or computed) reference entry of any scenario with this section."""
    key = _section_key(section)
    for entry in _stored().values():
        if entry["section"] == key:
            return entry
    cache_key = tuple(key.values())
    if cache_key not in _computed:
        _computed[cache_key] = compute_reference(section)
    return _computed[cache_key]


@cache
def _stored_patient() -> list[dict[str, Any]]:
    if not PATIENT_REFERENCE_FILE.is_file():
        return []
    data = json.loads(PATIENT_REFERENCE_FILE.read_text())
    if data.get("optimizer") != PATIENT_OPTIMIZER_SETTINGS:
        return []
    return list(data["entries"])


_computed_patient: dict[tuple[Any, ...], dict[str, Any]] = {}


def patient_reference_values(scenario: Scenario, patience: int) -> dict[str, float]:
    """``{policy: value}`` against the intruder of patience H, for sweep, findp, opp and
    optimized: stored in ``patient_references.json`` or computed (once per process)."""
    key = _section_key(scenario.section)
    for entry in _stored_patient():
        if entry["section"] == key and entry["patience"] == patience:
            return dict(entry["reference"])
    cache_key = (*key.values(), patience)
    if cache_key not in _computed_patient:
        _computed_patient[cache_key] = compute_patient_reference(scenario.section, patience)
    return dict(_computed_patient[cache_key]["reference"])


def regenerate_patient(path: Path = PATIENT_REFERENCE_FILE,
                       rules: Sequence[str] = STORED_PATIENCE_RULES) -> Path:
    """Recompute the stored ``patient`` references of the timed scenarios for ``rules``.

    Sections shared by several scenarios are computed once; the file is rewritten after every
    entry (an interrupted run keeps what it computed).
    """
    from analytic.files import write_json_atomic

    entries: list[dict[str, Any]] = []
    seen: set[tuple[Any, ...]] = set()
    for scenario in SCENARIOS:
        if "full_knowledge_timed" not in scenario.intruders:
            continue
        for rule in rules:
            patience = resolve_patience(rule, scenario.section.d)
            assert patience is not None  # the stored rules are finite
            key = (*_section_key(scenario.section).values(), patience)
            if key in seen:
                continue
            seen.add(key)
            start = time.perf_counter()
            entries.append(compute_patient_reference(scenario.section, patience))
            print(f"{scenario.name} H={patience}: {time.perf_counter() - start:.1f} s",
                  file=sys.stderr, flush=True)
            write_json_atomic(path, {"schema_version": 1,
                                     "optimizer": PATIENT_OPTIMIZER_SETTINGS,
                                     "entries": entries}, indent=1)
    _stored_patient.cache_clear()
    return path


# ----------------------------------------------------------------------------- coupled scenarios
#: How the coupled references are computed (the team optimisers of analytic.team_optimize).
COUPLED_OPTIMIZER_SETTINGS: dict[str, int] = {"seed": 0, "restarts": 2, "iterations": 60}
COUPLED_REFERENCE_FILE = Path(__file__).with_name("coupled_references.json")
#: the references of a coupled scenario, per objective
COUPLED_POLICIES: tuple[str, ...] = ("independent", "coordinated", "sections", "joint")


@dataclass(frozen=True)
class CoupledScenario:
    """A fence whose segments are watched by several robots (overlap, sensing), for team
    learners (``train.py --algorithm ippo|mappo``).

    Attributes
    ----------
    name, description : str
    num_segments, num_robots, tau, penetration_time : int
    p_detect : float
        The in-segment detection probability (``sensing[0]`` when a profile is given).
    territories : tuple of (first, last) or None
        None: the equal sections extended by ``overlap``.
    overlap : int
    sensing : tuple of (offset, probability) or None
    coupling : {"coordinated", "independent"}
    intruders : tuple of str
    """

    name: str
    description: str
    num_segments: int
    num_robots: int
    tau: int
    penetration_time: int
    p_detect: float
    territories: tuple[tuple[int, int], ...] | None = None
    overlap: int = 0
    sensing: tuple[tuple[int, float], ...] | None = None
    coupling: str = "coordinated"
    intruders: tuple[str, ...] = ("full_knowledge",)

    def __post_init__(self) -> None:
        self.model  # noqa: B018 (validates the fence)
        for intruder in self.intruders:
            if intruder not in INTRUDER_OBJECTIVE:
                raise ParameterError("intruders", f"intruders must be among "
                                     f"{tuple(INTRUDER_OBJECTIVE)}, got {intruder!r}")

    def model_with(self, **changes: Any) -> FenceModel:
        """The fence with some of its keyword fields changed (``coupling=...``, ...)."""
        fields = dict(changes)
        if fields.get("territories", self.territories) is not None:
            fields["overlap"] = 0  # explicit territories are the layout; overlap extends sections
        return fence_from(self, **fields)

    @property
    def model(self) -> FenceModel:
        """The fence as a :class:`~analytic.model.FenceModel`."""
        return self.model_with()

    @property
    def topology(self) -> str:
        """Territories belong to the line."""
        return "line"

    def train_fields(self) -> dict[str, Any]:
        """The fence as fields of ``agents.training.patrol.Args`` (the sweep's trainer)."""
        fields: dict[str, Any] = {
            "num_segments": self.num_segments, "num_robots": self.num_robots, "tau": self.tau,
            "penetration_time": self.penetration_time, "p_detect": self.p_detect,
            "coupling": self.coupling}
        if self.territories is not None:
            fields["territories"] = ",".join(f"{a}-{b}" for a, b in self.territories)
        elif self.overlap:
            fields["overlap"] = self.overlap
        if self.sensing is not None:
            fields["sensing"] = ",".join(f"{o}:{p:g}" for o, p in self.sensing)
        return fields

    def model_dict(self) -> dict[str, Any]:
        """The fence as a sweep summary writes it (in place of a section)."""
        return self.key()

    def train_flags(self) -> list[str]:
        """The ``train.py`` flags of this fence (the model's, not the trainer's)."""
        flags = ["--num-segments", str(self.num_segments), "--num-robots",
                 str(self.num_robots), "--tau", str(self.tau), "--penetration-time",
                 str(self.penetration_time), "--p-detect", f"{self.p_detect:g}",
                 "--coupling", self.coupling]
        if self.territories is not None:
            flags += ["--territories", ",".join(f"{a}-{b}" for a, b in self.territories)]
        elif self.overlap:
            flags += ["--overlap", str(self.overlap)]
        if self.sensing is not None:
            flags += ["--sensing", ",".join(f"{o}:{p:g}" for o, p in self.sensing)]
        return flags

    def key(self) -> dict[str, Any]:
        """What the references depend on (the stored entry is used only when it matches)."""
        m = self.model
        return {"num_segments": m.num_segments, "num_robots": m.num_robots, "tau": m.tau,
                "penetration_time": m.penetration_time,
                "territories": [list(t) for t in m.territories],
                "sensing": [[o, q] for o, q in sorted(m.sensing_profile.items())],
                "coupling": m.coupling}


def _c(name: str, description: str, n: int, k: int, t: int, **extra: Any) -> CoupledScenario:
    return CoupledScenario(name, description, n, k, 1, t, 0.9, **extra)


#: The coupled suite: overlap 1 and 2, sensing ahead (decaying) and behind, unequal
#: territories, k = 2..4, both couplings; each small enough for the exact joint chain.
COUPLED_SCENARIOS: tuple[CoupledScenario, ...] = (
    _c("c_overlap1", "k=2, N=12, t=6, overlap 1, coordinated", 12, 2, 6, overlap=1),
    _c("c_overlap1_ind", "k=2, N=12, t=6, overlap 1, independent draws", 12, 2, 6,
       overlap=1, coupling="independent"),
    _c("c_ahead", "k=2, N=12, t=6, sensing ahead {0: 0.9, 1: 0.5, 2: 0.2}, coordinated",
       12, 2, 6, sensing=((0, 0.9), (1, 0.5), (2, 0.2))),
    _c("c_unequal", "k=2, N=12, t=6, unequal overlapping territories 0-4 and 3-11, "
       "independent", 12, 2, 6, territories=((0, 4), (3, 11)), coupling="independent"),
    _c("c_overlap2_k3", "k=3, N=12, t=6, overlap 2, independent", 12, 3, 6, overlap=2,
       coupling="independent"),
    _c("c_behind_k3", "k=3, N=12, t=6, sensing behind {-1: 0.4, 0: 0.9}, coordinated",
       12, 3, 6, sensing=((-1, 0.4), (0, 0.9))),
    _c("c_overlap1_k4", "k=4, N=16, t=6, overlap 1, coordinated", 16, 4, 6, overlap=1),
)


def get_coupled_scenario(name: str) -> CoupledScenario:
    """The coupled suite's scenario called ``name``."""
    for scenario in COUPLED_SCENARIOS:
        if scenario.name == name:
            return scenario
    raise ParameterError("scenarios", f"unknown coupled scenario {name!r}; the coupled suite "
                         "has " + ", ".join(s.name for s in COUPLED_SCENARIOS))


def compute_coupled_reference(scenario: CoupledScenario,
                              settings: dict[str, int] | None = None) -> dict[str, Any]:
    """Exact references of a coupled scenario, per objective of its intruders.

    Returns
    -------
    dict
        ``{"key": ..., "reference": {policy: {objective: value or None}}}`` with policies
        ``independent`` (the best per-robot policies found under independent draws),
        ``coordinated`` (the same under the shared draw), ``sections`` (the best on the equal
        disjoint sections with the scenario's sensing and coupling; None where N is not
        divisible by k) and ``joint`` (the best joint policy found, robots that see each
        other, k = 2 only; None otherwise); ``"policies"`` holds the policy of each value
        (per-robot tables, or the joint table over the joint states of
        :func:`analytic.team_optimize.joint_states`), so each value can be checked.
        Heuristic optimisers (seeded,
        :data:`COUPLED_OPTIMIZER_SETTINGS`): each value is that of a policy found, evaluated
        exactly.
    """
    from analytic.team_optimize import optimize_joint_policy, optimize_team_policy

    opts: dict[str, Any] = dict(settings or COUPLED_OPTIMIZER_SETTINGS)
    reference: dict[str, dict[str, float | None]] = {p: {} for p in COUPLED_POLICIES}
    policies: dict[str, dict[str, Any]] = {p: {} for p in COUPLED_POLICIES}
    n, k = scenario.num_segments, scenario.num_robots
    for intruder in scenario.intruders:
        objective = INTRUDER_OBJECTIVE[intruder]
        found: dict[str, Any] = {}
        seeds: list[Any] = []
        if n % k == 0:
            sections = scenario.model_with(territories=None, overlap=0)
            found["sections"] = optimize_team_policy(sections, objective, **opts)
            # the sections' optimum, carried into larger territories, is a candidate there
            # (each robot can keep to its section), as fence-patrol partition does
            seeds = _embedded_seeds(sections, found["sections"].policies, scenario.model)
        for coupling in ("independent", "coordinated"):
            found[coupling] = optimize_team_policy(scenario.model_with(coupling=coupling),
                                                   objective, seeds=seeds, **opts)
        if k == 2:
            found["joint"] = optimize_joint_policy(scenario.model, objective,
                                                   per_robot=found["independent"], seeds=seeds,
                                                   **opts)
        for name in COUPLED_POLICIES:
            result = found.get(name)
            reference[name][objective] = None if result is None else float(result.value)
            if result is None:
                policies[name][objective] = None
            elif name == "joint":  # over analytic.team_optimize.joint_states of the model
                policies[name][objective] = result.straight.tolist()
            else:
                policies[name][objective] = [p.tolist() for p in result.policies]
    return {"key": scenario.key(), "reference": reference, "policies": policies}


def _embedded_seeds(source: FenceModel, policies: Sequence[Any], target: FenceModel
                    ) -> list[Any]:
    from analytic.team_optimize import embed_policies

    try:
        return [embed_policies(source, policies, target)]
    except ParameterError:  # a section does not fit inside the robot's territory
        return []


@cache
def _stored_coupled() -> dict[str, dict[str, Any]]:
    if not COUPLED_REFERENCE_FILE.is_file():
        return {}
    data = json.loads(COUPLED_REFERENCE_FILE.read_text())
    if data.get("optimizer") != COUPLED_OPTIMIZER_SETTINGS:
        return {}
    return dict(data["scenarios"])


def coupled_reference_values(scenario: CoupledScenario) -> dict[str, dict[str, float | None]]:
    """``{policy: {objective: value}}`` of a coupled scenario: stored, or computed now."""
    entry = _stored_coupled().get(scenario.name)
    if entry is None or entry["key"] != scenario.key():
        entry = compute_coupled_reference(scenario)
    return {p: dict(v) for p, v in entry["reference"].items()}


def regenerate_coupled(path: Path = COUPLED_REFERENCE_FILE,
                       names: Sequence[str] | None = None) -> Path:
    """Recompute the coupled references (all, or ``names``) and write them after each."""
    from analytic.files import write_json_atomic

    stored = dict(_stored_coupled()) if names else {}
    order = [get_coupled_scenario(n) for n in names] if names else list(COUPLED_SCENARIOS)
    for scenario in order:
        start = time.perf_counter()
        stored[scenario.name] = compute_coupled_reference(scenario)
        print(f"{scenario.name}: {time.perf_counter() - start:.1f} s", file=sys.stderr,
              flush=True)
        ordered = {s.name: stored[s.name] for s in COUPLED_SCENARIOS if s.name in stored}
        write_json_atomic(path, {"schema_version": 1, "optimizer": COUPLED_OPTIMIZER_SETTINGS,
                                 "scenarios": ordered}, indent=1)
    _stored_coupled.cache_clear()
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m fence_patrol.experiments.scenarios --regenerate [NAME ...]``."""
    parser = argparse.ArgumentParser(prog="python -m fence_patrol.experiments.scenarios")
    parser.add_argument("--regenerate", action="store_true",
                        help="recompute scenario_references.json")
    parser.add_argument("--regenerate-coupled", action="store_true",
                        help="recompute coupled_references.json (the coupled suite)")
    parser.add_argument("--regenerate-patient", action="store_true",
                        help="recompute patient_references.json (timed scenarios, H = d, 4d)")
    parser.add_argument("--file", type=Path, default=None,
                        help="where to write (default: the package's file)")
    parser.add_argument("names", nargs="*", help="only these scenarios (default: all)")
    args = parser.parse_args(argv)
    if args.regenerate_patient:
        print(regenerate_patient(args.file or PATIENT_REFERENCE_FILE))
    elif args.regenerate_coupled:
        print(regenerate_coupled(args.file or COUPLED_REFERENCE_FILE, names=args.names or None))
    elif args.regenerate:
        print(regenerate(args.file or REFERENCE_FILE, names=args.names or None))
    else:
        print(json.dumps(scenario_records(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
