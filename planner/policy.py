"""One policy interface for every planner: `make_policy(...)` with act/update/belief/reset.

The service and the evaluation use nothing else. A policy owns its belief (the
exact filter by default, or a particle filter), the observed part of the
drone's state, and, for POMCP, the search tree it reuses between decisions.

Determinism: decision k draws from an RNG seeded by (seed, k), so replaying
the same act/update sequence with a simulation budget gives the same decisions.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from planner._numba import make_rng
from planner.baselines import HeuristicController, RandomController
from planner.belief import ExactBelief, ParticleBelief
from planner.config import (
    ACTION_NAMES,
    DEFAULT_GUARD,
    FIELD_BASELINES,
    LOOK,
    POINT_BASED_MAX_N,
    TEAM_ALGORITHMS,
    Decision,
    ModelConfig,
    Observation,
    PlannerConfig,
    action_index,
    default_start,
)
from planner.models import DET_FOUND, DET_POSITIVE
from planner.point_based import solve_key
from planner.pomcp import POMCP, SearchSettings
from planner.problem import SearchProblem

# UCB1 constants per leaf value, for r_found = 10 (scaled with it); the belief leaf's was
# the best of 0.3, 1 and 3 at 100 ms on the paper variant, the point-based leaf's 0.5
# against 3 (the leaf-values and offline-policy studies in docs/studies/).
DEFAULT_EXPLORATION = {"belief": 3.0, "belief-tour": 0.3, "mdp": 3.0, "point-based": 0.5,
                       "rollout": 3.0, "rollout-policy": 3.0}
# DEFAULT_GUARD and POINT_BASED_MAX_N live in planner.config, where the command line and
# the schema read them without loading numba.
# How the guard values the vectors' action: "vectors-floor", the larger of its mean return
# and the vectors' value at the root (planner.pomcp.POMCP._search_is_sure).
GUARD_RULE = "vectors-floor"


def default_leaf(model: ModelConfig) -> str:
    """POMCP's leaf value when the planner does not name one: the offline vectors
    (`point-based`) on the paper variant while they solve in seconds, else `belief`."""
    if model.variant == "paper" and model.n <= POINT_BASED_MAX_N:
        return "point-based"
    return "belief"


def search_leaf_and_guard(model: ModelConfig, planner: PlannerConfig) -> tuple[str, float | None]:
    """POMCP's leaf value and root guard for this model, defaults filled in; `ValueError`
    ("guard: ...") for a guard without the vectors it keeps to."""
    leaf = planner.leaf or default_leaf(model)
    guard = planner.guard
    if guard is None and leaf == "point-based":
        guard = DEFAULT_GUARD
    if guard is not None and leaf != "point-based":
        raise ValueError(f"guard: needs the point-based leaf (the paper variant up to "
                         f"n = {POINT_BASED_MAX_N}), and this planner's leaf is {leaf!r}")
    return leaf, guard


def resolved_search(model: ModelConfig, planner: PlannerConfig,
                    with_vectors: bool = True) -> dict[str, Any]:
    """What POMCP searches with for this model once the planner's unset fields take the
    model's defaults: its leaf, guard and UCB1 constant, and (`with_vectors`, for the
    point-based leaf) the key of the solve its vectors come from. A study keys its
    episodes by this, so that a changed default is a different planner."""
    leaf, guard = search_leaf_and_guard(model, planner)
    exploration = planner.exploration
    if exploration is None:
        exploration = DEFAULT_EXPLORATION[leaf] * model.r_found / 10.0
    search: dict[str, Any] = {"leaf": leaf, "guard": guard, "exploration": exploration}
    if guard:
        # The guard compares with the larger of the vectors' action's mean and the vectors'
        # value; episodes flown with a plain comparison of two means are another planner.
        search["guard_rule"] = GUARD_RULE
    if with_vectors and leaf == "point-based":
        search["vectors"] = solve_key(SearchProblem(model))
    return search


class SearchPolicy:
    """A policy on the search model: the shared belief and bookkeeping of all algorithms."""

    algorithm = "base"

    def __init__(self, model: ModelConfig, planner: PlannerConfig,
                 start: Mapping[str, Any] | Observation | None = None) -> None:
        self.model = model
        self.config = planner
        self.problem = SearchProblem(model)
        self.reset(start)

    # --- episode ---------------------------------------------------------------------------

    def default_start(self) -> Observation:
        """paper: the middle level; field: the field's centre at the top level (docs/model.md)."""
        return default_start(self.model)

    def reset(self, start: Mapping[str, Any] | Observation | None = None) -> None:
        """Start a new episode from the drone's start (its level, or its cell in `field`)."""
        observation = Observation.from_dict(start) if start is not None else self.default_start()
        if observation.found or observation.detection is not None:
            raise ValueError("start: the start carries no detection and is not found")
        if self.model.variant == "paper" and observation.z is None:
            observation = Observation(z=self.default_start().z)
        where = self.problem.where_of(observation)
        prior = self.problem.start_belief(where)
        self.start = observation
        self.steps = 0
        self.decisions = 0
        self.done = False
        self.last_detection: bool | None = None
        if self.config.belief == "particle":
            rng = make_rng(self.config.seed, 2**40)
            states, cdf = self.problem.belief_states(prior, where)
            pick = np.searchsorted(cdf, np.linspace(0, cdf[-1], self.config.particles,
                                                    endpoint=False) + cdf[-1] / (2 * self.config.particles))
            self._particles = ParticleBelief(self.problem, states[np.minimum(pick, len(states) - 1)], rng)
        else:
            self._particles = None
        self._exact = ExactBelief(self.problem, where, prior)
        self._reset_algorithm()

    def _reset_algorithm(self) -> None:
        pass

    @property
    def where(self) -> int:
        return self._exact.where

    @property
    def position(self) -> tuple[int | None, int | None, int]:
        """The drone's observed (x, y, z); x, y are None in the paper variant."""
        return self.problem.where_xyz(self.where)

    # --- the interface ---------------------------------------------------------------------

    def act(self) -> Decision:
        if self.done:
            raise RuntimeError("the episode has ended: the target was found")
        decision = self._decide()
        self.decisions += 1
        return decision

    def _decide(self) -> Decision:
        raise NotImplementedError

    def update(self, action: int | str, observation: Mapping[str, Any] | Observation) -> None:
        """Condition on what the drone reported after `action`.

        Raises `ValueError`, changing nothing, for an observation that cannot
        happen under the model after that action.
        """
        a = action_index(action)
        obs = Observation.from_dict(observation)
        if self.done:
            raise ValueError("observation: the episode has ended (target found)")
        encoded = self.problem.encode_observation(a, obs, self.where)
        self.update_encoded(a, encoded)

    def update_encoded(self, action: int, observation: int) -> None:
        """`update` with the kernel's integer observation (used by the fast evaluation)."""
        self._exact.update(action, observation)  # raises, unchanged, if impossible
        if self._particles is not None:
            self._particles.update(action, observation)
        self.steps += 1
        detection = observation % 4
        self.done = detection == DET_FOUND
        self.last_detection = (detection == DET_POSITIVE) if action == LOOK else None
        self._after_update(action, observation)

    def _after_update(self, action: int, observation: int) -> None:
        pass

    def belief(self) -> np.ndarray:
        """The (n, n) ground marginal indexed [y, x] (paper: the drone's offset + h)."""
        if self._particles is not None:
            n = self.problem.n
            m = n * n
            hist = np.zeros(m)
            np.add.at(hist, self._particles.particles % m, self._particles.weights)
            return (hist / hist.sum()).reshape(n, n)
        return self._exact.ground()

    @property
    def memory_bytes(self) -> int:
        return 0


