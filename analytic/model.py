"""The fence-patrol model: parameters, validation, state indexing and the one transition rule.

Everything that simulates or analyses the patrol takes its conventions from here
(see ``docs/model.md``, the model page of the docs):

* a robot's state is ``(pos, h, c)``: position ``pos`` in ``0..d-1`` inside its section,
  heading index ``h`` (0 means +1, towards higher positions; 1 means -1) and ``c`` in
  ``0..tau-1``, the steps of an ongoing turn still to be spent in place (``c = 0``: free);
* ``tau = 0`` means free turns: a turn flips the heading and moves one segment the new way in
  the same step; there is no turn phase, and arrays keep a turn axis of length
  ``max(tau, 1)`` (:func:`turn_axis`);
* a *policy* is an array ``(d, 2)`` of straight-probabilities ``p(pos, h)`` for free states;
* flat state index ``s = (pos * 2 + h) * m + c`` with ``m = max(tau, 1)``, the C order of an
  array ``(d, 2, m)``: :func:`flat_state`, and its inverse :func:`state_parts`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from analytic.errors import ParameterError

Topology = Literal["line", "ring"]
TOPOLOGIES: tuple[str, ...] = ("line", "ring")
#: heading index -> direction of travel
HEADINGS: tuple[int, int] = (+1, -1)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: most robots of a :class:`FenceModel`: the model keeps one territory (a Python tuple) per
#: robot, about :data:`MODEL_BYTES_PER_ROBOT` bytes each, so a million robots are ~140 MB and
#: a second of work; beyond this, the constructor refuses from the number alone
MAX_ROBOTS = 1 << 20
#: measured peak of FenceModel(10**6, 10**6): 137 MB, about 140 bytes a robot
MODEL_BYTES_PER_ROBOT = 140


# ----------------------------------------------------------------------------- validation
def check_int(name: str, value: object, minimum: int = 1) -> int:
    """Return ``value`` as an ``int`` or raise ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, Integral | np.integer):
        if isinstance(value, float | np.floating) and float(value).is_integer():
            value = int(value)
        else:
            raise ParameterError(
                name, f"{name} must be an integer >= {minimum}, got {value!r}")
    ivalue = int(value)
    if ivalue < minimum:
        raise ParameterError(
            name, f"{name} must be an integer >= {minimum}, got {ivalue!r}")
    return ivalue


def check_probability(name: str, value: object, *, allow_zero: bool = True) -> float:
    """Return ``value`` as a float in [0, 1] (or (0, 1] when ``allow_zero`` is false)."""
    if isinstance(value, bool) or not isinstance(value, Real | np.floating | np.integer):
        raise ParameterError(
            name, f"{name} must be a number in {'[0, 1]' if allow_zero else '(0, 1]'}, "
                         f"got {value!r}")
    fvalue = float(value)
    low_ok = fvalue >= 0.0 if allow_zero else fvalue > 0.0
    if math.isnan(fvalue) or not low_ok or fvalue > 1.0:
        raise ParameterError(
            name, f"{name} must be in {'[0, 1]' if allow_zero else '(0, 1]'}, "
                         f"got {value!r}")
    return fvalue


def check_topology(topology: object) -> Topology:
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    return topology  # type: ignore[return-value]


def as_policy(straight: ArrayLike, d: int, name: str = "straight") -> FloatArray:
    """Validate a policy and return it as a float64 array of shape ``(d, 2)``.

    Parameters
    ----------
    straight : float or array_like, shape (d, 2)
        A constant straight-probability, or one per free state ``[pos, h]``.
    d : int
        Segments per section.
    """
    d = check_int("d", d)
    raw = None
    if straight is not None and not isinstance(straight, str | bool | np.bool_):
        try:
            raw = np.asarray(straight)
        except ValueError:  # ragged nested lists
            raw = None
        # A list mixing booleans and numbers converts silently; True is not a probability.
        if (raw is not None and isinstance(straight, list | tuple)
                and any(isinstance(x, bool | np.bool_)
                        for x in np.asarray(straight, dtype=object).ravel().tolist())):
            raise ParameterError(
            name, f"{name} must hold probabilities, got booleans in {straight!r}")
    if raw is None or raw.dtype.kind not in "fiu":
        got = f"an array of dtype {raw.dtype}" if raw is not None and raw.ndim else repr(straight)
        raise ParameterError(
            name, f"{name} must be a number or an array of shape ({d}, 2) of "
                         f"probabilities, got {got}")
    arr = raw.astype(np.float64)
    if arr.ndim == 0:
        check_probability(name, float(arr))
        return np.full((d, 2), float(arr))
    if arr.shape != (d, 2):
        raise ParameterError(
            name, f"{name} must be a scalar or have shape ({d}, 2), got shape {arr.shape}")
    bad = ~((arr >= 0.0) & (arr <= 1.0))  # also catches NaN
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(
            name, f"{name} must hold probabilities in [0, 1], got {arr[idx]!r} at {idx}")
    return np.array(arr, dtype=np.float64, copy=True)


