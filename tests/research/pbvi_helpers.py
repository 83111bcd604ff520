"""A small point-based value iteration (Pineau et al. 2003) for tests: tiny POMDPs only.

Not a product solver (SARSOP is the article's); it turns a dense model into alpha
vectors whose policy the tests can check against known optima.
"""

from __future__ import annotations

import numpy as np


def expected_reward(transition: np.ndarray, reward: np.ndarray) -> np.ndarray:
    """R[a, s] from R[a, s, s2] and T[a, s, s2]."""
    return np.einsum("ast,ast->as", transition, reward)


def reachable_beliefs(transition: np.ndarray, observation: np.ndarray, starts: list[np.ndarray],
                      count: int, depth: int, seed: int = 0) -> np.ndarray:
    """Beliefs met by random action sequences from `starts` (exact Bayes updates)."""
    rng = np.random.default_rng(seed)
    n_actions = transition.shape[0]
    found = [b / b.sum() for b in starts]
    while len(found) < count:
        b = starts[rng.integers(len(starts))].copy()
        for _ in range(rng.integers(1, depth + 1)):
            a = rng.integers(n_actions)
            predicted = b @ transition[a]
            likelihood = predicted @ observation[a]
            o = rng.choice(likelihood.shape[0], p=likelihood / likelihood.sum())
            b = predicted * observation[a, :, o]
            b /= b.sum()
            found.append(b)
    beliefs = np.unique(np.round(np.array(found[:count]), 12), axis=0)
    return np.ascontiguousarray(beliefs)


def pbvi(transition: np.ndarray, observation: np.ndarray, reward: np.ndarray, discount: float,
         beliefs: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Alpha vectors (k, S) and their actions (k,) after `iterations` point-based backups."""
    n_states = transition.shape[1]
    vectors = np.full((1, n_states), reward.min() / (1.0 - discount))
    actions = np.zeros(1, dtype=np.int64)
    # joint[a, o, s, s2] = T[a, s, s2] O[a, s2, o]
    joint = transition[:, None, :, :] * observation.transpose(0, 2, 1)[:, :, None, :]
    n_a, n_o = joint.shape[:2]
    for _ in range(iterations):
        # projected[a, o, k, s] = gamma * sum_s2 T[a, s, s2] O[a, s2, o] alpha_k[s2]
        projected = np.ascontiguousarray(
            discount * np.matmul(joint, vectors.T).transpose(0, 1, 3, 2))
        values = (projected.reshape(-1, n_states) @ beliefs.T).reshape(
            n_a, n_o, vectors.shape[0], beliefs.shape[0])                 # (a, o, k, b)
        best = values.argmax(axis=2)                                     # (a, o, b)
        a_index = np.arange(transition.shape[0])[:, None, None]
        o_index = np.arange(observation.shape[2])[None, :, None]
        chosen = projected[a_index, o_index, best]                       # (a, o, b, s)
        candidates = reward[:, None, :] + chosen.sum(axis=1)             # (a, b, s)
        q = np.einsum("abs,bs->ab", candidates, beliefs)
        best_action = q.argmax(axis=0)                                   # (b,)
        new = candidates[best_action, np.arange(beliefs.shape[0])]
        _, unique = np.unique(np.round(new, 10), axis=0, return_index=True)
        vectors = new[unique]
        actions = best_action[unique].astype(np.int64)
    return vectors, actions