class HeuristicPolicy(SearchPolicy):
    """The article's heuristic (see `planner.baselines`)."""

    algorithm = "heuristic"

    def _reset_algorithm(self) -> None:
        field_size = None if self.model.variant == "paper" else self.model.n
        self._controller = HeuristicController(self.model.n_levels, field_size)

    def _decide(self) -> Decision:
        x, y, z = self.position
        action = self._controller.act(z, (x, y))
        return Decision(action, {"simulations": 0, "elapsed_ms": 0.0, "value": None,
                                 "phase": self._controller.phase})

    def _after_update(self, action: int, observation: int) -> None:
        self._controller.observe(action, self.last_detection)


class RandomPolicy(SearchPolicy):
    """The article's random policy (see `planner.baselines`)."""

    algorithm = "random"

    def _reset_algorithm(self) -> None:
        self._controller = RandomController(self.config.seed)

    def _decide(self) -> Decision:
        return Decision(self._controller.act(self.decisions),
                        {"simulations": 0, "elapsed_ms": 0.0, "value": None})


class POMCPPolicy(SearchPolicy):
    """POMCP with the root belief from the exact (or particle) filter."""

    algorithm = "pomcp"

    def __init__(self, model: ModelConfig, planner: PlannerConfig,
                 start: Mapping[str, Any] | Observation | None = None,
                 settings: SearchSettings | None = None) -> None:
        if settings is None:
            search = resolved_search(model, planner, with_vectors=False)
            settings = SearchSettings(exploration=search["exploration"],
                                      max_depth=planner.max_depth, leaf=search["leaf"],
                                      guard=search["guard"])
        self.settings = settings
        self._search: POMCP | None = None
        # Asked between batches of simulations: True ends the search early (an abort, a
        # shutdown, a decision-time ceiling); the statistics then say `interrupted`.
        self.should_stop: Callable[[], bool] | None = None
        super().__init__(model, planner, start)

    def _reset_algorithm(self) -> None:
        if self._search is None:
            self._search = POMCP(self.problem, self.settings, self.config.max_nodes,
                                 reuse_tree=self.config.reuse_tree)
        self._search.reset()
        self._reused = 0

    def _decide(self) -> Decision:
        assert self._search is not None
        if self._particles is not None:
            states, cdf = self._particles.states()
            root_belief = self.belief().ravel()
        else:
            states, cdf = self._exact.states()
            root_belief = self._exact.probabilities
        rng = make_rng(self.config.seed, self.decisions)
        stats = self._search.search(states, cdf, rng, self.config.simulations,
                                    self.config.time_ms, root_belief, self.where,
                                    should_stop=self.should_stop)
        action = self._search.best_action()
        if self.settings.guard:
            # What the vectors wanted, and whether that overruled the search's own choice.
            stats["vectors_action"] = ACTION_NAMES[self._search.guard_action]
            stats["guard_kept"] = action != self._search.searched_action()
        stats["value"] = stats["action_values"][action]
        stats["nodes_reused"] = self._reused
        stats["action"] = ACTION_NAMES[action]
        return Decision(action, stats)

    def _after_update(self, action: int, observation: int) -> None:
        assert self._search is not None
        self._reused = 0 if self.done else self._search.advance(action, observation)

    @property
    def memory_bytes(self) -> int:
        assert self._search is not None
        return self._search.nbytes