def turn_axis(tau: int) -> int:
    """Length of the turn axis of state arrays: ``max(tau, 1)`` (``tau = 0``: free turns)."""
    return max(int(tau), 1)


# int arguments also fit the array overload; the first match (int -> int) is the intended one
@overload
def flat_state(pos: int, h: int, c: int, tau: int) -> int: ...  # type: ignore[overload-overlap]


@overload
def flat_state(pos: IntArray | int, h: IntArray | int, c: IntArray | int,
               tau: int) -> IntArray: ...


def flat_state(pos: IntArray | int, h: IntArray | int, c: IntArray | int,
               tau: int) -> IntArray | int:
    """Flat index of robot states ``(pos, h, c)``: ``(pos * 2 + h) * max(tau, 1) + c``.

    The one state layout of the project: the C order of an array ``(d, 2, max(tau, 1))``, so
    state ``s`` of a section of ``d`` positions lies in ``0 .. 2 * d * max(tau, 1) - 1``.
    :func:`state_parts` is its inverse.

    Parameters
    ----------
    pos : int or int array
        Position inside the robot's section, ``0 .. d-1``.
    h : int or int array
        Heading index: 0 for +1 (towards higher positions), 1 for -1.
    c : int or int array
        Steps of an ongoing turn still to be spent in place, ``0 .. max(tau, 1) - 1``.
    tau : int
        The turn cost (0: free turns); a turn-axis length ``max(tau, 1)`` gives the same
        result, so callers holding the width may pass it instead.

    Returns
    -------
    int or int array
        An ``int`` for ``int`` arguments, otherwise an array broadcast over the arguments (with
        their integer dtype: the arithmetic is the caller's, no conversion). Nothing is
        validated: this sits in the inner loops; :func:`check_state` validates one state.

    Examples
    --------
    >>> flat_state(2, 1, 0, tau=3)
    15
    >>> [int(part) for part in state_parts(15, tau=3)]
    [2, 1, 0]
    """
    return (pos * 2 + h) * turn_axis(tau) + c  # type: ignore[return-value]


def state_parts(index: ArrayLike, tau: int) -> tuple[IntArray, IntArray, IntArray]:
    """Robot states ``(pos, h, c)`` of flat indices: the inverse of :func:`flat_state`.

    Parameters
    ----------
    index : int or array_like of int
        Flat states ``(pos * 2 + h) * max(tau, 1) + c``.
    tau : int
        The turn cost (0: free turns), or the turn-axis length ``max(tau, 1)``.

    Returns
    -------
    pos, h, c : int64 arrays of the shape of ``index``
    """
    pos_h, c = np.divmod(np.asarray(index, dtype=np.int64), turn_axis(tau))
    pos, h = np.divmod(pos_h, 2)
    return pos, h, c


def check_tau(tau: object, d: int | None = None) -> int:
    """Validate a turn cost: an integer >= 0; ``tau = 0`` (free turns) needs ``d >= 2``."""
    value = check_int("tau", tau, 0)
    if value == 0 and d is not None and d < 2:
        raise ParameterError(
            "tau", f"tau = 0 (free turns) needs d >= 2 segments per section, got d={d}: "
                   f"a robot with free turns moves every step")
    return value


def check_state(name: str, state: object, d: int, tau: int) -> tuple[int, int, int]:
    """Validate a robot state ``(pos, h, c)``."""
    if not isinstance(state, tuple | list | np.ndarray) or len(state) != 3:
        raise ParameterError(
            name, f"{name} must be a triple (pos, heading index, c), got {state!r}")
    raw_pos, raw_h, raw_c = state[0], state[1], state[2]
    try:
        pos = check_int(f"{name}[0] (pos)", raw_pos, 0)
        h = check_int(f"{name}[1] (heading index)", raw_h, 0)
        c = check_int(f"{name}[2] (c)", raw_c, 0)
    except ValueError as err:
        raise ValueError(f"{err} in {name}={state!r}") from None
    if pos >= d or h > 1 or c >= turn_axis(tau):
        raise ParameterError(
            name, f"{name} must satisfy 0 <= pos < {d}, heading index in (0, 1), "
                         f"0 <= c < {turn_axis(tau)}; got {state!r}")
    return pos, h, c


