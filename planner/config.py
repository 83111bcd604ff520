"""Configuration of the search model and of the planners, checked on construction.

Everything a mission or a simulation can set lives here, in plain frozen
dataclasses with a `from_dict` that takes the JSON shapes of the API contract
(`docs/api.md`). Invalid values raise `ValueError` naming the parameter,
before anything reaches a jitted kernel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

ACTION_NAMES: tuple[str, ...] = ("north", "south", "east", "west", "up", "down", "look")
NORTH, SOUTH, EAST, WEST, UP, DOWN, LOOK = range(7)
N_ACTIONS = 7

VARIANTS = ("paper", "field")
# The article's experiment (Gupta, Bessonov and Li, IROS 2017; docs/model.md): its grid of
# settings, each of p_move and obs_accuracy over these values, and its published figures.
ARTICLE_GRID = (0.76, 0.82, 0.88, 0.94, 1.0)
# Mean discounted return and mean steps over its 25 settings (its Table III).
ARTICLE_AVERAGES = {"POMDP (SARSOP)": (3.41, 25.202), "heuristic": (1.317, 85.26),
                    "random": (-2.112, 142.05)}
# SARSOP's share of looks: at p_move = 0.88 against obs_accuracy, and at obs_accuracy = 0.88
# against p_move, both over ARTICLE_GRID (its Tables I and II).
ARTICLE_LOOKS_VS_OBS_ACCURACY = (0.00, 0.03, 0.10, 0.18, 0.21)
ARTICLE_LOOKS_VS_P_MOVE = (0.11, 0.11, 0.10, 0.09, 0.07)

# Baselines of the field variant (planner.field_baselines): they fly no other.
FIELD_BASELINES = ("lawnmower", "lawnmower-look", "prior-greedy", "pos-greedy")
# Planners of the field variant only (planner.field_search).
FIELD_PLANNERS = ("field-search",)
ALGORITHMS = ("pomcp", "heuristic", "random", "alpha-vectors", *FIELD_PLANNERS,
              *FIELD_BASELINES)
# Algorithms that fly the field variant only (a paper model refuses them).
FIELD_ONLY_ALGORITHMS = (*FIELD_PLANNERS, *FIELD_BASELINES)
# What a mission flies when it names no algorithm: on the field, the planner that wins the
# field benchmark (docs/field-results.md), where POMCP gets too few simulations to search.
DEFAULT_ALGORITHMS = {"paper": "pomcp", "field": "field-search"}
# A team search (planner.team, planner.team_search): k drones over one belief. Its planners
# fly the field variant only, and are not single-drone policies (not in ALGORITHMS).
MAX_DRONES = 4
TEAM_ALGORITHMS = ("team-search", "sector-lawnmower")
# What a planner config may name: a single-drone policy's algorithm, or a team's
# (planner.team_policy.TeamPolicy flies those; make_policy refuses them).
PLANNER_ALGORITHMS = (*ALGORITHMS, *TEAM_ALGORITHMS)
# How a drone planned after others takes their intentions (planner.team_search).
TEAM_COORDINATIONS = ("arrival", "arrival-commit", "arrival-sweep", "macro", "next", "sector",
                      "voronoi", "none")
LEAF_VALUES = ("belief", "belief-tour", "mdp", "point-based", "rollout", "rollout-policy")
BELIEFS = ("exact", "particle")

# POMCP's defaults that also reach the command line's help and the API's schema; they are
# here, not in planner.policy, so that reading them does not load numba.
# The point-based leaf solves its vectors when the planner is made: seconds up to here.
POINT_BASED_MAX_N = 9
# With the point-based leaf the root keeps the vectors' action unless the search's returns
# beat it by this many standard errors: the search alone, deciding by noisy means, earns
# less than the vectors it searches over, and at 2 the best of six other means still beat
# the vectors' too often (10 ms, 2,500 paired episodes: 4 earned +0.090 ± 0.066 more than
# 2; the guard's-width study in docs/studies/).
DEFAULT_GUARD = 4.0

MAX_N = 101


def action_index(action: int | str) -> int:
    """Return the action's index 0..6 from an index or a name; `ValueError` otherwise."""
    if isinstance(action, str):
        try:
            return ACTION_NAMES.index(action)
        except ValueError:
            raise ValueError(f"action: unknown action {action!r}, expected one of {ACTION_NAMES}") from None
    if isinstance(action, bool) or not isinstance(action, int) or not 0 <= action < N_ACTIONS:
        raise ValueError(f"action: {action!r} is not an action index in 0..6")
    return int(action)