def _alpha_vector_policy(model: ModelConfig, planner: PlannerConfig,
                         start: Mapping[str, Any] | Observation | None = None,
                         vectors: Any = None) -> SearchPolicy:
    from planner.alpha_vectors import AlphaVectorPolicy  # imports this module: lazy

    return AlphaVectorPolicy(model, planner, start, vectors=vectors)


def _field_baseline(model: ModelConfig, planner: PlannerConfig,
                    start: Mapping[str, Any] | Observation | None = None) -> SearchPolicy:
    from planner.field_baselines import FIELD_BASELINE_POLICIES  # imports this module: lazy

    return FIELD_BASELINE_POLICIES[planner.algorithm](model, planner, start)


def _field_search_policy(model: ModelConfig, planner: PlannerConfig,
                         start: Mapping[str, Any] | Observation | None = None) -> SearchPolicy:
    from planner.field_policy import FieldSearchPolicy  # imports this module: lazy

    return FieldSearchPolicy(model, planner, start)


POLICIES = {"pomcp": POMCPPolicy, "heuristic": HeuristicPolicy, "random": RandomPolicy,
            "alpha-vectors": _alpha_vector_policy, "field-search": _field_search_policy,
            **{name: _field_baseline for name in FIELD_BASELINES}}


def make_policy(model: ModelConfig | Mapping[str, Any],
                planner: PlannerConfig | Mapping[str, Any] | str = "pomcp", *,
                start: Mapping[str, Any] | Observation | None = None,
                vectors: Any = None, **planner_fields: Any) -> SearchPolicy:
    """Build a policy: `make_policy(model, "pomcp", time_ms=100, seed=1, start={"z": 4})`.

    `model` and `planner` are configs or the API's JSON objects; keyword fields
    override the planner's. `vectors` are the loaded `AlphaVectors` of `alpha-vectors`
    (the planner reads no files). Raises `ValueError` naming a bad parameter.
    """
    if not isinstance(model, ModelConfig):
        model = ModelConfig.from_dict(model)
    if isinstance(planner, str):
        planner = PlannerConfig(algorithm=planner, **planner_fields)
    elif isinstance(planner, PlannerConfig):
        if planner_fields:
            planner = PlannerConfig.from_dict({**planner.to_dict(), **planner_fields})
    else:
        planner = PlannerConfig.from_dict({**dict(planner), **planner_fields})
    if planner.algorithm in TEAM_ALGORITHMS:
        raise ValueError(f"algorithm: {planner.algorithm} plans a team of drones "
                         "(planner.team_policy.TeamPolicy), not one drone")
    if planner.algorithm == "alpha-vectors":
        return _alpha_vector_policy(model, planner, start, vectors)
    return POLICIES[planner.algorithm](model, planner, start)