# ----------------------------------------------------------------------------- the models
@dataclass(frozen=True)
class SectionModel:
    """One robot patrolling a section of ``d`` segments (the unit the analysis works on).

    Attributes
    ----------
    d : segments in the section
    t : penetration time, steps an intruder spends in its segment
    tau : steps a turn-around costs (0: free turns, needs d >= 2)
    p_d : detection probability of one step of a robot in the intruder's segment
    topology : ``"line"`` (open fence, forced turns at the ends) or ``"ring"`` (cycle of d)
    """

    d: int
    t: int
    tau: int = 1
    p_d: float = 1.0
    topology: Topology = "line"

    def __post_init__(self) -> None:
        object.__setattr__(self, "d", check_int("d", self.d))
        object.__setattr__(self, "t", check_int("t", self.t))
        object.__setattr__(self, "tau", check_tau(self.tau, self.d))
        object.__setattr__(self, "p_d", check_probability("p_d", self.p_d, allow_zero=False))
        object.__setattr__(self, "topology", check_topology(self.topology))

    @property
    def turn_axis(self) -> int:
        """Length of the turn axis of state arrays, ``max(tau, 1)``."""
        return turn_axis(self.tau)

    @property
    def num_states(self) -> int:
        return 2 * self.d * self.turn_axis

    def state_index(self, pos: int, h: int, c: int = 0) -> int:
        """The flat index of state ``(pos, h, c)`` (:func:`flat_state`)."""
        return flat_state(pos, h, c, self.tau)

    def state_of(self, index: int) -> tuple[int, int, int]:
        """The state ``(pos, h, c)`` of a flat index, as Python ints (:func:`state_parts`)."""
        pos, h, c = state_parts(int(index), self.tau)
        return int(pos), int(h), int(c)

    def states(self) -> list[tuple[int, int, int]]:
        return [self.state_of(s) for s in range(self.num_states)]


Coupling = Literal["coordinated", "independent"]
COUPLINGS: tuple[str, ...] = ("coordinated", "independent")


class _DefaultProbability(float):
    """The default ``p_detect`` (1.0), told apart from a 1.0 given explicitly.

    A sensing profile sets ``p_detect`` to its offset-0 entry; only an explicit ``p_detect`` that
    disagrees with it is an error, so the default must be recognisable.
    """


_P_DETECT_DEFAULT = _DefaultProbability(1.0)

Territory = tuple[int, int]
SensingProfile = tuple[tuple[int, float], ...]


def equal_sections(num_segments: int, num_robots: int, overlap: int = 0) -> tuple[Territory, ...]:
    """The equal sections ``[r*d, r*d + d - 1]``, each extended by ``overlap`` at its inner ends.

    Parameters are validated by :class:`FenceModel`; ``num_segments`` must be divisible by
    ``num_robots``.
    """
    d = num_segments // num_robots
    out = []
    for r in range(num_robots):
        first = r * d - (overlap if r > 0 else 0)
        last = r * d + d - 1 + (overlap if r < num_robots - 1 else 0)
        out.append((first, last))
    return tuple(out)


def check_territories(value: object, num_segments: int, num_robots: int) -> tuple[Territory, ...]:
    """Validate explicit territories: one ``(first, last)``, 0 <= first <= last < N, per robot."""
    if isinstance(value, str | bytes) or not isinstance(value, tuple | list | np.ndarray):
        raise ParameterError(
            "territories", f"territories must be one (first, last) pair per robot, got {value!r}")
    items = list(value)
    if len(items) != num_robots:
        raise ParameterError(
            "territories", f"territories must give one (first, last) pair for each of the "
                           f"num_robots={num_robots} robots, got {len(items)} in {value!r}")
    out = []
    for r, item in enumerate(items):
        if isinstance(item, str | bytes) or not isinstance(item, tuple | list | np.ndarray) \
                or len(item) != 2:
            raise ParameterError(
                "territories", f"territories[{r}] must be a pair (first, last), got {item!r}")
        try:
            first = check_int(f"territories[{r}] first", item[0], 0)
            last = check_int(f"territories[{r}] last", item[1], 0)
        except ValueError as err:
            raise ParameterError("territories", f"territories: {err}") from None
        if first > last:
            raise ParameterError(
                "territories", f"territories[{r}] must have first <= last, got {item!r}")
        if last >= num_segments:
            raise ParameterError(
                "territories", f"territories[{r}]={item!r} leaves the fence of "
                               f"num_segments={num_segments} (segments 0..{num_segments - 1})")
        out.append((first, last))
    return tuple(out)


