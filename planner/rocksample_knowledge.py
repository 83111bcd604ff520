"""RockSample's history-aware rollout policy (Silver and Veness's "preferred actions").

A uniformly random rollout in RockSample samples rocks it knows nothing about and
wanders; POMCP then needs far more simulations than Silver and Veness's preferred
rollouts to see what a check is worth. Their simulator keeps, in each particle,
counts of the good and bad check results along the history. Here the same knowledge
is a probability per rock: the rocks are independent a priori and a check tells about
one rock only, so the belief factorises and `P(rock i is good)` after the history is a
sufficient statistic. A simulation starts from the root belief's marginals, and every
step it takes (in the tree and in the rollout) updates them by Bayes' rule from the
observation it generated, so the rollout policy depends on the history only, never on
the sampled state's hidden rock values.

`knowledge` is a (2, k) float array: row 0 the probabilities, row 1 how many times the
simulation has checked each rock (the cap stops endless checks of a far rock whose
results say almost nothing).
"""

from __future__ import annotations

import numpy as np

from planner._numba import jit, rng_in_mask
from planner.models import (
    rocksample_check_accuracy,
    rocksample_exit_state,
    rocksample_rock_at,
)

SAMPLE_ACTION = 4
FIRST_CHECK = 5
OBS_BAD = 1
OBS_GOOD = 2

# Chosen, not from the paper (which counts good minus bad results): a rock is worth
# sampling above SAMPLE_ABOVE, worth travelling to above INTERESTING_ABOVE (slack for
# a particle belief's noise around the prior 1/2), and worth checking while its
# probability is inside CHECK_BAND and it was checked fewer than MAX_CHECKS times.
SAMPLE_ABOVE = 0.6
INTERESTING_ABOVE = 0.4
CHECK_LOW = 0.1
CHECK_HIGH = 0.9
MAX_CHECKS = 3


@jit
def rocksample_marginals(ip: np.ndarray, states: np.ndarray, cdf: np.ndarray,
                         knowledge: np.ndarray) -> None:
    """Fill `knowledge` from a belief given as states and their cdf: row 0 the chance
    each rock is good (0 for a collected rock: sampling clears its bit), row 1 zeros."""
    n = ip[1]
    k = ip[2]
    exit_state = rocksample_exit_state(ip)
    for i in range(k):
        knowledge[0, i] = 0.0
        knowledge[1, i] = 0.0
    total = 0.0
    previous = 0.0
    for j in range(states.shape[0]):
        weight = cdf[j] - previous
        previous = cdf[j]
        s = states[j]
        if s == exit_state:
            continue
        total += weight
        rocks = s // (n * n)
        for i in range(k):
            if (rocks >> i) & 1:
                knowledge[0, i] += weight
    if total > 0.0:
        for i in range(k):
            knowledge[0, i] /= total


@jit
def rocksample_observe(ip: np.ndarray, fp: np.ndarray, s: int, a: int, o: int,
                       knowledge: np.ndarray) -> None:
    """Update `knowledge` after action `a` from state `s` (whose rover cell is known)
    gave observation `o`."""
    if s == rocksample_exit_state(ip):
        return
    n = ip[1]
    x = s % n
    y = (s // n) % n
    if a == SAMPLE_ACTION:
        rock = rocksample_rock_at(ip, x, y)
        if rock >= 0:
            knowledge[0, rock] = 0.0  # collected: nothing left to gain there
        return
    if a < FIRST_CHECK or (o != OBS_GOOD and o != OBS_BAD):
        return
    rock = a - FIRST_CHECK
    accuracy = rocksample_check_accuracy(ip, fp, x, y, rock)
    p = knowledge[0, rock]
    if o == OBS_GOOD:
        good, bad = p * accuracy, (1.0 - p) * (1.0 - accuracy)
    else:
        good, bad = p * (1.0 - accuracy), (1.0 - p) * accuracy
    if good + bad > 0.0:
        knowledge[0, rock] = good / (good + bad)
    knowledge[1, rock] += 1.0


@jit
def rocksample_preferred_action(ip: np.ndarray, s: int, knowledge: np.ndarray,
                                n_actions: int, rng: np.ndarray) -> int:
    """A preferred action, uniformly among them: sample a rock believed good where the
    rover stands; else, if no rock left is worth it, exit east; else move toward a rock
    worth it (never off the north, south or west edge) or check an unresolved rock."""
    if s == rocksample_exit_state(ip):
        return 2
    n = ip[1]
    k = ip[2]
    x = s % n
    y = (s // n) % n
    here = rocksample_rock_at(ip, x, y)
    if here >= 0 and knowledge[0, here] > SAMPLE_ABOVE:
        return SAMPLE_ACTION
    north = south = east = west = False
    any_interesting = False
    for i in range(k):
        if knowledge[0, i] > INTERESTING_ABOVE:
            any_interesting = True
            rx = ip[5 + i]
            ry = ip[5 + k + i]
            north |= ry > y
            south |= ry < y
            east |= rx > x
            west |= rx < x
    if not any_interesting:
        return 2
    mask = 0
    if north and y + 1 < n:
        mask |= 1 << 0
    if south and y > 0:
        mask |= 1 << 1
    if east:
        mask |= 1 << 2
    if west and x > 0:
        mask |= 1 << 3
    for i in range(k):
        p = knowledge[0, i]
        if CHECK_LOW < p < CHECK_HIGH and knowledge[1, i] < MAX_CHECKS:
            mask |= 1 << (FIRST_CHECK + i)
    if mask == 0:
        return 2
    return rng_in_mask(rng, mask, n_actions)
