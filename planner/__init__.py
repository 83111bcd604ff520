"""The planner: the search model, beliefs, POMCP and the article's baselines.

Pure computation: jitted kernels over flat arrays, each behind a small class.
Everything outside this package (the service, the evaluation) uses only the
policy interface:

    from planner import make_policy, ModelConfig, PlannerConfig
    policy = make_policy(ModelConfig(variant="paper", n=7),
                         PlannerConfig(algorithm="pomcp", time_ms=100, seed=1),
                         start={"z": 4})
    decision = policy.act()             # Decision(action=5, stats={...})
    policy.update(decision.action, {"z": 3, "detection": None})
    heat = policy.belief()              # (n, n) ground marginal, indexed [y, x]
    policy.reset(start={"z": 4})        # a new episode

`make_policy` also takes the keyword shortcuts `make_policy(model, "pomcp",
time_ms=100, seed=1)`. Importing this package is cheap; numba loads on first use.
"""

from __future__ import annotations

from typing import Any

from planner.config import (
    ACTION_NAMES,
    Decision,
    ModelConfig,
    Observation,
    PlannerConfig,
    action_index,
)

__all__ = [
    "ACTION_NAMES",
    "Decision",
    "ModelConfig",
    "Observation",
    "PlannerConfig",
    "action_index",
    "make_policy",
]


def __getattr__(name: str) -> Any:
    # Lazy so that `import planner` (e.g. by the CLI) does not load numba.
    if name == "make_policy":
        from planner.policy import make_policy

        return make_policy
    raise AttributeError(name)