def check_sensing(value: object, num_segments: int, topology: str) -> SensingProfile:
    """Validate a sensing profile ``{offset: probability}`` (a dict or pairs).

    Returns the profile as a sorted tuple of ``(offset, probability)`` pairs without the zero
    entries (they sense nothing), so equal profiles compare equal.
    """
    if isinstance(value, dict):
        pairs = list(value.items())
    elif isinstance(value, tuple | list) and not isinstance(value, str):
        pairs = []
        for item in value:
            if isinstance(item, str | bytes) or not isinstance(item, tuple | list) \
                    or len(item) != 2:
                raise ParameterError(
                    "sensing", f"sensing must be a dict {{offset: probability}} or "
                               f"(offset, probability) pairs, got {item!r} in {value!r}")
            pairs.append((item[0], item[1]))
    else:
        raise ParameterError(
            "sensing", f"sensing must be a dict {{offset: probability}} or (offset, probability) "
                       f"pairs, got {value!r}")
    if topology == "ring":
        low, high = -((num_segments - 1) // 2), num_segments // 2  # -N/2 < offset <= N/2
    else:
        low, high = -(num_segments - 1), num_segments - 1
    profile: dict[int, float] = {}
    for offset, probability in pairs:
        if isinstance(offset, bool) or not isinstance(offset, Integral | np.integer):
            raise ParameterError(
                "sensing", f"sensing offsets must be integers, got {offset!r} in {value!r}")
        off = int(offset)
        if not low <= off <= high:
            raise ParameterError(
                "sensing", f"sensing offset {off} is outside the fence's {low}..{high} "
                           f"({topology}, num_segments={num_segments})")
        if off in profile:
            raise ParameterError("sensing", f"sensing gives offset {off} twice in {value!r}")
        try:
            profile[off] = check_probability(f"sensing[{off}]", probability)
        except ValueError as err:
            raise ParameterError("sensing", f"sensing: {err}") from None
    kept = tuple(sorted((off, prob) for off, prob in profile.items() if prob > 0.0))
    if not kept:
        raise ParameterError(
            "sensing", f"sensing must give some offset a positive probability, got {value!r}")
    return kept


@dataclass(frozen=True)
class FenceModel:
    """A fence of ``num_segments`` segments patrolled by ``num_robots`` robots.

    By default robot ``r`` owns section ``r``: global segments ``r*d .. r*d + d - 1`` with
    ``d = num_segments // num_robots`` (an error unless it divides evenly), and detects only in
    its own segment with probability ``p_detect``. On the ring the robots move in unison, so
    keeping each robot in "its" section of d positions taken as a cycle is the same patrol up
    to relabelling the robots.

    The keyword fields generalise this (docs/model.md, "Segments watched by several robots"):

    territories : one ``(first, last)`` pair of global segments (inclusive) per robot, or None
        for the equal sections; after construction always the concrete tuple of pairs.
        Explicit territories may differ in length, overlap and leave gaps, and need not divide
        the fence evenly (line only).
    overlap : int >= 0
        Shorthand: the equal sections extended by ``overlap`` segments at each inner end.
    sensing : dict ``{offset: probability}`` or pairs, or None (= ``{0: p_detect}``)
        A robot at fence segment x with heading h senses segment j at offset ``(j - x) * h``.
        Stored as a sorted tuple of ``(offset, probability)`` pairs (zero entries dropped);
        ``p_detect`` becomes its offset-0 entry (0 when it has none), and an explicit
        ``p_detect`` that disagrees is an error.
    coupling : ``"coordinated"`` (one shared uniform per step) or ``"independent"``.
    """

    num_segments: int
    num_robots: int = 1
    tau: int = 1
    penetration_time: int = 1
    p_detect: float = _P_DETECT_DEFAULT
    topology: Topology = "line"
    # None (the equal sections) is accepted; after __post_init__ always the concrete pairs
    territories: tuple[Territory, ...] = None  # type: ignore[assignment]
    overlap: int = 0
    sensing: SensingProfile | dict[int, float] | None = None
    coupling: Coupling = "coordinated"

    def __post_init__(self) -> None:
        n = check_int("num_segments", self.num_segments)
        k = check_int("num_robots", self.num_robots)
        if k > MAX_ROBOTS:  # before the territories are built: ~52 s and 14 GB for 10**8
            raise ParameterError(
                "num_robots", f"num_robots={k}: the model's territories alone would take about "
                              f"{k * MODEL_BYTES_PER_ROBOT / 2**30:.3g} GiB (one Python tuple, "
                              f"~{MODEL_BYTES_PER_ROBOT} bytes, per robot); at most "
                              f"{MAX_ROBOTS:,} robots")
        if k > n:
            raise ParameterError("num_robots", f"num_robots must be <= num_segments={n}, got {k}")
        topology = check_topology(self.topology)
        overlap = check_int("overlap", self.overlap, 0)
        if topology == "ring" and overlap:
            raise ParameterError(
                "overlap", f"overlap={overlap} on the ring: territories and overlap belong to "
                           f"the line")
        if self.territories is None:
            if n % k:
                raise ParameterError(
                    "num_segments", f"num_segments={n} must be divisible by num_robots={k} "
                                    f"(sections of equal length d = N / k; give territories "
                                    f"explicitly otherwise)")
            if overlap and k > 1 and overlap > n // k:
                raise ParameterError(
                    "overlap", f"overlap={overlap} makes a territory leave the fence: the "
                               f"sections have d={n // k} segments, so overlap must be <= {n // k}")
            territories = equal_sections(n, k, overlap)
        else:
            territories = check_territories(self.territories, n, k)
            if overlap:
                if n % k or territories != equal_sections(n, k, overlap):
                    raise ParameterError(
                        "overlap", f"overlap={overlap} with explicit territories {territories}: "
                                   f"give one or the other (overlap extends the equal sections)")
        if topology == "ring" and (n % k or territories != equal_sections(n, k)):
            raise ParameterError(
                "territories", f"territories {territories} on the ring: the ring keeps the "
                               f"equal sections of robots moving in unison (territories and "
                               f"overlap belong to the line)")
        object.__setattr__(self, "num_segments", n)
        object.__setattr__(self, "num_robots", k)
        object.__setattr__(self, "overlap", overlap)
        object.__setattr__(self, "territories", territories)
        object.__setattr__(self, "topology", topology)
        object.__setattr__(self, "tau", check_tau(self.tau, min(self.territory_lengths)))
        object.__setattr__(self, "penetration_time",
                           check_int("penetration_time", self.penetration_time))
        explicit_p = not isinstance(self.p_detect, _DefaultProbability)
        if self.sensing is None:
            p_detect = check_probability("p_detect", self.p_detect, allow_zero=False)
            sensing: SensingProfile = ((0, p_detect),)
        else:
            sensing = check_sensing(self.sensing, n, topology)
            p_detect = dict(sensing).get(0, 0.0)
            if explicit_p:
                given = check_probability("p_detect", self.p_detect)
                if given != p_detect:
                    raise ParameterError(
                        "p_detect", f"p_detect={given!r} disagrees with the sensing profile's "
                                    f"offset-0 probability {p_detect!r} (p_detect is sensing[0]; "
                                    f"give one or make them agree)")
        object.__setattr__(self, "p_detect", float(p_detect))
        object.__setattr__(self, "sensing", sensing)
        if self.coupling not in COUPLINGS:
            raise ParameterError(
                "coupling", f"coupling must be one of {COUPLINGS}, got {self.coupling!r}")

    # ------------------------------------------------------------------ territories
    @property
    def territory_lengths(self) -> tuple[int, ...]:
        """d_r, the positions of each robot's territory."""
        return tuple(last - first + 1 for first, last in self._territories)

    @property
    def _territories(self) -> tuple[Territory, ...]:
        return self.territories

    @property
    def sensing_profile(self) -> dict[int, float]:
        """The sensing profile as a dict ``{offset: probability}`` (zero entries left out)."""
        return dict(self.sensing)  # type: ignore[arg-type]  # normalised by __post_init__

    @property
    def is_partition(self) -> bool:
        """True for the paper's layout: equal disjoint sections, profile ``{0: p_detect}``."""
        k, n = self.num_robots, self.num_segments
        return (n % k == 0 and self._territories == equal_sections(n, k)
                and self.sensing == ((0, self.p_detect),))

    def robot_section(self, robot: int) -> SectionModel:
        """The :class:`SectionModel` of robot ``robot``'s territory (its own ``d_r``; ``p_d`` is
        ``p_detect``, or 1 when the profile has no offset 0: the section model then only
        carries the moves)."""
        r = self._check_robot(robot)
        return SectionModel(self.territory_lengths[r], self.penetration_time, self.tau,
                            self.p_detect if self.p_detect > 0 else 1.0, self.topology)

    def _check_robot(self, robot: object) -> int:
        r = check_int("robot", robot, 0)
        if r >= self.num_robots:
            raise ParameterError("robot", f"robot must be < num_robots={self.num_robots}, got {r}")
        return r

    @property
    def section_length(self) -> int:
        """d, segments per section (territories of equal length only)."""
        lengths = set(self.territory_lengths)
        if len(lengths) != 1:
            raise ParameterError(
                "territories", f"the territories {self.territories} differ in length "
                               f"{self.territory_lengths}: there is no one section length; "
                               f"use territory_lengths or robot_section(r)")
        return lengths.pop()

    @property
    def section(self) -> SectionModel:
        """The :class:`SectionModel` shared by every robot (territories of equal length only)."""
        return SectionModel(self.section_length, self.penetration_time, self.tau,
                            self.p_detect if self.p_detect > 0 else 1.0, self.topology)

    def to_local(self, segment: int) -> tuple[int, int]:
        """Global segment -> (robot, position inside its territory); the owner must be unique."""
        g = check_int("segment", segment, 0)
        if g >= self.num_segments:
            raise ParameterError(
                "segment", f"segment must be < num_segments={self.num_segments}, got {g}")
        owners = [(r, g - first) for r, (first, last) in enumerate(self._territories)
                  if first <= g <= last]
        if len(owners) != 1:
            raise ParameterError(
                "segment", f"segment {g} lies in {len(owners)} territories of "
                           f"{self.territories}: no unique (robot, position)")
        return owners[0]

    def to_global(self, robot: int, pos: int) -> int:
        """(robot, position inside its territory) -> global segment."""
        r = self._check_robot(robot)
        p = check_int("pos", pos, 0)
        d_r = self.territory_lengths[r]
        if p >= d_r:
            if len(set(self.territory_lengths)) == 1:
                raise ParameterError("pos", f"pos must be < section length d={d_r}, got {p}")
            raise ParameterError("pos", f"pos must be < territory length d_{r}={d_r}, got {p}")
        return self._territories[r][0] + p


#: The project's default fence (training default; one of its sections is the analytic default).
DEFAULT_FENCE = FenceModel(num_segments=24, num_robots=3, tau=1, penetration_time=12,
                           p_detect=0.9)
#: The default constant straight-probability of the command-line tools.
DEFAULT_STRAIGHT = 0.5


# ----------------------------------------------------------------------------- transitions
def state_straight_probabilities(d: int, tau: int, straight: ArrayLike) -> FloatArray:
    """Straight-probability of every flat state: the policy's when free, 1 mid-turn.

    Returns
    -------
    ndarray, float64, shape (2 * d * max(tau, 1),)
        (Where the move is forced both successors coincide, so the value there does not
        matter.)
    """
    policy = as_policy(straight, d)
    pos, h, c = state_parts(np.arange(2 * d * turn_axis(tau)), tau)
    return np.where(c == 0, policy[pos, h], 1.0)


def forced_turns(d: int, topology: str = "line") -> NDArray[np.bool_]:
    """Free states whose move is a forced turn: facing out of a line section.

    Returns
    -------
    ndarray, bool, shape (d, 2)
        ``[pos, h]`` is True at ``(d-1, +1)`` and ``(0, -1)`` on the line; none on the ring.
    """
    mask = np.zeros((check_int("d", d), 2), dtype=bool)
    if check_topology(topology) == "line":
        mask[d - 1, 0] = mask[0, 1] = True
    return mask


def inward_ends(d: int, tau: int, topology: str = "line") -> NDArray[np.bool_]:
    """Free states that cannot turn: with free turns (``tau = 0``), facing into a line section.

    Returns
    -------
    ndarray, bool, shape (d, 2)
        ``[pos, h]`` is True at ``(0, +1)`` and ``(d-1, -1)`` on the line when ``tau = 0``
        (a turn there would leave the section); none otherwise.
    """
    mask = np.zeros((check_int("d", d), 2), dtype=bool)
    if check_topology(topology) == "line" and check_int("tau", tau, 0) == 0:
        mask[0, 0] = mask[d - 1, 1] = True
    return mask


def choice_states(d: int, tau: int, topology: str = "line") -> NDArray[np.bool_]:
    """Free states whose straight-probability matters: neither forced nor unable to turn.

    Returns
    -------
    ndarray, bool, shape (d, 2)
    """
    return ~(forced_turns(d, topology) | inward_ends(d, tau, topology))


def next_position_heading(pos: IntArray, h: IntArray, c: IntArray, turn: NDArray[np.bool_],
                          d: int, tau: int, topology: str = "line"
                          ) -> tuple[IntArray, IntArray, IntArray]:
    """Apply one time step of docs/model.md to robot states (vectorised; the shared rule).

    Parameters
    ----------
    pos, h, c : int arrays of the same shape
        Current states.
    turn : bool array of the same shape
        The decision of each robot in a free state (True: turn around). Ignored mid-turn;
        replaced by a forced turn at an outward-facing end of a line section, and with
        ``tau = 0`` ignored at an inward-facing end (the robot cannot turn there).

    Returns
    -------
    pos, h, c : the states one step later.
    """
    d = check_int("d", d)
    tau = check_tau(tau, d)
    check_topology(topology)
    pos = np.asarray(pos, dtype=np.int64)
    h = np.asarray(h, dtype=np.int64)
    c = np.asarray(c, dtype=np.int64)
    turn = np.asarray(turn, dtype=bool)
    for label, arr, top in (("pos", pos, d), ("h", h, 2), ("c", c, turn_axis(tau))):
        if arr.size and (arr.min() < 0 or arr.max() >= top):
            raise ValueError(f"{label} must lie in 0..{top - 1}, "
                             f"got values {arr.min()}..{arr.max()}")
    free = c == 0
    outward = forced_turns(d, topology)[pos, h]
    turning = free & (turn | outward) & ~inward_ends(d, tau, topology)[pos, h]
    going = free & ~turning
    direction = 1 - 2 * h
    # tau = 0: a turn moves one segment in the new direction in the same step
    new_pos = np.where(going, pos + direction,
                       np.where(turning & (tau == 0), pos - direction, pos))
    if topology == "ring":
        new_pos = np.mod(new_pos, d)
    new_h = np.where(turning, 1 - h, h)
    new_c = np.where(turning, max(tau - 1, 0), np.where(free, 0, c - 1))
    return new_pos, new_h, new_c


def successor_indices(d: int, tau: int, topology: str = "line") -> tuple[IntArray, IntArray]:
    """Flat successor indices of every state.

    Returns
    -------
    straight_next, turn_next : int arrays, shape (2 * d * max(tau, 1),)
        The state after going straight / turning. For states without a choice (mid-turn,
        a forced turn at an outward end, an inward end with ``tau = 0``) both hold the one
        successor.
    """
    model = SectionModel(d, 1, tau, 1.0, check_topology(topology))
    idx = np.arange(model.num_states)
    pos, h, c = state_parts(idx, tau)
    out = []
    for turn in (False, True):
        p2, h2, c2 = next_position_heading(pos, h, c, np.full(idx.shape, turn), d, tau, topology)
        out.append(flat_state(p2, h2, c2, tau))
    return out[0], out[1]


def transition_matrix(d: int, tau: int, straight: ArrayLike,
                      topology: str = "line") -> FloatArray:
    """Dense one-step transition matrix ``P[s, s']`` of a policy.

    Returns
    -------
    ndarray, float64, shape (n, n) with ``n = 2 * d * max(tau, 1)``
    """
    p = state_straight_probabilities(d, tau, straight)
    straight_next, turn_next = successor_indices(d, tau, topology)
    n = straight_next.size
    idx = np.arange(n)
    matrix = np.zeros((n, n))
    np.add.at(matrix, (idx, straight_next), p)
    np.add.at(matrix, (idx, turn_next), 1.0 - p)
    return matrix
