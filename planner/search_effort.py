"""What a field search has achieved so far, in the two figures a search manager reads.

- `p_success`: the probability of success so far (cumulative POS), the chance that the
  search flown so far would have detected the target, whatever it observed. It is one
  minus the mass of a *miss-only* filter: the prior, carried through the target's motion,
  multiplied at every look by one minus the look's probability of detection, and zeroed
  under every pass at level 1 (a pass there finds a target in the cell).
- `p_in_searched_area`: the probability that the target is inside the area searched so
  far (the POA of the covered cells): the prior, carried through the target's motion
  alone, summed over every cell a look or a level-1 pass has covered.

The detector of the model reports false alarms as well as misses: at level z it is right
with probability a(z) = (1 + obs_accuracy^(z-1)) / 2 (`docs/model.md`). Its probability of
detection here is that of the miss-only detector with the same effect on a negative look:
a negative look multiplies the in-view cells' odds by (1 - a) / a against the others', as a
detector without false alarms and with POD = (2a - 1) / a would. So a level-1 look has POD
1, and a look at a level where a = 0.5 (no information) has POD 0.

Order within a step, as the exact filter's (`planner.belief`): the drone's coverage is
applied to where the target is, then the target walks, and a drone at level 1 covers its
cell again (a target that walks under it is found).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from planner._numba import jit
from planner.belief import _predict_target_motion
from planner.config import LOOK, ModelConfig
from planner.world import detector_accuracy


def look_detection_probability(obs_accuracy: float, z: int) -> float:
    """POD of a look at level z: that of the miss-only detector a negative look equals."""
    a = detector_accuracy(obs_accuracy, z)
    return (2.0 * a - 1.0) / a


@jit
def _cover(n: int, x: int, y: int, half: int, pod: float, miss_mass: np.ndarray,
           covered: np.ndarray) -> None:
    """Cells within `half` of (x, y): the miss-only mass times (1 - pod), marked covered."""
    for cy in range(max(0, y - half), min(n, y + half + 1)):
        for cx in range(max(0, x - half), min(n, x + half + 1)):
            miss_mass[cy * n + cx] *= 1.0 - pod
            covered[cy * n + cx] = 1


@jit
def _covered_mass(predicted_prior: np.ndarray, covered: np.ndarray) -> float:
    total = 0.0
    for c in range(predicted_prior.shape[0]):
        if covered[c]:
            total += predicted_prior[c]
    return total


class SearchEffort:
    """The probability of success and of the searched area's containment, step by step.

    Built from a field model (its prior, motion and detector) and fed the drone's cell
    after every step with whether the step was a look: `record(x, y, z, looked)`. The first
    record is the start (no time passes). Bad input raises `ValueError` and changes nothing.
    """

    def __init__(self, model: ModelConfig) -> None:
        if model.variant != "field":
            raise ValueError("variant: search effort is defined for the field variant only")
        n = model.n
        if model.prior is None:
            prior = np.full(n * n, 1.0 / (n * n))
        else:
            prior = np.asarray(model.prior, dtype=np.float64)
            prior = prior / prior.sum()
        self.n = n
        self.levels = model.n_levels
        self.obs_accuracy = float(model.obs_accuracy)
        self.p_target_move = float(model.p_target_move)
        self.miss_mass = prior.copy()
        self.predicted_prior = prior.copy()
        self.covered = np.zeros(n * n, dtype=np.uint8)
        self.steps = 0
        self._scratch = np.empty(n * n)

    def record(self, x: int, y: int, z: int, looked: bool) -> None:
        """The drone is at (x, y, z) after a step (a look if `looked`), or at its start."""
        for name, value, high in (("x", x, self.n - 1), ("y", y, self.n - 1),
                                  ("z", z, self.levels)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or not (
                    (1 if name == "z" else 0) <= value <= high):
                raise ValueError(f"{name}: {value!r} is not a cell of this field")
        if looked:
            _cover(self.n, int(x), int(y), int(z) - 1,
                   look_detection_probability(self.obs_accuracy, int(z)),
                   self.miss_mass, self.covered)
        elif z == 1:
            _cover(self.n, int(x), int(y), 0, 1.0, self.miss_mass, self.covered)
        if self.p_target_move > 0.0 and self.steps > 0:
            # The start is not a step: the target has not walked yet.
            _predict_target_motion(self.n, self.p_target_move, self.miss_mass, self._scratch)
            _predict_target_motion(self.n, self.p_target_move, self.predicted_prior,
                                   self._scratch)
            if z == 1:
                # A target that walks under a drone at level 1 is found too.
                _cover(self.n, int(x), int(y), 0, 1.0, self.miss_mass, self.covered)
        self.steps += 1

    @property
    def p_success(self) -> float:
        """Cumulative probability of success: 1 - the miss-only mass."""
        return float(min(1.0, max(0.0, 1.0 - self.miss_mass.sum())))

    @property
    def p_in_searched_area(self) -> float:
        """The motion-predicted prior's mass over every cell covered so far."""
        return float(min(1.0, _covered_mass(self.predicted_prior, self.covered)))

    def summary(self) -> dict[str, float]:
        """Both figures, for a step's stats."""
        return {"p_success": self.p_success, "p_in_searched_area": self.p_in_searched_area}


class TeamSearchEffort(SearchEffort):
    """A team's search effort: every drone's reports folded in in the order they arrive.

    The one count of it: the service's step stats and the search summary both call
    `report`. The target's motion between two reports is a drone step's share of a round's,
    `p_target_move / k` for k drones, so that k reports (one round) move it as one step of a
    single drone does. A report's cell is the one it gives, or the drone's start at seq 0;
    it was a look if the drone's previous decision was `look`; a find that names no cell
    adds nothing (the search is over).
    """

    def __init__(self, model: ModelConfig, starts: Sequence[Sequence[int]]) -> None:
        if not starts:
            raise ValueError("team.starts: a team has at least one drone")
        super().__init__(replace(model, p_target_move=model.p_target_move / len(starts)))
        self.starts = [tuple(int(v) for v in start) for start in starts]
        self.reports = 0
        self._last_action: dict[int, int | None] = {}

    @property
    def drones(self) -> int:
        return len(self.starts)

    def report(self, drone: int, seq: int, observation: Mapping[str, Any],
               action: int | None) -> None:
        """Drone `drone`'s report at `seq` (its observation as logged), with the action
        decided after it (None: no more steps). Bad input raises `ValueError`, nothing
        changes."""
        if isinstance(drone, bool) or not 0 <= drone < self.drones:
            raise ValueError(f"drone: {drone!r} is not a drone of this team (0 to "
                             f"{self.drones - 1})")
        if (seq == 0) != (drone not in self._last_action):
            raise ValueError(f"seq: drone {drone} reports seq {seq} "
                             + ("before its start" if seq else "after its start"))
        cell = tuple(observation.get(k) for k in ("x", "y", "z"))
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in cell):
            found = bool(observation.get("found"))
            cell = self.starts[drone] if seq == 0 and not found else None  # type: ignore[assignment]
        if cell is not None:
            self.record(*cell, seq > 0 and self._last_action[drone] == LOOK)
        self._last_action[drone] = action
        self.reports += 1
