"""A trained policy network as a patrol policy, stored as data, with its exact table.

The robot's observation is its own state, and a free state has only two actions, so a
stochastic policy network *is* a table ``p[pos, h]`` of straight-probabilities: querying the
network's action distribution on the observation of every free state recovers it exactly
(to float32 rounding of the network). The analytic engine then evaluates the learned policy
exactly, not only by sampling.

Storage: no pickles. A policy is saved as a ``.safetensors`` file (tensors plus a header of
strings, read without running any code) whose metadata says which fence and which network
it is; :func:`load_policy` rebuilds the Stable-Baselines3 ``ActorCriticPolicy`` from that
metadata and loads the tensors after checking every name, shape and value. Stable-Baselines3's
own zip archives are refused outright: their ``data`` entry may hold cloudpickled objects that
``PPO.load`` unpickles, which runs whatever code the file's author put there.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import STRAIGHT, free_state_observations
from analytic.errors import ParameterError
from analytic.files import loads_json_bounded
from analytic.model import FloatArray, SectionModel

if TYPE_CHECKING:
    import torch as th
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import ActorCriticPolicy

__all__ = [
    "CERTAINTY",
    "DEFAULT_POLICY_HEAD",
    "MAX_HIDDEN_SIZE",
    "MAX_NUM_LAYERS",
    "POLICY_FORMAT",
    "POLICY_HEADS",
    "DivergenceError",
    "LearnedPolicy",
    "build_policy",
    "certain_policy_class",
    "certain_straight",
    "check_architecture",
    "check_finite_tensors",
    "check_network_fits",
    "check_policy_head",
    "check_state_dict",
    "extract_straight_table",
    "file_format",
    "load_policy",
    "network_parameters",
    "read_safetensors",
    "safetensors_bytes",
    "save_policy",
    "section_metadata",
    "set_initial_straight",
]

#: the ``format`` metadata entry of a policy file written by :func:`save_policy`
POLICY_FORMAT = "fence-patrol-policy/1"
#: largest network a file may describe (a hostile header cannot make us allocate more)
MAX_HIDDEN_SIZE = 4096
MAX_NUM_LAYERS = 8
#: largest file read: a 8-layer, 4096-unit net is about 1 GiB; ours are kilobytes
MAX_FILE_BYTES = 1 << 30
_ZIP_MAGIC = b"PK\x03\x04"
_SECTION_KEYS = ("d", "t", "tau", "p_d", "topology")

#: the policy heads: ``"softmax"`` (the default: P(straight) = sigmoid of the logit
#: difference, never exactly 0 or 1) and ``"certain"`` (the same probability rescaled by
#: :func:`certain_straight`, which reaches exactly 0 and 1)
POLICY_HEADS: tuple[str, ...] = ("softmax", "certain")
DEFAULT_POLICY_HEAD = "softmax"
#: the certain head's threshold eps: a softmax probability <= eps is executed as 0, >= 1 - eps
#: as 1, and the range in between is stretched linearly onto [0, 1]
CERTAINTY = 0.01
#: log-probability given to an action of probability exactly 0 (finite, so that PPO's ratio
#: is 0 rather than NaN; exp of it is 0 in float32)
_LOG_ZERO = -1e30


def check_policy_head(head: object, certainty: object = CERTAINTY) -> tuple[str, float]:
    """Validate a policy head and its certainty threshold; return them.

    Raises
    ------
    ParameterError
        Naming ``policy_head`` (not one of :data:`POLICY_HEADS`) or ``certainty`` (not a
        number in (0, 0.5)).
    """
    if head not in POLICY_HEADS:
        raise ParameterError("policy_head", f"policy_head must be one of {POLICY_HEADS}, "
                                            f"got {head!r}")
    if isinstance(certainty, bool) or not isinstance(certainty, int | float) \
            or not 0.0 < float(certainty) < 0.5:
        raise ParameterError("certainty", f"certainty must be a number in (0, 0.5), "
                                          f"got {certainty!r}")
    return str(head), float(certainty)


def certain_straight(p: Any, certainty: float = CERTAINTY) -> Any:
    """The certain head's straight-probability from the softmax one: exactly 0 and 1 reached.

    ``clip((p - eps) / (1 - 2 eps), 0, 1)``; works on numpy arrays and torch tensors alike
    (the gradient is 0 where it is clipped, ``1 / (1 - 2 eps)`` times p's in between).
    """
    scaled = (p - certainty) / (1.0 - 2.0 * certainty)
    return scaled.clip(0.0, 1.0)


def _straight_of_logits(logits: Any, head: str, certainty: float) -> Any:
    """P(straight) of actor logits (..., 2) under a head (torch)."""
    import torch as th

    straight = th.sigmoid(logits[..., STRAIGHT] - logits[..., 1 - STRAIGHT])
    return certain_straight(straight, certainty) if head == "certain" else straight


_CERTAIN_CLASSES: dict[str, type] = {}


def certain_policy_class() -> type[ActorCriticPolicy]:
    """SB3's ``ActorCriticPolicy`` with the certain head (built on first use: SB3 is optional).

    Its action distribution is the categorical of ``(q, 1 - q)``, q = :func:`certain_straight`
    of the softmax straight-probability, so the rollouts, PPO's log-probabilities, the
    read-off table (:func:`extract_straight_table`) and :meth:`LearnedPolicy.predict` are the
    one policy. Keyword ``certainty`` (default :data:`CERTAINTY`).
    """
    if "certain" in _CERTAIN_CLASSES:
        return _CERTAIN_CLASSES["certain"]
    import torch as th
    from stable_baselines3.common.distributions import Distribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    class CertainActorCriticPolicy(ActorCriticPolicy):
        """An actor-critic policy whose straight-probabilities reach exactly 0 and 1."""

        policy_head = "certain"

        def __init__(self, *args: Any, certainty: float = CERTAINTY, **kwargs: Any) -> None:
            _, self.certainty = check_policy_head("certain", certainty)
            super().__init__(*args, **kwargs)

        def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
            logits = self.action_net(latent_pi)
            q = _straight_of_logits(logits, "certain", self.certainty)
            columns: dict[int, th.Tensor] = {}
            for action, prob in ((STRAIGHT, q), (1 - STRAIGHT, 1.0 - q)):
                positive = prob > 0.0
                safe = th.where(positive, prob, th.ones_like(prob))
                columns[action] = th.where(positive, th.log(safe),
                                           th.full_like(prob, _LOG_ZERO))
            return self.action_dist.proba_distribution(
                action_logits=th.stack([columns[0], columns[1]], dim=-1))

        def _get_constructor_parameters(self) -> dict[str, Any]:
            data = super()._get_constructor_parameters()
            data["certainty"] = self.certainty
            return data

    _CERTAIN_CLASSES["certain"] = CertainActorCriticPolicy
    return CertainActorCriticPolicy


def policy_head_of(policy: ActorCriticPolicy) -> tuple[str, float]:
    """The head of a policy network and its certainty (``("softmax", CERTAINTY)`` for SB3's)."""
    head = getattr(policy, "policy_head", DEFAULT_POLICY_HEAD)
    return str(head), float(getattr(policy, "certainty", CERTAINTY))


def extract_straight_table(policy: ActorCriticPolicy, section: SectionModel) -> FloatArray:
    """Straight-probabilities of an SB3 actor-critic policy in every free state.

    Parameters
    ----------
    policy : ActorCriticPolicy
        A policy over the environment's robot observations with ``Discrete(2)`` actions.
    section : SectionModel
        The section whose states are queried.

    Returns
    -------
    ndarray, float64, shape (d, 2)
        ``p[pos, h]``: the probability the policy's distribution gives to action 0 (straight)
        in state ``(pos, h, 0)``. Entries of outward-facing end states are returned as the
        network gives them, though the dynamics ignore them (forced turn).
    """
    import torch as th

    obs = free_state_observations(section)  # (d, 2, obs_dim)
    flat = th.as_tensor(obs.reshape(-1, obs.shape[-1]), device=policy.device)
    was_training = policy.training
    policy.set_training_mode(False)
    try:
        with th.no_grad():
            dist = policy.get_distribution(flat)
            probs = getattr(dist.distribution, "probs", None)
    finally:
        policy.set_training_mode(was_training)
    if probs is None or probs.shape != (flat.shape[0], 2):
        raise ValueError(f"policy must have a Discrete(2) action distribution, got "
                         f"{type(dist).__name__}")
    table = probs[:, STRAIGHT].detach().cpu().numpy().astype(np.float64)
    return np.clip(table.reshape(section.d, 2), 0.0, 1.0)


def set_initial_straight(policy: ActorCriticPolicy, straight: float) -> None:
    """Make an untrained policy the constant patrol: straight-probability ``straight`` everywhere.

    The actor's output layer gets zero weights and the bias ``(logit(straight), 0)``; the hidden
    layers keep their random initialisation, so every state still has its own gradient. With
    the certain head the softmax probability is set so that the executed one is ``straight``.
    """
    if not 0.0 < straight < 1.0:
        raise ValueError(f"straight must be in (0, 1), got {straight!r}")
    import torch as th

    head, certainty = policy_head_of(policy)
    if head == "certain":
        straight = certainty + straight * (1.0 - 2.0 * certainty)

    layer = cast("th.nn.Linear", policy.action_net)
    with th.no_grad():
        layer.weight.zero_()
        layer.bias.zero_()
        layer.bias[STRAIGHT] = math.log(straight / (1.0 - straight))


# ----------------------------------------------------------------------------- building
def check_architecture(hidden_size: object, num_layers: object) -> tuple[int, int]:
    """Validate a network size; return ``(hidden_size, num_layers)`` as ints.

    Raises
    ------
    ParameterError
        Naming ``hidden_size`` or ``num_layers``: not an integer, or outside
        ``1..MAX_HIDDEN_SIZE`` / ``0..MAX_NUM_LAYERS``.
    """
    checked = []
    for name, value, low, high in (("hidden_size", hidden_size, 1, MAX_HIDDEN_SIZE),
                                   ("num_layers", num_layers, 0, MAX_NUM_LAYERS)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) \
                or not low <= int(value) <= high:
            raise ParameterError(name, f"{name} must be an integer in [{low}, {high}], "
                                       f"got {value!r}")
        checked.append(int(value))
    return checked[0], checked[1]


def build_policy(section: SectionModel, hidden_size: int, num_layers: int,
                 policy_head: str = DEFAULT_POLICY_HEAD,
                 certainty: float = CERTAINTY) -> ActorCriticPolicy:
    """A fresh (randomly initialised) SB3 ``ActorCriticPolicy`` for the robots of ``section``.

    The same class and keyword arguments as ``PPO("MlpPolicy", env, policy_kwargs={"net_arch":
    {"pi": [hidden_size] * num_layers, "vf": ...}})`` builds, so its ``state_dict`` has the same
    names and shapes as a trained PPO model's policy. ``policy_head="certain"`` builds
    :func:`certain_policy_class` instead (the same tensors).
    """
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    hidden_size, num_layers = check_architecture(hidden_size, num_layers)
    policy_head, certainty = check_policy_head(policy_head, certainty)
    obs_dim = free_state_observations(section).shape[-1]
    arch = [hidden_size] * num_layers
    args = (spaces.Box(low=0.0, high=1.0, shape=(obs_dim,), dtype=np.float32),
            spaces.Discrete(2), lambda _progress: 0.0)
    if policy_head == "certain":
        certain: Any = certain_policy_class()
        return cast("ActorCriticPolicy",
                    certain(*args, net_arch={"pi": arch, "vf": list(arch)},
                            certainty=certainty))
    return ActorCriticPolicy(*args, net_arch={"pi": arch, "vf": list(arch)})


def section_metadata(section: SectionModel) -> dict[str, str]:
    """The section as strings, for a file's metadata (compared on load)."""
    return {key: json.dumps(getattr(section, key)) for key in _SECTION_KEYS}


def check_state_dict(tensors: Mapping[str, th.Tensor], expected: Mapping[str, th.Tensor],
                     what: str) -> None:
    """Raise ``ValueError`` unless ``tensors`` has exactly ``expected``'s names and shapes.

    Values must be finite floating-point numbers. ``what`` names the source in the message.
    """
    import torch as th

    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise ValueError(f"{what}: tensors do not match the network (missing {missing[:3]}, "
                         f"unexpected {extra[:3]})")
    for name, ref in expected.items():
        got = tensors[name]
        if tuple(got.shape) != tuple(ref.shape):
            raise ValueError(f"{what}: tensor {name!r} has shape {tuple(got.shape)}, the network "
                             f"needs {tuple(ref.shape)}")
        if not got.is_floating_point() or not bool(th.isfinite(got).all()):
            raise ValueError(f"{what}: tensor {name!r} must hold finite floats")


# ----------------------------------------------------------------------------- files
#: the bytes :func:`file_format` needs to tell the formats apart
FORMAT_PROBE_BYTES = 9


def file_format(head: bytes, size: int | None = None) -> str:
    """What a file is, told by its structure: ``"safetensors"``, ``"zip"``, ``"pickle"`` or
    ``"other"``.

    A safetensors file is an 8-byte little-endian header length followed by that many bytes of
    JSON, which start with ``{``; a zip archive starts with ``PK\\x03\\x04``; a pickle of
    protocol 2 or later starts with 0x80 and its protocol byte. The safetensors structure is
    tested first, so a header length whose first byte is 0x80 is not taken for a pickle.

    Parameters
    ----------
    head : bytes
        The file's first bytes (at least :data:`FORMAT_PROBE_BYTES` of them, or all).
    size : int, optional
        The file's size in bytes (default: ``len(head)``, the whole file).
    """
    total = len(head) if size is None else size
    if len(head) >= FORMAT_PROBE_BYTES:
        (header_len,) = struct.unpack("<Q", head[:8])
        if 2 <= header_len <= total - 8 and head[8:9] == b"{":
            return "safetensors"
    if head[:4] == _ZIP_MAGIC:
        return "zip"
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "pickle"
    return "other"


def safetensors_bytes(tensors: Mapping[str, th.Tensor], metadata: Mapping[str, str]) -> bytes:
    """Serialise ``tensors`` (made contiguous, on the CPU) with string ``metadata``."""
    from safetensors.torch import save

    return save({name: t.detach().cpu().contiguous() for name, t in tensors.items()},
                metadata=dict(metadata))


def read_safetensors(path: str | Path, expected_format: str,
                     parameter: str = "path") -> tuple[dict[str, th.Tensor], dict[str, str]]:
    """Read a ``.safetensors`` file written by this project: its tensors and metadata.

    Nothing in the file is executed: the header is JSON and the tensors are raw bytes. Zip
    archives (Stable-Baselines3's format) and pickles are refused before anything is decoded.

    Parameters
    ----------
    path : path
    expected_format : str
        The ``format`` metadata entry the file must have (:data:`POLICY_FORMAT`, ...).
    parameter : str
        Parameter name carried by the :class:`ParameterError` raised for a bad file.

    Raises
    ------
    ParameterError
        With a one-line message naming the file: missing, not a regular file, too large, a zip
        archive or pickle, truncated or damaged, or of another format.
    """
    file = Path(path)
    where = str(file)
    if not file.is_file():
        raise ParameterError(parameter, f"{where}: no such file")
    size = file.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ParameterError(parameter, f"{where}: {size} bytes, more than the "
                                        f"{MAX_FILE_BYTES} a policy file may have")
    data = file.read_bytes()
    kind = file_format(data)
    if kind == "zip" or file.suffix.lower() == ".zip":
        raise ParameterError(parameter, (
            f"{where}: a zip archive (Stable-Baselines3's model format) is never loaded, since "
            f"its 'data' entry can hold pickled objects that run code when read; this project "
            f"loads policies only from the .safetensors files train.py writes"))
    if kind == "pickle":
        raise ParameterError(parameter, f"{where}: a pickle (torch.save) file is never loaded, "
                                        f"since reading it can run code")
    if len(data) < 8:
        raise ParameterError(parameter, f"{where}: empty or truncated ({len(data)} bytes)")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > len(data) - 8:
        raise ParameterError(parameter, f"{where}: truncated (header of {header_len} bytes in a "
                                        f"file of {len(data)})")
    try:
        # bounded nesting: a header nested 100k deep is refused, not a RecursionError
        header = loads_json_bounded(data[8:8 + header_len])
    except (UnicodeDecodeError, ValueError):
        raise ParameterError(parameter, f"{where}: not a safetensors file (bad header)") from None
    metadata = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
        raise ParameterError(parameter, f"{where}: no metadata; not written by this project")
    if metadata.get("format") != expected_format:
        raise ParameterError(parameter, f"{where}: format {metadata.get('format')!r}, expected "
                                        f"{expected_format!r}")
    try:
        from safetensors.torch import load

        tensors = load(data)
    except Exception as err:  # safetensors raises its own SafetensorError for damaged files
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ParameterError(parameter, f"{where}: damaged safetensors file ({first})") from None
    return tensors, metadata


def check_section_metadata(metadata: Mapping[str, str], section: SectionModel, where: str,
                           parameter: str = "path") -> None:
    """Raise :class:`ParameterError` unless the file's section is ``section``."""
    mine = section_metadata(section)
    theirs = {key: metadata.get(key) for key in _SECTION_KEYS}
    if theirs != mine:
        got = ", ".join(f"{k}={theirs[k]}" for k in _SECTION_KEYS)
        want = ", ".join(f"{k}={mine[k]}" for k in _SECTION_KEYS)
        raise ParameterError(parameter, f"{where}: trained for another fence ({got}), not this "
                                        f"one ({want})")


def read_architecture(metadata: Mapping[str, str], where: str,
                      parameter: str = "path") -> tuple[int, int]:
    """``(hidden_size, num_layers)`` from a file's metadata, validated."""
    try:
        hidden, layers = int(metadata["hidden_size"]), int(metadata["num_layers"])
        return check_architecture(hidden, layers)
    except (KeyError, ValueError) as err:
        raise ParameterError(parameter, f"{where}: bad network size in its metadata "
                                        f"({err})") from None


def save_policy(policy: ActorCriticPolicy, path: str | Path, section: SectionModel, *,
                hidden_size: int, num_layers: int) -> Path:
    """Write ``policy``'s weights and what rebuilds it to a ``.safetensors`` file, atomically.

    Parameters
    ----------
    policy : ActorCriticPolicy
        Built as by :func:`build_policy` (a PPO model's ``model.policy``).
    path : path
        Target file (conventionally ``model.safetensors`` in a run folder).
    section : SectionModel
        The section it patrols; recorded so that a load for another fence is refused.
    hidden_size, num_layers : int
        The network size it was built with.
    """
    from analytic.files import write_bytes_atomic

    hidden_size, num_layers = check_architecture(hidden_size, num_layers)
    metadata = {"format": POLICY_FORMAT, "hidden_size": str(hidden_size),
                "num_layers": str(num_layers), **section_metadata(section)}
    head, certainty = policy_head_of(policy)
    if head != DEFAULT_POLICY_HEAD:  # files of the default head stay as they were
        metadata["policy_head"] = head
        metadata["certainty"] = repr(certainty)
    state = policy.state_dict()
    check_finite_tensors(state, str(path))  # a diverged network never replaces a good file
    return write_bytes_atomic(path, safetensors_bytes(state, metadata))


def load_policy(path: str | Path, section: SectionModel,
                parameter: str = "path") -> ActorCriticPolicy:
    """Rebuild the policy saved by :func:`save_policy` (no code from the file runs).

    Raises
    ------
    ParameterError
        Naming ``parameter``, with a one-line message: the file is missing, a zip or pickle,
        damaged, for another fence, or its tensors do not fit the network it describes.
    """
    tensors, metadata = read_safetensors(path, POLICY_FORMAT, parameter)
    where = str(path)
    check_section_metadata(metadata, section, where, parameter)
    hidden, layers = read_architecture(metadata, where, parameter)
    try:
        head, certainty = check_policy_head(metadata.get("policy_head", DEFAULT_POLICY_HEAD),
                                            float(metadata.get("certainty", CERTAINTY)))
    except (ParameterError, ValueError) as err:
        raise ParameterError(parameter, f"{where}: bad policy head in its metadata "
                                        f"({err})") from None
    check_network_fits(path, section, hidden, layers, parameter)  # before building it
    policy = build_policy(section, hidden, layers, head, certainty)
    try:
        check_state_dict(tensors, policy.state_dict(), where)
    except ValueError as err:
        raise ParameterError(parameter, str(err)) from None
    policy.load_state_dict(tensors, strict=True)
    policy.set_training_mode(False)
    return policy


# ----------------------------------------------------------------------------- the policy
class LearnedPolicy:
    """A trained SB3 policy behind the :class:`~agents.base.PatrolPolicy` interface.

    Parameters
    ----------
    model : BaseAlgorithm or ActorCriticPolicy
        A trained on-policy model (e.g. PPO) with an actor-critic policy, or the policy itself
        (as :meth:`load` rebuilds it).
    section : SectionModel
        The section the model patrols (every robot shares the one policy).
    name : str
    """

    def __init__(self, model: BaseAlgorithm | ActorCriticPolicy, section: SectionModel,
                 name: str = "learned") -> None:
        from stable_baselines3.common.policies import ActorCriticPolicy

        policy = model if isinstance(model, ActorCriticPolicy) else getattr(model, "policy", None)
        if not isinstance(policy, ActorCriticPolicy):
            raise ValueError(f"model must be or have an ActorCriticPolicy, got "
                             f"{type(policy)!r}")
        self.policy: ActorCriticPolicy = policy
        self.section = section
        self.name = name

    @classmethod
    def load(cls, path: str | Path, section: SectionModel, name: str = "learned") -> LearnedPolicy:
        """Load a policy saved by :func:`save_policy` (``model.safetensors`` of a run folder).

        SB3 zip archives and pickles are refused with a :class:`ParameterError` naming ``path``.
        """
        return cls(load_policy(path, section), section, name)

    def seed(self, seed: int | None) -> None:
        """Seed torch, which SB3's ``predict`` samples actions from."""
        if seed is not None:
            import torch as th

            th.manual_seed(seed)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[NDArray[np.int64], None]:
        """Actions for a batch of observations (0 straight, 1 turn), sampled from the network.

        The law of SB3's ``predict`` (a draw from the actor's softmax, or its argmax with
        ``deterministic=True``), computed from the actor's logits without building a
        distribution object per call (the report's Monte Carlo calls it every step); the
        draws come from torch's generator (:meth:`seed`). :meth:`straight_table` is its
        ``deterministic=False`` law.
        """
        import torch as th

        obs = np.asarray(observation, dtype=np.float32)
        flat = th.as_tensor(obs.reshape(-1, obs.shape[-1]))
        policy = self.policy
        with th.no_grad():
            features = policy.extract_features(flat, policy.pi_features_extractor)
            if isinstance(features, tuple):  # separate actor / critic features
                features = features[0]
            logits = policy.action_net(policy.mlp_extractor.forward_actor(features))
            if logits.shape[-1] != 2:
                raise ValueError(f"policy must have 2 actions, got {logits.shape[-1]}")
            # P(straight) = softmax(logits)[0] = sigmoid(l0 - l1), through the policy's head
            straight = _straight_of_logits(logits, *policy_head_of(policy))
            go = straight >= 0.5 if deterministic else th.rand(straight.shape) < straight
        actions = np.where(go.numpy(), STRAIGHT, 1 - STRAIGHT).astype(np.int64)
        return actions.reshape(obs.shape[:-1]), None

    def straight_table(self) -> FloatArray:
        """The exact straight-probability table, shape (d, 2)."""
        return extract_straight_table(self.policy, self.section)


# ----------------------------------------------------------------------------- checks
# (agents.runs re-exports these: its checkpoints and this module's policy files use them)
class DivergenceError(ValueError):
    """Training produced values that must not be saved (NaN, infinity, negative moments)."""


def check_finite_tensors(tensors: Mapping[str, th.Tensor], where: str) -> None:
    """Raise :class:`DivergenceError` unless every tensor is finite and every Adam second
    moment (``exp_avg_sq``) is non-negative; checked before a file is written."""
    import torch as th

    for name, value in tensors.items():
        if value.is_floating_point() and not bool(th.isfinite(value).all()):
            raise DivergenceError(
                f"training diverged: {name} holds NaN or infinity, so {where} was not "
                f"written (the last good one is kept); resume from it with a smaller "
                f"--learning-rate, or start again")
        if name.endswith("exp_avg_sq") and bool((value < 0).any()):
            raise DivergenceError(
                f"training diverged: {name} (Adam's second moment) is negative, so {where} "
                f"was not written (the last good one is kept)")


def network_parameters(section: SectionModel, hidden_size: int, num_layers: int) -> int:
    """Number of floats in the state dict of :func:`agents.learned.build_policy`'s network."""
    obs = int(free_state_observations(section).shape[-1])
    if num_layers == 0:
        tower, last = 0, obs
    else:
        tower = (obs * hidden_size + hidden_size
                 + (num_layers - 1) * (hidden_size * hidden_size + hidden_size))
        last = hidden_size
    return 2 * tower + (last * 2 + 2) + (last + 1)  # policy and value towers, both heads


def check_network_fits(path: str | Path, section: SectionModel, hidden_size: int,
                       num_layers: int, parameter: str = "path") -> None:
    """Refuse, before a network is built, a file too small to hold its float32 weights.

    A header may claim any network within :func:`agents.learned.check_architecture`'s bounds
    (4096 x 8: a gigabyte to build); this compares the size that network needs with the
    file's, so a tiny file claiming a huge network costs nothing.
    """
    file = Path(path)
    if not file.is_file() or file.suffix.lower() == ".zip":
        return  # the reader names the missing file, or refuses the zip
    with open(file, "rb") as stream:
        head = stream.read(FORMAT_PROBE_BYTES)
        size = os.fstat(stream.fileno()).st_size
    if file_format(head, size) != "safetensors":
        return  # empty, a zip, a pickle or damaged: the reader refuses it, naming what it is
    needed = 4 * network_parameters(section, hidden_size, num_layers)
    if size < needed:
        raise ParameterError(parameter, f"{file}: truncated or damaged: {size} bytes cannot "
                                        f"hold the {num_layers} x {hidden_size} network its "
                                        f"settings describe ({needed} bytes of weights)")