def _check_real(name: str, value: Any, low: float, high: float, *, low_open: bool = False,
                high_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name}: {value!r} is not a finite number")
    too_low = value <= low if low_open else value < low
    too_high = value >= high if high_open else value > high
    if too_low or too_high:
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise ValueError(f"{name}: {value!r} is outside {lo}{low}, {high}{hi}")
    return float(value)


def _check_int(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name}: {value!r} is not an integer")
    if not low <= value <= high:
        raise ValueError(f"{name}: {value!r} is outside [{low}, {high}]")
    return int(value)


def _from_mapping(cls: type, data: Mapping[str, Any], where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown parameter")
    return cls(**dict(data))


@dataclass(frozen=True)
class ModelConfig:
    """The search model of `docs/model.md`, either variant.

    `paper`: relative state (dx, dy, z), n odd, n levels. `field`: drone cell and
    target cell on an n x n field with `levels` flight levels, an optional prior
    over the target (n*n weights, row-major with y major: index y * n + x) and an
    optional target motion `p_target_move`.
    """

    variant: str = "paper"
    n: int = 7
    p_move: float = 0.88
    obs_accuracy: float = 0.88
    r_found: float = 10.0
    r_out: float = -1.0
    discount: float = 0.95
    max_steps: int = 1000
    levels: int | None = None
    prior: tuple[float, ...] | None = None
    p_target_move: float = 0.0

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: {self.variant!r} is not one of {VARIANTS}")
        _check_int("n", self.n, 3, MAX_N)
        if self.variant == "paper" and self.n % 2 == 0:
            raise ValueError(f"n: the paper variant needs an odd n (offsets -h..h), got {self.n}")
        _check_real("p_move", self.p_move, 0.0, 1.0, low_open=True)
        _check_real("obs_accuracy", self.obs_accuracy, 0.5, 1.0)
        _check_real("r_found", self.r_found, 0.0, 1e6, low_open=True)
        _check_real("r_out", self.r_out, -1e6, 0.0)
        _check_real("discount", self.discount, 0.0, 1.0, low_open=True)
        _check_int("max_steps", self.max_steps, 1, 10_000_000)
        if self.variant == "paper":
            if self.levels not in (None, self.n):
                raise ValueError("levels: the paper variant has exactly n levels")
            if self.prior is not None:
                raise ValueError("prior: only the field variant takes a target prior")
            if self.p_target_move != 0.0:
                raise ValueError("p_target_move: only the field variant has target motion")
        else:
            if self.levels is not None:
                _check_int("levels", self.levels, 1, self.n)
            _check_real("p_target_move", self.p_target_move, 0.0, 1.0)
            if self.prior is not None:
                prior = tuple(self.prior)
                if len(prior) != self.n * self.n:
                    raise ValueError(f"prior: expected {self.n * self.n} weights (n*n), got {len(prior)}")
                for i, w in enumerate(prior):
                    _check_real(f"prior[{i}]", w, 0.0, 1e300)
                if sum(prior) <= 0.0:
                    raise ValueError("prior: the weights sum to zero")
                object.__setattr__(self, "prior", tuple(float(w) for w in prior))

    @property
    def n_levels(self) -> int:
        """Number of flight levels: z runs over 1..n_levels."""
        return self.n if self.levels is None else self.levels

    @property
    def half(self) -> int:
        """h = (n - 1) // 2, the offset bound of the paper variant."""
        return (self.n - 1) // 2

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        if data["prior"] is not None:
            data["prior"] = list(data["prior"])
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Build from the API's `model` object; `ValueError` names a bad field."""
        data = dict(data)
        if "prior" in data and data["prior"] is not None:
            if not isinstance(data["prior"], Sequence) or isinstance(data["prior"], str):
                raise ValueError("prior: expected a list of n*n weights")
            data["prior"] = tuple(data["prior"])
        return _from_mapping(cls, data, "model")


@dataclass(frozen=True)
class PlannerConfig:
    """How decisions are made.

    A budget is `time_ms` per decision, `simulations` per decision, or both
    (whichever ends first); with `simulations` alone a decision is the same every
    time for a seed. The POMCP knobs are documented in `planner.pomcp`.
    """

    algorithm: str = "pomcp"
    time_ms: float | None = 100.0
    simulations: int | None = None
    seed: int = 1
    exploration: float | None = None  # UCB1 constant; None: the model's default
    max_nodes: int = 100_000
    max_depth: int = 60
    leaf: str | None = None  # None: the model's default (`planner.policy.default_leaf`)
    guard: float | None = None  # None: the leaf's default (`DEFAULT_GUARD`)
    reuse_tree: bool = True
    belief: str = "exact"
    particles: int = 4000
    policy_file: str | None = None  # alpha-vectors: a SARSOP .policy file (planner.alpha_vectors)

    def __post_init__(self) -> None:
        if self.algorithm not in PLANNER_ALGORITHMS:
            raise ValueError(f"algorithm: {self.algorithm!r} is not one of {PLANNER_ALGORITHMS}")
        if self.time_ms is not None:
            _check_real("time_ms", self.time_ms, 0.0, 3_600_000.0, low_open=True)
        if self.simulations is not None:
            _check_int("simulations", self.simulations, 1, 1_000_000_000)
        if self.algorithm == "pomcp" and self.time_ms is None and self.simulations is None:
            raise ValueError("time_ms: pomcp needs a budget: time_ms, simulations, or both")
        _check_int("seed", self.seed, 0, 2**63 - 1)
        if self.exploration is not None:
            _check_real("exploration", self.exploration, 0.0, 1e6)
        _check_int("max_nodes", self.max_nodes, 16, 50_000_000)
        _check_int("max_depth", self.max_depth, 1, 10_000)
        if self.leaf is not None and self.leaf not in LEAF_VALUES:
            raise ValueError(f"leaf: {self.leaf!r} is not one of {LEAF_VALUES}")
        if self.guard is not None:
            _check_real("guard", self.guard, 0.0, 1e6)
            if self.leaf is not None and self.leaf != "point-based":
                raise ValueError("guard: needs leaf 'point-based' (the action of its vectors)")
        if not isinstance(self.reuse_tree, bool):
            raise ValueError("reuse_tree: expected true or false")
        if self.belief not in BELIEFS:
            raise ValueError(f"belief: {self.belief!r} is not one of {BELIEFS}")
        _check_int("particles", self.particles, 10, 10_000_000)
        if self.algorithm == "alpha-vectors":
            if not isinstance(self.policy_file, str) or not self.policy_file.strip():
                raise ValueError("policy_file: alpha-vectors needs the path of a SARSOP .policy file")
        elif self.policy_file is not None:
            raise ValueError(f"policy_file: only alpha-vectors takes a policy file, not {self.algorithm}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PlannerConfig:
        return _from_mapping(cls, data, "planner")


@dataclass(frozen=True)
class Observation:
    """What the drone reports after a step (and at the start, seq 0).

    `paper`: `z` (the level it is at) and `detection` (True/False after a look,
    None otherwise). `field`: the whole cell `x, y, z` and `detection`.
    `found=True` reports the target reached (the other fields may then be absent).
    """

    z: int | None = None
    x: int | None = None
    y: int | None = None
    detection: bool | None = None
    found: bool = False

    def __post_init__(self) -> None:
        for name in ("x", "y", "z"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise ValueError(f"observation.{name}: {value!r} is not an integer")
        if self.detection is not None and not isinstance(self.detection, bool):
            raise ValueError(f"observation.detection: {self.detection!r} is not true, false or null")
        if not isinstance(self.found, bool):
            raise ValueError(f"observation.found: {self.found!r} is not true or false")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | Observation | None) -> Observation:
        if data is None:
            return cls()
        if isinstance(data, Observation):
            return data
        data = {k: v for k, v in dict(data).items() if v is not None or k == "detection"}
        if data.get("found") is None:
            data.pop("found", None)
        return _from_mapping(cls, data, "observation")

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None or k == "detection"}


def steps_in_budget(battery_minutes: float, step_seconds: float) -> int:
    """The steps a battery of `battery_minutes` flies at `step_seconds` a step (at least 0):
    a mission's flight budget, its `max_steps`."""
    _check_real("battery_minutes", battery_minutes, 0.0, 1e4, low_open=True)
    _check_real("step_seconds", step_seconds, 0.0, 1e4, low_open=True)
    # A hair of slack so that 25 min at 5 s is 300 steps, not 299 by rounding.
    return int(60.0 * battery_minutes / step_seconds + 1e-9)


def default_start(model: ModelConfig) -> Observation:
    """Where a search starts when neither the mission nor the drone says: paper, the middle
    level; field, the field's centre at the top level (docs/model.md)."""
    if model.variant == "paper":
        return Observation(z=(model.n + 1) // 2)
    return Observation(x=model.n // 2, y=model.n // 2, z=model.n_levels)


@dataclass(frozen=True)
class Decision:
    """One decision: the action's index (see `ACTION_NAMES`) and how it was reached.

    `stats` always has `simulations`, `elapsed_ms`, `value`; POMCP adds
    `tree_size`, `nodes_reused`, `tree_full`, `action_values` and `visit_counts`
    (seven entries each, None for an action never tried) and `max_depth`.
    """

    action: int
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def action_name(self) -> str:
        return ACTION_NAMES[self.action]
