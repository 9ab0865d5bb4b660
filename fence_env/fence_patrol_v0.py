"""``fence_patrol_v0``: the fence-patrol PettingZoo environment under its versioned name.

As PettingZoo's own environments (``from pettingzoo.butterfly import pistonball_v6``), this
module exposes the three constructors:

- :func:`parallel_env`: the native :class:`pettingzoo.ParallelEnv` (every robot acts at once);
- :func:`raw_env`: its AEC form (robots act one after another, the moves happen once all
  have acted);
- :func:`env`: the AEC form with PettingZoo's usual wrappers (action bounds, call order).

Importing :mod:`fence_env` also registers the environment with PettingZoo's registry, so
``pettingzoo.make("parallel", "fence_patrol_v0")`` and ``pettingzoo.make("aec",
"fence_patrol_v0")`` work too (PettingZoo 1.27 and later; older ones have no registry, and the
constructors here work with PettingZoo 1.24 to 1.27). The keyword arguments and the
documentation are those of :class:`fence_env.patrol.FencePatrolEnv`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pettingzoo import AECEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from analytic.errors import ParameterError
from fence_env.adversary import AdversarialFenceEnv
from fence_env.patrol import MAX_CYCLES as PATROL_MAX_CYCLES
from fence_env.patrol import AgentID, FencePatrolEnv

#: the id under which :func:`register_pettingzoo_env` registers the environment
ENV_ID = "fence_patrol_v0"

#: the default episode length (``max_cycles``) of the registered environment (every env's)
MAX_CYCLES = PATROL_MAX_CYCLES


def parallel_env(**kwargs: Any) -> FencePatrolEnv:
    """The native parallel environment; keyword arguments as in :class:`FencePatrolEnv`.

    ``intruder="agent"`` (with ``intruder_view="full"`` or ``"blind"``, and ``layout="dict"``,
    ``"box"`` or ``"padded"``) adds the intruder as the agent ``intruder_0``:
    :class:`fence_env.adversary.AdversarialFenceEnv`.
    """
    if kwargs.get("intruder") == "agent":
        return AdversarialFenceEnv(**kwargs)
    if "intruder_view" in kwargs or "patrol_start" in kwargs or "layout" in kwargs:
        raise ParameterError("intruder",
                             "intruder_view, patrol_start and layout need intruder='agent'")
    return FencePatrolEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv[AgentID, NDArray[np.float32], int | None]:
    """The AEC form of :func:`parallel_env`."""
    return parallel_to_aec_wrapper(parallel_env(**kwargs))


def env(**kwargs: Any) -> AECEnv[AgentID, NDArray[np.float32], int | None]:
    """The AEC environment with PettingZoo's usual wrappers (action bounds, call order)."""
    aec: AECEnv[AgentID, NDArray[np.float32], int | None] = raw_env(**kwargs)
    aec = _ActionBounds(aec)
    aec = wrappers.OrderEnforcingWrapper(aec)
    return aec


class _ActionBounds(wrappers.AssertOutOfBoundsWrapper):
    """PettingZoo's action-bounds wrapper, with a :class:`ParameterError` (a ``ValueError``
    naming the action) instead of a bare ``assert``, which ``python -O`` would also drop."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        live = not (self.terminations.get(agent) or self.truncations.get(agent))
        if live and (action is None or not self.action_space(agent).contains(action)):
            raise ParameterError("action", f"action {action!r} of {agent} is not in its "
                                           f"action space {self.action_space(agent)}")
        super().step(action)


def register_pettingzoo_env() -> bool:
    """Register :data:`ENV_ID` in PettingZoo's AEC and parallel registries (once).

    PettingZoo has a registry (``pettingzoo.make``) from 1.27 on; with an older PettingZoo
    (AgileRL needs < 1.27) there is nothing to register in and this does nothing, so that
    importing :mod:`fence_env` works with PettingZoo 1.24 to 1.27.

    Returns
    -------
    bool
        True when the registry exists (the environment is registered now or already was).
    """
    try:
        from pettingzoo.env_registry.registration import (
            aec_registry,
            parallel_registry,
            register,
        )
    except ModuleNotFoundError as err:  # PettingZoo < 1.27: no registry
        if err.name is None or not err.name.startswith("pettingzoo"):
            raise
        return False
    if ENV_ID not in aec_registry:
        register("aec", ENV_ID, entry_point=f"{__name__}:env", max_cycles=MAX_CYCLES)
    if ENV_ID not in parallel_registry:
        register("parallel", ENV_ID, entry_point=f"{__name__}:parallel_env",
                 max_cycles=MAX_CYCLES)
    return True
