"""Exact analysis of multi-robot fence patrol (Agmon, Kraus & Kaminka).

Pure functions over numpy arrays: the model and its validation (:mod:`analytic.model`), the
ppd of every start state and segment (:mod:`analytic.ppd`), the paper's phantom-variable
polynomials (:mod:`analytic.polynomial`), long-run objectives (:mod:`analytic.objectives`,
each objective a declared :class:`ObjectiveSpec` of :mod:`analytic.objective_registry`) and
policy optimisation (:mod:`analytic.optimize`), and teams whose segments several robots
watch: territories, sensing profiles and their values (:mod:`analytic.team`), the joint chain
of every allowed move and joint policies on it (:mod:`analytic.joint`) and the optimisers
(:mod:`analytic.team_optimize`); for independent robots, exact values by structure
(phase laws and transfer matrices along the fence, :mod:`analytic.structured`), which
:func:`team_value` uses for teams of any size. A team's value is :func:`team_value` /
:func:`team_values`, its long-run average ppd :func:`team_average_ppd`: one public evaluator
each (``joint_chain_value`` and ``team_coverage`` are deprecated aliases of them, still
importable here but no longer exported).
"""

from analytic.coordinated import ValueBounds, team_bounds
from analytic.game import GameBound, GameValue, game_value, game_value_bound
from analytic.model import (
    HEADINGS,
    FenceModel,
    SectionModel,
    as_policy,
    flat_state,
    forced_turns,
    next_position_heading,
    state_parts,
    state_straight_probabilities,
    successor_indices,
    transition_matrix,
)
from analytic.objective_registry import (
    LongRun,
    ObjectiveSpec,
    StateValue,
    objective_spec,
    register_objective,
    registered_objectives,
)
from analytic.objectives import (
    ALL_OBJECTIVES,
    OBJECTIVES,
    PATIENT,
    Objective,
    PolicyChain,
    average_ppd,
    long_run_frequencies,
    policy_value,
    recurrent_states,
    state_values,
    stationary_distribution,
    stopping_values,
)
from analytic.optimize import (
    OptimizedPolicy,
    best_optimized_policy,
    find_p,
    opp_table,
    optimize_policy,
    optimize_policy_runs,
)
from analytic.polynomial import (
    polynomial_ppd_table,
    ppd_from_visits,
    ppd_polynomials,
    visit_distribution_table,
)
from analytic.ppd import fence_ppd, first_arrival_table, ppd_row, ppd_table
from analytic.structured import TeamStructure, phase_laws, team_structure
from analytic.team import (
    joint_policy_ppd,
    joint_policy_value,
    robot_ppd_table,
    team_average_ppd,
    team_patient_bounds,
    team_ppd,
    team_value,
    team_values,
)
from analytic.team_optimize import (
    JointPolicyResult,
    TeamFindP,
    TeamPolicyResult,
    embed_policies,
    optimize_joint_policy,
    optimize_team_policy,
    team_find_p,
)
from analytic.team_optimize import (  # deprecated aliases, not exported (see their docstrings)
    joint_chain_value as joint_chain_value,
)
from analytic.team_optimize import (
    team_coverage as team_coverage,
)

__all__ = [
    "ALL_OBJECTIVES",
    "HEADINGS",
    "OBJECTIVES",
    "PATIENT",
    "FenceModel",
    "GameBound",
    "GameValue",
    "JointPolicyResult",
    "LongRun",
    "Objective",
    "ObjectiveSpec",
    "OptimizedPolicy",
    "PolicyChain",
    "SectionModel",
    "StateValue",
    "TeamFindP",
    "TeamPolicyResult",
    "TeamStructure",
    "ValueBounds",
    "as_policy",
    "average_ppd",
    "best_optimized_policy",
    "embed_policies",
    "fence_ppd",
    "find_p",
    "first_arrival_table",
    "flat_state",
    "forced_turns",
    "game_value",
    "game_value_bound",
    "joint_policy_ppd",
    "joint_policy_value",
    "long_run_frequencies",
    "next_position_heading",
    "objective_spec",
    "opp_table",
    "optimize_joint_policy",
    "optimize_policy",
    "optimize_policy_runs",
    "optimize_team_policy",
    "phase_laws",
    "policy_value",
    "polynomial_ppd_table",
    "ppd_from_visits",
    "ppd_polynomials",
    "ppd_row",
    "ppd_table",
    "recurrent_states",
    "register_objective",
    "registered_objectives",
    "robot_ppd_table",
    "state_parts",
    "state_straight_probabilities",
    "state_values",
    "stationary_distribution",
    "stopping_values",
    "successor_indices",
    "team_average_ppd",
    "team_bounds",
    "team_find_p",
    "team_patient_bounds",
    "team_ppd",
    "team_structure",
    "team_value",
    "team_values",
    "transition_matrix",
    "visit_distribution_table",
]
