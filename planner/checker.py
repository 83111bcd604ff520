"""A mechanical model checker: explicit distributions are distributions, and the
generative step samples from them.

`check_model(problem)` verifies, for a sample of (state, action) pairs, that
the explicit successor probabilities are non-negative and sum to one, that the
observation likelihoods P(o | s, a, s') sum to one over the observations the
step can produce, and that the generative step's empirical frequencies of
(s', o, r) match the explicit probabilities (a chi-square-like bound on the
largest deviation). It returns a report; `ModelCheckError` lists what failed.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from planner._numba import make_rng


class ModelCheckError(AssertionError):
    """The model's distributions do not hold together."""


@dataclass
class CheckReport:
    pairs_checked: int = 0
    samples_per_pair: int = 0
    max_sum_error: float = 0.0
    max_frequency_error: float = 0.0
    problems: list[str] = field(default_factory=list)


def check_model(problem, pairs: int = 200, samples: int = 4000, seed: int = 0,  # noqa: ANN001
                tolerance: float = 1e-9) -> CheckReport:
    """Check `pairs` random (state, action) pairs with `samples` draws each."""
    if pairs < 1 or samples < 1:
        raise ValueError("pairs, samples: must be positive")
    generator = np.random.default_rng(seed)
    rng = make_rng(seed)
    report = CheckReport(samples_per_pair=samples)
    for _ in range(pairs):
        state = int(generator.integers(problem.n_states))
        if _is_terminal(problem, state):
            continue
        action = int(generator.integers(problem.n_actions))
        successors, probs, rewards = problem.transitions(state, action)
        report.pairs_checked += 1
        if np.any(probs < -tolerance):
            report.problems.append(f"negative transition probability at s={state} a={action}")
        error = abs(probs.sum() - 1.0)
        report.max_sum_error = max(report.max_sum_error, error)
        if error > 1e-9:
            report.problems.append(f"transitions of s={state} a={action} sum to {probs.sum()}")
        expected_next = dict(zip(successors.tolist(), probs.tolist(), strict=True))
        known = set(expected_next)
        counts: Counter = Counter()
        observations: dict[int, set[int]] = {}
        for _ in range(samples):
            s2, o, r, _ = problem.step(state, action, rng)
            counts[s2] += 1
            observations.setdefault(s2, set()).add(o)
            if s2 not in known:
                report.problems.append(f"step reached s'={s2} from s={state} a={action}, "
                                       "which the explicit transitions exclude")
                break
            if problem.obs_prob(state, action, s2, o) <= 0.0:
                report.problems.append(f"step emitted o={o} with zero likelihood at s={state} "
                                       f"a={action} s'={s2}")
        for s2, p in expected_next.items():
            frequency = counts[s2] / samples
            bound = 5.0 * np.sqrt(max(p * (1.0 - p), 1e-12) / samples) + 1.0 / samples
            deviation = abs(frequency - p)
            report.max_frequency_error = max(report.max_frequency_error, deviation)
            if deviation > bound:
                report.problems.append(f"s={state} a={action} s'={s2}: frequency {frequency:.4f} "
                                       f"vs probability {p:.4f}")
        for s2, seen in observations.items():
            candidates = _candidate_observations(problem, seen)
            total = sum(problem.obs_prob(state, action, s2, o) for o in candidates)
            if abs(total - 1.0) > 1e-9:
                report.problems.append(f"observation likelihoods at s={state} a={action} s'={s2} "
                                       f"sum to {total}")
    if report.problems:
        raise ModelCheckError("; ".join(report.problems[:10]))
    return report


def _is_terminal(problem, state: int) -> bool:  # noqa: ANN001
    from planner.models import model_is_terminal

    return bool(model_is_terminal(problem.ip, state))


def _candidate_observations(problem, seen: set[int]) -> set[int]:  # noqa: ANN001
    """Every observation that could follow: the seen ones and their siblings."""
    from planner.models import KIND_FIELD, KIND_PAPER

    if problem.kind in (KIND_PAPER, KIND_FIELD):
        return {4 * (o // 4) + d for o in seen for d in range(4)}
    return set(range(max(seen) + 3))
