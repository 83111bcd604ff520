"""The team world, its one belief, its rule, and the team planners (`planner.team*`)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.belief import search_belief_update
from planner.config import DOWN, EAST, LOOK, NORTH, TEAM_COORDINATIONS, UP, WEST, ModelConfig
from planner.models import DET_FOUND, DET_NEGATIVE, DET_NONE, DET_POSITIVE
from planner.problem import SearchProblem
from planner.team import (
    TeamBelief,
    TeamObservation,
    TeamWorld,
    cell_of,
    check_cells,
    check_drones,
    check_round,
    intended_cell,
    team_belief_update,
    where_of,
)
from planner.team_baselines import SectorLawnmower
from planner.team_search import (
    BALANCE_ROUNDS,
    TeamSearch,
    TeamSearchSettings,
    balance_offsets,
    condition_look_miss,
    condition_pass_miss,
    greedy_tour,
    restrict_to_nearest,
    strips,
    weigh_by_nearest,
)


def field(n: int = 7, levels: int = 3, **extra) -> ModelConfig:
    return ModelConfig.from_dict({"variant": "field", "n": n, "levels": levels, "p_move": 0.9,
                                  "obs_accuracy": 0.85, "max_steps": 200, **extra})


# --- the one belief, against a slow reference -------------------------------------------------

def reference_update(n: int, obs_accuracy: float, p: float, belief: np.ndarray,
                     before: list[tuple[int, int, int]], after: list[tuple[int, int, int]],
                     looked: list[bool], seen: list[bool]) -> np.ndarray:
    """Bayes by enumeration: P(target at t | every drone's observation), one motion step."""
    post = {}
    for ty in range(n):
        for tx in range(n):
            w = belief[ty * n + tx]
            for (x, y, z), (x2, y2, z2), look, s in zip(before, after, looked, seen, strict=True):
                if look:
                    a = (1 + obs_accuracy ** (z - 1)) / 2
                    inside = abs(x - tx) <= z - 1 and abs(y - ty) <= z - 1
                    w *= a if inside == s else 1 - a
                if z2 == 1 and (x2, y2) == (tx, ty):
                    w = 0.0
            post[(tx, ty)] = w
    moved = {c: 0.0 for c in post}
    for (tx, ty), w in post.items():
        near = [(tx + dx, ty + dy) for dx, dy in ((0, 1), (0, -1), (1, 0), (-1, 0))
                if 0 <= tx + dx < n and 0 <= ty + dy < n]
        moved[(tx, ty)] += (1 - p) * w
        for c in near:
            moved[c] += p * w / len(near)
    for x2, y2, z2 in after:
        if z2 == 1:
            moved[(x2, y2)] = 0.0
    out = np.array([moved[(t % n, t // n)] for t in range(n * n)])
    return out / out.sum()


@pytest.mark.parametrize("p_target_move", [0.0, 0.2])
@pytest.mark.parametrize("seed", range(6))
def test_team_update_matches_the_slow_reference(seed: int, p_target_move: float) -> None:
    rng = np.random.default_rng(seed)
    n, levels, k = 6, 3, int(rng.integers(1, 5))
    belief = rng.random(n * n) ** 3
    belief /= belief.sum()
    cells = [tuple(c) for c in rng.permutation([(x, y, z) for x in range(n) for y in range(n)
                                                for z in range(1, levels + 1)])[:k]]
    before = [(int(x), int(y), int(z)) for x, y, z in cells]
    after = [(int(x), int(y), int(z)) for x, y, z in rng.permutation(
        [(x, y, z) for x in range(n) for y in range(n) for z in range(1, levels + 1)])[:k]]
    looked = [bool(v) for v in rng.random(k) < 0.5]
    after = [b if look else a for b, a, look in zip(before, after, looked, strict=True)]
    # A look at level 1 that sees the target has found it: not a round to update on.
    seen = [bool(v) and c[2] > 1 for v, c in zip(rng.random(k) < 0.5, before, strict=True)]
    detections = np.array([(DET_POSITIVE if s else DET_NEGATIVE) if look else DET_NONE
                           for look, s in zip(looked, seen, strict=True)], dtype=np.int64)
    m = n * n
    ground = np.array([where_of(n, c) if c[2] == 1 else m for c in after], dtype=np.int64)
    out, scratch = np.empty(m), np.empty(m)
    total = team_belief_update(n, 0.85, p_target_move, belief, ground, np.array(looked),
                               detections, np.array([where_of(n, c) for c in before]), out,
                               scratch)
    assert total > 0.0
    expected = reference_update(n, 0.85, p_target_move, belief, before, after, looked, seen)
    np.testing.assert_allclose(out, expected, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("action", [LOOK, DOWN, EAST])
def test_a_team_of_one_updates_as_the_single_drone_filter(action: int) -> None:
    model = field(p_target_move=0.1)
    problem = SearchProblem(model)
    n = model.n
    belief = np.random.default_rng(3).random(n * n)
    belief /= belief.sum()
    here = (3, 2, 2)
    there = intended_cell(n, model.n_levels, here, action)
    detection = DET_NEGATIVE if action == LOOK else DET_NONE
    single = np.empty(n * n)
    search_belief_update(problem.ip, problem.fp, belief, where_of(n, here), action,
                         4 * where_of(n, there) + detection, single, np.empty(n * n))
    team = TeamBelief(model, [here])
    team.probabilities = belief.copy()
    team.update([where_of(n, here)], [action],
                TeamObservation((where_of(n, there),), (detection,), False, -1, ()))
    np.testing.assert_allclose(team.probabilities, single, rtol=1e-12)


def test_the_belief_refuses_a_detection_that_does_not_fit_and_keeps_itself() -> None:
    model = field()
    team = TeamBelief(model, [(1, 1, 2), (4, 4, 2)])
    kept = team.probabilities.copy()
    wheres = (where_of(7, (1, 1, 2)), where_of(7, (4, 4, 2)))
    with pytest.raises(ValueError, match=r"detections\[1\]"):
        team.update(list(wheres), [LOOK, NORTH],
                    TeamObservation(wheres, (DET_NEGATIVE, DET_POSITIVE), False, -1, ()))
    np.testing.assert_array_equal(team.probabilities, kept)


# --- the world ----------------------------------------------------------------------------------

def test_a_team_of_one_replays_the_field_models_episode() -> None:
    """The world draws as `search_step` does: one drone flies the single-drone world."""
    from planner._numba import make_rng
    from planner.models import model_step
    from research.episodes import start_state

    model = field(p_target_move=0.3)
    problem = SearchProblem(model)
    start = {"x": 3, "y": 3, "z": 3}
    rng = make_rng(5, 17)
    state = start_state(problem, rng, start)
    world = TeamWorld(model, [(3, 3, 3)], seed=5, stream=17)
    assert world.target == ((state % 49) % 7, (state % 49) // 7)
    actions = np.random.default_rng(1).integers(0, 7, size=60)
    for a in actions:
        state, o, _, done = model_step(problem.ip, problem.fp, state, int(a), rng)
        seen = world.step([int(a)])
        assert seen.wheres[0] == o // 4 and seen.detections[0] == o % 4
        assert world.target == ((state % 49) % 7, (state % 49) // 7)
        if done:
            assert seen.found and seen.found_by == 0
            break


def test_found_by_any_drone_at_level_one_on_the_target() -> None:
    model = field(p_move=1.0, obs_accuracy=1.0)
    world = TeamWorld(model, [(0, 0, 3), (5, 5, 2), (2, 2, 1)], target=(5, 5))
    first = world.step([LOOK, LOOK, LOOK])
    assert not first.found and first.detections[1] == DET_POSITIVE  # in view at z=2
    seen = world.step([LOOK, DOWN, LOOK])
    assert seen.found and seen.found_by == 1 and world.done
    assert seen.detections[1] == DET_FOUND
    with pytest.raises(RuntimeError):
        world.step([LOOK, LOOK, LOOK])


def test_a_target_that_walks_under_a_hovering_drone_is_found() -> None:
    model = field(p_target_move=1.0)
    # Both of the corner's neighbours are held at level 1: the target's one step finds it.
    world = TeamWorld(model, [(0, 1, 1), (1, 0, 1)], target=(0, 0))
    seen = world.step([LOOK, LOOK])
    assert seen.found and world.target in ((0, 1), (1, 0))
    assert seen.found_by == [(0, 1), (1, 0)].index(world.target)


# --- the rule, tested by breaking it -----------------------------------------------------------

@pytest.mark.parametrize(("cells", "actions", "drone"), [
    ([(2, 2, 1), (4, 2, 1)], [EAST, WEST], 1),     # both aim at (3, 2, 1)
    ([(2, 2, 1), (3, 2, 1)], [EAST, LOOK], 0),     # into a held cell
    ([(2, 2, 1), (3, 2, 1)], [EAST, WEST], 0),     # a swap
    ([(2, 2, 2), (2, 2, 1)], [LOOK, UP], 1),       # climbing into the drone above
    ([(2, 2, 1), (2, 3, 1), (3, 3, 1)], [LOOK, EAST, NORTH], 1),  # 1 follows into a held cell
])
def test_the_world_refuses_a_round_that_breaks_the_rule(cells, actions, drone) -> None:
    model = field()
    world = TeamWorld(model, cells, seed=2, target=(6, 6))
    state = (list(world.cells), world.rng.copy(), world.rounds, world.target)
    with pytest.raises(ValueError, match=rf"actions\[{drone}\]:.*never share"):
        world.step(actions)
    assert (world.cells, world.rounds, world.target) == (state[0], state[2], state[3])
    np.testing.assert_array_equal(world.rng, state[1])


def test_noise_never_carries_a_drone_into_another() -> None:
    """p_move 0.2: most moves go astray; a landing into another drone's cell is held."""
    model = field(n=4, levels=2, p_move=0.2)
    world = TeamWorld(model, [(0, 0, 1), (1, 0, 1), (0, 1, 1), (1, 1, 2)], seed=3,
                      target=(3, 3))
    rng = np.random.default_rng(0)
    held = 0
    for _ in range(400):
        actions = []
        for i in range(4):
            legal = [a for a in range(7) if _legal_with(world, actions, i, a)]
            actions.append(int(rng.choice(legal)))
        seen = world.step(actions)
        held += len(seen.held)
        assert len(set(world.cells)) == 4
        if seen.found:
            break
    assert held > 0  # the hold rule was exercised


def test_keyed_noise_gives_one_look_one_answer_and_the_target_one_path() -> None:
    """`noise="keyed"`: a look's answer is fixed by its cell and how many looks that cell has
    had, whatever came before, and a walking target walks the same path under any flight;
    the detector's rates are the model's. The default stream is not keyed: there the same
    flights give other answers and another path."""
    starts = [(1, 1, 3), (7, 7, 3)]

    def fly(noise: str, detour: bool, target: tuple[int, int] | None = None, walk: float = 0.0):
        # With the walk, moves mostly go astray (p_move 0.2), so that the detour takes more
        # of the stream's draws than a look would.
        model = field(n=9, levels=3, p_target_move=walk, obs_accuracy=0.6,
                      p_move=0.2 if walk else 0.9)
        world = TeamWorld(model, starts, seed=6 if walk else 4, stream=9, target=target,
                          noise=noise)
        answers, path = [], []
        for r in range(14):
            if detour and r < 2:  # drone 0 flies east and back first; drone 1 looks
                seen = world.step([(EAST, WEST)[r], LOOK])
            else:
                seen = world.step([LOOK, LOOK])
                answers.append(seen.detections[0])
            assert not seen.found
            path.append(world.target)
        return answers[:12], path

    keyed = fly("keyed", False, (2, 2)), fly("keyed", True, (2, 2))
    assert keyed[0][0] == keyed[1][0]  # drone 0's 12 looks from (1, 1, 3): the same answers
    assert len(set(keyed[0][0])) == 2  # and not all alike
    streamed = fly("stream", False, (2, 2)), fly("stream", True, (2, 2))
    assert streamed[0][0] != streamed[1][0]
    walked = fly("keyed", False, walk=0.3)[1], fly("keyed", True, walk=0.3)[1]
    assert walked[0] == walked[1] and len(set(walked[0])) > 1  # one path, and it walks
    assert fly("stream", False, walk=0.3)[1] != fly("stream", True, walk=0.3)[1]
    # The detector's rates: 3,000 looks, each the next count of one cell.
    world = TeamWorld(field(n=9, levels=3, obs_accuracy=0.6), [(4, 4, 3)], seed=1,
                      target=(4, 4), noise="keyed")
    right = sum(world.step([LOOK]).detections[0] == DET_POSITIVE for _ in range(3000))
    accuracy = world.accuracies[3]
    assert abs(right / 3000 - accuracy) < 4 * (accuracy * (1 - accuracy) / 3000) ** 0.5
    with pytest.raises(ValueError, match="noise"):
        TeamWorld(field(), [(0, 0, 1)], noise="shared")


def _legal_with(world: TeamWorld, chosen: list[int], i: int, a: int) -> bool:
    try:
        check_round(world.n, world.levels, world.cells[:i + 1], [*chosen, a])
    except ValueError:
        return False
    wanted = intended_cell(world.n, world.levels, world.cells[i], a)
    return all(wanted != c for j, c in enumerate(world.cells) if j != i)


# --- bad input ----------------------------------------------------------------------------------

@pytest.mark.parametrize("drones", [0, 5, -1, True, 2.0, "2"])
def test_drones_outside_the_range_is_a_value_error_naming_drones(drones) -> None:
    with pytest.raises(ValueError, match="^drones: "):
        check_drones(drones)
    with pytest.raises(ValueError, match="^drones: "):
        TeamSearch(SearchProblem(field()), drones)


def test_two_drones_starting_in_one_cell_is_a_value_error_naming_the_start() -> None:
    with pytest.raises(ValueError, match=r"^starts\[2\]: drone 2 starts in the cell and level "
                                         r"of drone 0"):
        TeamWorld(field(), [(3, 3, 3), (3, 3, 2), (3, 3, 3)])
    with pytest.raises(ValueError, match=r"^starts\[1\]\.z: 9"):
        TeamWorld(field(), [(3, 3, 3), (3, 3, 9)])
    with pytest.raises(ValueError, match="^drones: 5"):
        check_cells(7, 3, [(i, 0, 1) for i in range(5)])
    with pytest.raises(ValueError, match="^drones: 0"):
        TeamWorld(field(), [])
    with pytest.raises(ValueError, match=r"^actions\[1\]: 7"):
        TeamWorld(field(), [(0, 0, 1), (2, 2, 2)], target=(5, 5)).step([LOOK, 7])


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="^coordination: "):
        TeamSearchSettings(coordination="joint")
    with pytest.raises(ValueError, match="^tour_horizon: "):
        TeamSearchSettings(tour_horizon=-1)
    for margin in (-0.1, 1.0, True, "0.1"):
        with pytest.raises(ValueError, match="^commit_margin: "):
            TeamSearchSettings(commit_margin=margin)
    for sweeps in (-1, 5, 1.0):
        with pytest.raises(ValueError, match="^sweeps: "):
            TeamSearchSettings(sweeps=sweeps)
    for weight in (-0.1, 1.01, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="^yield_weight: "):
            TeamSearchSettings(yield_weight=weight)
    for looks in (-1, 65, 2.0, True):
        with pytest.raises(ValueError, match="^spare_looks: "):
            TeamSearchSettings(spare_looks=looks)
    for balance in (-0.1, 1.5, float("nan"), True, "yes", None):
        with pytest.raises(ValueError, match="^balance: "):
            TeamSearchSettings(balance=balance)
    for lead in (1, 0, "yes", None):
        with pytest.raises(ValueError, match="^lead: "):
            TeamSearchSettings(lead=lead)


# --- the planner's kernels ------------------------------------------------------------------------

def test_a_look_miss_is_the_filters_negative_look() -> None:
    n = 7
    belief = np.random.default_rng(4).random(n * n)
    belief /= belief.sum()
    a = (1 + 0.85 ** 2) / 2
    mine = belief.copy()
    assert condition_look_miss(mine, n, 2, 5, 3, a)
    out = np.empty(n * n)
    team_belief_update(n, 0.85, 0.0, belief, np.array([n * n]), np.array([True]),
                       np.array([DET_NEGATIVE]), np.array([where_of(n, (2, 5, 3))]), out,
                       np.empty(n * n))
    np.testing.assert_allclose(mine, out, rtol=1e-12)


def test_a_pass_miss_empties_its_cells_and_refuses_to_empty_everything() -> None:
    belief = np.array([0.1, 0.2, 0.3, 0.4])
    assert condition_pass_miss(belief, np.array([1, 3, 1]), 3)
    np.testing.assert_allclose(belief, [0.25, 0.0, 0.75, 0.0])
    assert not condition_pass_miss(belief, np.array([0, 2]), 2)
    np.testing.assert_allclose(belief, [0.25, 0.0, 0.75, 0.0])


def test_greedy_tour_takes_mass_discounted_by_travel() -> None:
    n = 5
    belief = np.zeros(n * n)
    belief[0 * n + 4] = 0.5   # far and heavy
    belief[2 * n + 2] = 0.3   # under the drone
    belief[2 * n + 3] = 0.2
    out = np.empty(8, dtype=np.int64)
    arrival = np.empty(8)
    count = greedy_tour(belief, n, 2, 2, 1, 10.0, np.log(0.5), 1.0, out, arrival)
    assert count == 3 and list(out[:3]) == [2 * n + 2, 2 * n + 3, 4]
    assert list(arrival[:3]) == [0.0, 1.0, 1.0 + 3.0]
    # Within 2 steps: the cell under the drone (0) and its neighbour (1), not the far one (4).
    assert greedy_tour(belief, n, 2, 2, 1, 2.0, np.log(0.5), 1.0, out, arrival) == 2
    assert strips(41, 4) == [(0, 9), (10, 19), (20, 29), (30, 40)]


def test_the_nearest_cells_of_a_drone() -> None:
    n = 5
    belief = np.full(n * n, 1.0 / (n * n))
    out = np.empty(n * n)
    xs, ys, zs = np.array([0, 4]), np.array([0, 0]), np.array([1, 3])
    # Drone 1 is two levels up: the cells of x <= 3 are nearer drone 0 (ties to it).
    assert restrict_to_nearest(belief, n, xs, ys, zs, 0, out) == pytest.approx(20 / 25)
    assert (out.reshape(n, n)[:, :4] > 0).all() and (out.reshape(n, n)[:, 4] == 0).all()
    assert restrict_to_nearest(belief, n, xs, ys, zs, 1, out) == pytest.approx(5 / 25)


@settings(max_examples=30, deadline=None)
@given(data=st.data(), n=st.integers(2, 6), k=st.integers(2, 4),
       weight=st.floats(0.0, 1.0))
def test_the_cells_another_drone_reaches_sooner_are_weighted(data, n, k, weight) -> None:
    """Against a slow reference: each cell times 1 where drone i is (one of) the nearest at
    level 1, ties to the lower index, or where it is spared, times `weight` elsewhere,
    normalised; in place too."""
    belief = np.array(data.draw(st.lists(st.floats(0.0, 1.0), min_size=n * n,
                                         max_size=n * n))) + 1e-6
    xs = np.array(data.draw(st.lists(st.integers(0, n - 1), min_size=k, max_size=k)))
    ys = np.array(data.draw(st.lists(st.integers(0, n - 1), min_size=k, max_size=k)))
    zs = np.array(data.draw(st.lists(st.integers(1, 3), min_size=k, max_size=k)))
    i = data.draw(st.integers(0, k - 1))
    spared = np.array(data.draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n)))
    expected = belief.copy()
    for t in range(n * n):
        steps = [abs(t % n - xs[j]) + abs(t // n - ys[j]) + zs[j] - 1 for j in range(k)]
        if steps.index(min(steps)) != i and not spared[t]:
            expected[t] *= weight
    out = np.empty(n * n)
    kept = weigh_by_nearest(belief, n, xs, ys, zs, np.zeros(k), False, i, weight, spared, out)
    assert kept == pytest.approx(expected.sum())
    if kept > 0.0:
        np.testing.assert_allclose(out, expected / expected.sum(), rtol=1e-12, atol=1e-15)
        in_place = belief.copy()
        weigh_by_nearest(in_place, n, xs, ys, zs, np.zeros(k), False, i, weight, spared, in_place)
        np.testing.assert_array_equal(in_place, out)


@pytest.mark.parametrize("k", [2, 3, 4])
@pytest.mark.parametrize("power", [1.0, 0.25])
def test_balanced_offsets_split_the_belief_evenly_between_drones_side_by_side(k, power
                                                                            ) -> None:
    """Drones side by side at the south edge, nearly all the mass in the field's west half:
    by distance the westmost drone holds nearly all of it; with the balanced offsets every
    drone is nearest a 1/k share (within 0.03) of the belief raised to `power`, and the
    offsets split the same way again."""
    n = 21
    belief = np.full(n * n, 1e-3)
    belief.reshape(n, n)[:, :10] = 1.0
    mass = belief ** power
    xs, ys, zs = np.arange(9, 9 + k), np.zeros(k, dtype=np.int64), np.full(k, 3)
    out, spared = np.empty(n * n), np.zeros(n * n, dtype=bool)
    flat = np.zeros(k)
    unbalanced = [weigh_by_nearest(mass, n, xs, ys, zs, flat, True, i, 0.0, spared, out)
                  for i in range(k)]
    assert max(unbalanced) > 0.75 * mass.sum()
    offsets = np.empty(k)
    balance_offsets(belief, n, xs, ys, zs, power, BALANCE_ROUNDS, offsets)
    shares = [weigh_by_nearest(mass, n, xs, ys, zs, offsets, True, i, 0.0, spared, out)
              / mass.sum() for i in range(k)]
    np.testing.assert_allclose(shares, 1.0 / k, atol=0.03)
    again = np.empty(k)
    balance_offsets(belief, n, xs, ys, zs, power, BALANCE_ROUNDS, again)
    np.testing.assert_array_equal(again, offsets)


def test_the_straight_line_reach_and_the_steps() -> None:
    """`weigh_by_nearest` with `straight`: the straight-line distance plus z - 1 decides; a
    cell two east and two north of drone 0 (2.83) and three east of drone 1 (3) is drone 0's,
    by steps (4 against 3) drone 1's."""
    n = 7
    belief = np.zeros(n * n)
    belief[2 * n + 3] = 1.0  # (3, 2)
    xs, ys, zs = np.array([1, 0]), np.array([0, 2]), np.array([1, 1])
    out, spared = np.empty(n * n), np.zeros(n * n, dtype=bool)
    flat = np.zeros(2)
    assert weigh_by_nearest(belief, n, xs, ys, zs, flat, True, 0, 0.0, spared, out) == 1.0
    assert weigh_by_nearest(belief, n, xs, ys, zs, flat, False, 0, 0.0, spared, out) == 0.0


# --- the team planner -----------------------------------------------------------------------------

_PROBLEMS: dict[tuple[int, int], SearchProblem] = {}


def _problem(n: int, levels: int) -> SearchProblem:
    if (n, levels) not in _PROBLEMS:
        _PROBLEMS[(n, levels)] = SearchProblem(field(n=n, levels=levels, p_target_move=0.05))
    return _PROBLEMS[(n, levels)]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), n=st.integers(3, 8), levels=st.integers(1, 4), k=st.integers(1, 4),
       coordination=st.sampled_from(TEAM_COORDINATIONS))
def test_the_team_planner_never_puts_two_drones_in_one_cell_and_level(data, n, levels, k,
                                                                      coordination) -> None:
    levels = min(levels, n)
    all_cells = [(x, y, z) for x in range(n) for y in range(n) for z in range(1, levels + 1)]
    picks = data.draw(st.lists(st.integers(0, len(all_cells) - 1), min_size=k, max_size=k,
                               unique=True))
    cells = [all_cells[i] for i in picks]
    weights = data.draw(st.lists(st.floats(0.0, 1.0), min_size=n * n, max_size=n * n))
    belief = np.array(weights) + 1e-9
    # A peaked belief puts every drone on one cell: the hardest case for the rule.
    if data.draw(st.booleans()):
        belief[data.draw(st.integers(0, n * n - 1))] += 100.0
    # The arrival family's drones may also yield the ground nearer the others.
    weight = data.draw(st.sampled_from([1.0, 0.5, 0.0])) if coordination.startswith("arrival") \
        else 1.0
    team = TeamSearch(_problem(n, levels), k,
                      TeamSearchSettings(coordination=coordination, yield_weight=weight),
                      seed=data.draw(st.integers(0, 9)))
    wheres = [where_of(n, c) for c in cells]
    for _ in range(3):  # a few rounds, the drones moved exactly as commanded
        actions, _ = team.plan(belief, wheres, 50, None, None)
        reserved = check_round(n, levels, cells, actions)  # raises if the rule is broken
        assert len(set(reserved)) == k
        cells = reserved
        wheres = [where_of(n, c) for c in cells]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), k=st.integers(2, 4), sweeps=st.integers(1, 2))
def test_a_sweeps_re_plans_never_put_two_drones_in_one_cell_and_level(data, k, sweeps) -> None:
    """The re-plans of `arrival-sweep` on a crowded small field: each re-plan must respect
    the others' newest reservations."""
    n, levels = 3, data.draw(st.integers(1, 2))
    all_cells = [(x, y, z) for x in range(n) for y in range(n) for z in range(1, levels + 1)]
    picks = data.draw(st.lists(st.integers(0, len(all_cells) - 1), min_size=k, max_size=k,
                               unique=True))
    cells = [all_cells[i] for i in picks]
    belief = np.array(data.draw(st.lists(st.floats(0.0, 1.0), min_size=n * n,
                                         max_size=n * n))) + 1e-9
    team = TeamSearch(_problem(n, levels), k, TeamSearchSettings(coordination="arrival-sweep",
                                                                 sweeps=sweeps),
                      seed=data.draw(st.integers(0, 9)))
    for _ in range(4):
        actions, stats = team.plan(belief, [where_of(n, c) for c in cells], 50, None, None)
        assert stats["replans"] == k * sweeps
        cells = check_round(n, levels, cells, actions)  # raises if the rule is broken


def test_the_team_planner_is_deterministic_for_a_seed() -> None:
    from research.field_bench import Scenario
    from research.team_bench import run_team_episode

    model = field(n=9, levels=3, max_steps=40, p_target_move=0.05)
    scenario = Scenario("small", model, {"x": 4, "y": 0, "z": 3})
    planner = {"algorithm": "team-search", "drones": 3, "seed": 4, "time_ms": None,
               "coordination": "arrival"}
    first = run_team_episode(scenario, planner, 2)
    second = run_team_episode(scenario, planner, 2)
    for record in (first, second):
        record.pop("latencies_ms")
    assert first == second


def test_the_plan_checks_its_input() -> None:
    team = TeamSearch(_problem(5, 2), 2)
    belief = np.full(25, 1 / 25)
    with pytest.raises(ValueError, match="^wheres: "):
        team.plan(belief, [3, 3], 10)
    with pytest.raises(ValueError, match="^wheres: "):
        team.plan(belief, [3], 10)
    with pytest.raises(ValueError, match="^belief: "):
        team.plan(np.zeros(25), [3, 4], 10)


def test_the_team_planner_spreads_drones_that_start_together() -> None:
    """On a two-peak belief, drones launched side by side nearer one peak go to different
    peaks when the first one's intention is a miss for the second, and both to the nearer
    one without."""
    n = 15
    problem = SearchProblem(field(n=n, levels=3, p_move=1.0))
    ends = {}
    for coordination in ("macro", "arrival", "none"):
        belief = np.full(n * n, 1e-6)
        belief[7 * n + 2] = belief[7 * n + 12] = 1.0
        team = TeamSearch(problem, 2, TeamSearchSettings(coordination=coordination))
        cells = [(3, 0, 1), (4, 0, 1)]
        for _ in range(6):  # before the west peak is reached
            actions, _ = team.plan(belief, [where_of(n, c) for c in cells], 100, None, None)
            cells = check_round(n, 3, cells, actions)
            for x, y, z in cells:  # their passes at level 1 find nothing
                if z == 1:
                    belief[y * n + x] = 0.0
        ends[coordination] = cells
    def nearer_east(cell: tuple[int, int, int]) -> bool:
        return abs(cell[0] - 12) < abs(cell[0] - 2)

    assert [nearer_east(c) for c in ends["macro"]] == [False, True]
    assert [nearer_east(c) for c in ends["arrival"]] == [False, True]
    assert [nearer_east(c) for c in ends["none"]] == [False, False]


def test_a_drone_yields_the_ground_another_reaches_sooner() -> None:
    """Two heavy cells east, both nearer drone 1 (the second beyond its tour's horizon, so not
    in its intention), light ground west. Before it knows drone 1's intention, drone 0 heads
    east for them without the weight, and stays west with it."""
    n = 21
    problem = SearchProblem(field(n=n, levels=1, p_move=1.0))
    first_moves = {}
    for weight in (1.0, 0.5, 0.0):
        belief = np.full(n * n, 1e-6)
        belief.reshape(n, n)[:, :9] = 1e-3
        belief[10 * n + 16] = belief[20 * n + 16] = 1.0
        team = TeamSearch(problem, 2, TeamSearchSettings(yield_weight=weight))
        cells = [(2, 10, 1), (14, 10, 1)]
        actions, _ = team.plan(belief, [where_of(n, c) for c in cells], 100, None, None)
        first_moves[weight] = check_round(n, 1, cells, actions)[0]
    assert first_moves[1.0][0] == 3                  # east, toward (16, 10)
    assert first_moves[0.5][0] <= 2 and first_moves[0.0][0] <= 2


def _heavy_ground_east() -> tuple[int, SearchProblem, np.ndarray, list, list[int], int]:
    """The belief of the yield's test (two heavy cells east, nearer drone 1; light ground
    west), the two drones' cells, and drone 0's first move by one drone's planner on it."""
    from planner.field_search import FieldSearch

    n = 21
    problem = SearchProblem(field(n=n, levels=1, p_move=1.0))
    belief = np.full(n * n, 1e-6)
    belief.reshape(n, n)[:, :9] = 1e-3
    belief[10 * n + 16] = belief[20 * n + 16] = 1.0
    cells = [(2, 10, 1), (14, 10, 1)]
    wheres = [where_of(n, c) for c in cells]
    alone = FieldSearch(problem).plan(belief, wheres[0], 100, None, None)[0]
    return n, problem, belief, cells, wheres, alone


def test_the_leader_plans_as_one_drone_would() -> None:
    """The belief of the yield's test: with `lead`, drone 0 heads east for the heavy cells
    nearer drone 1, as one drone's planner does on the team's belief, where the weight keeps
    it west."""
    n, problem, belief, cells, wheres, alone = _heavy_ground_east()
    rounds = {}
    for lead in (False, True):
        team = TeamSearch(problem, 2, TeamSearchSettings(yield_weight=0.5, lead=lead))
        rounds[lead] = team.plan(belief, wheres, 100, None, None)[0]
    assert alone == EAST and rounds[True][0] == EAST
    assert rounds[False][0] != EAST
    # And it keeps heading east in the rounds after, drone 1's intentions notwithstanding.
    team = TeamSearch(problem, 2, TeamSearchSettings(yield_weight=0.5, lead=True))
    for _ in range(3):
        actions = team.plan(belief, [where_of(n, c) for c in cells], 100, None, None)[0]
        cells = check_round(n, 1, cells, actions)
    assert cells[0][0] == 5


def test_a_drone_plans_alone_after_its_own_sighting() -> None:
    """`alone_after_sighting`: the belief of the yield's test, where the weight keeps drone 0
    west. With its looks from one cell holding more of the belief than when it chose the
    first of them (a sighting), drone 0 heads east as one drone's planner does; after a miss
    (the share fell), or with the knob off, it stays west."""
    n, problem, belief, cells, wheres, alone = _heavy_ground_east()
    assert alone == EAST
    moves = {}
    for knob in (False, True):
        for chosen_share in (0.0, 1.0):  # the look's share when chosen: below now, above now
            team = TeamSearch(problem, 2, TeamSearchSettings(yield_weight=0.5,
                                                             alone_after_sighting=knob))
            team._first_look[0] = (2, 10, 1, chosen_share)
            moves[(knob, chosen_share)] = team.plan(belief, wheres, 100, None, None)[0][0]
    assert moves[(True, 0.0)] == EAST
    assert EAST not in (moves[(True, 1.0)], moves[(False, 0.0)], moves[(False, 1.0)])
    # The knob keeps the first look of the drone's latest run of looks from one cell: a
    # second look from the same cell leaves it, so a miss after a sighting weighs against the
    # share before the sighting.
    team = TeamSearch(SearchProblem(field(n=n, levels=3)), 2,
                      TeamSearchSettings(alone_after_sighting=True))
    flat = np.full(n * n, 1.0 / (n * n))
    wheres = [where_of(n, (10, 10, 3)), where_of(n, (11, 10, 3))]
    for _ in range(6):
        actions = team.plan(flat, wheres, 100, None, None)[0]
        if actions[0] == LOOK:
            break
    assert actions[0] == LOOK and team._first_look[0][:3] == (10, 10, 3)
    first = team._first_look[0]
    seen = flat.copy()
    seen.reshape(n, n)[8:13, 8:13] *= 2.0  # a sighting there, not yet enough to descend
    seen /= seen.sum()
    again = team.plan(seen, wheres, 100, None, None)[0][0]
    assert again == LOOK  # it looks again from the cell of its sighting
    assert team._first_look[0] == first and team._sighting(0)
    team.forget(0)
    assert team._first_look[0] is None and not team._sighting(0)
    with pytest.raises(ValueError, match="alone_after_sighting"):
        TeamSearchSettings(alone_after_sighting=1)


def test_each_drone_plans_with_its_own_temper() -> None:
    """`drone_tempers`: drone i's planner plans on the belief raised to its own power. Every
    drone at 1 is the team whose field settings say 1; drone 0 at the default's 0.5 plans
    the default's first move (nobody has an intention yet), drone 1 at 1 then differs."""
    from planner.field_search import FieldSearchSettings

    n = 15
    problem = SearchProblem(field(n=n, levels=4))
    rng = np.random.default_rng(21)
    belief = rng.random(n * n) ** 6
    belief /= belief.sum()
    cells = [(7, 7, 4), (8, 7, 4)]
    wheres = [where_of(n, c) for c in cells]

    def first_round(settings: TeamSearchSettings) -> tuple[list[int], list]:
        actions, stats = TeamSearch(problem, 2, settings).plan(belief, wheres, 100, None, None)
        return actions, stats["macros"]

    sharp = first_round(TeamSearchSettings(field=FieldSearchSettings(planning_temper=1.0)))
    assert first_round(TeamSearchSettings(drone_tempers=(1.0, 1.0))) == sharp
    default = first_round(TeamSearchSettings())
    assert default != sharp  # the temper is not a no-op on this belief
    assert first_round(TeamSearchSettings(drone_tempers=(0.5, 0.5))) == default
    mixed = first_round(TeamSearchSettings(drone_tempers=(0.5, 1.0)))
    assert mixed[1][0] == default[1][0] and mixed[1][1] != default[1][1]
    team = TeamSearch(problem, 2, TeamSearchSettings(drone_tempers=(0.5, 1.0)))
    assert [s.settings.planning_temper for s in team.searches] == [0.5, 1.0]
    with pytest.raises(ValueError, match="drone_tempers: 3 powers for 2 drones"):
        TeamSearch(problem, 2, TeamSearchSettings(drone_tempers=(0.5, 0.5, 0.5)))
    for bad in ((0.0, 0.5), (0.5, 1.5), (True,), [0.5, 0.5], (0.5,) * 5):
        with pytest.raises(ValueError, match="drone_tempers"):
            TeamSearchSettings(drone_tempers=bad)
    with pytest.raises(ValueError, match="drone_tempers"):
        TeamSearchSettings(drone_tempers=(0.5, 0.5), field=FieldSearchSettings(temper_of="prior"))


def test_a_landed_drone_claims_no_ground() -> None:
    """A landed drone (None in `wheres`) reaches nothing: a drone alone in the air with the
    weight plans as without it, where the same drone still flying would have changed it."""
    n = 21
    problem = SearchProblem(field(n=n, levels=1, p_move=1.0))
    belief = np.full(n * n, 1e-6)
    belief.reshape(n, n)[:, :9] = 1e-3
    belief[10 * n + 16] = belief[20 * n + 16] = 1.0
    here = where_of(n, (2, 10, 1))
    moves = {}
    for weight in (1.0, 0.0):
        for other in (None, where_of(n, (14, 10, 1))):
            team = TeamSearch(problem, 2, TeamSearchSettings(yield_weight=weight))
            moves[weight, other] = team.plan_drone(belief, [here, other], [None, None], 0, 100,
                                                   None, None)[0]
    assert moves[0.0, None] == moves[1.0, None] == EAST
    assert moves[0.0, where_of(n, (14, 10, 1))] != EAST


@pytest.mark.parametrize("seen", [True, False])
def test_a_drones_sighting_escapes_the_yield_and_a_miss_does_not(seen) -> None:
    """Both drones look in the first round, drone 0's footprint overlapping ground nearer
    drone 1 (x = 11). After drone 0 sees something there its footprint keeps its weight in
    its view (`spare_looks`); after a miss nothing is spared; drone 1's miss spares nothing."""
    n = 21
    model = ModelConfig.from_dict({"variant": "field", "n": n, "levels": 3, "p_move": 1.0,
                                   "obs_accuracy": 0.85, "max_steps": 200})
    cells = [(9, 10, 3), (12, 10, 3)]
    wheres = [where_of(n, c) for c in cells]
    team = TeamSearch(SearchProblem(model), 2, TeamSearchSettings(spare_looks=2))
    belief = TeamBelief(model, cells)
    belief.probabilities[:] = 0.5
    belief.probabilities.reshape(n, n)[8:13, 7:12] = 1.0
    belief.probabilities /= belief.probabilities.sum()
    actions, _ = team.plan(belief.probabilities, wheres, 100, None, None)
    assert actions == [LOOK, LOOK]
    detections = (DET_POSITIVE if seen else DET_NEGATIVE, DET_NEGATIVE)
    belief.update(wheres, actions, TeamObservation(tuple(wheres), detections, False, -1, (0, 0)))
    footprint = np.zeros((n, n), dtype=bool)
    footprint[8:13, 7:12] = True
    team.plan(belief.probabilities, wheres, 99, None, None)
    np.testing.assert_array_equal(team._spared_cells(0).reshape(n, n), footprint & seen)
    assert not team._spared_cells(1).any()


def _two_blocks(n: int, west: float, east: float) -> np.ndarray:
    """A belief of two 5x5 blocks of mass, at x 1-5 and 15-19, rows 12-16."""
    belief = np.full(n * n, 1e-4)
    for y in range(12, 17):
        for x in range(1, 6):
            belief[y * n + x] = west
        for x in range(15, 20):
            belief[y * n + x] = east
    return belief


@pytest.mark.parametrize(("east", "turns_east"), [(0.5, {"arrival": False, "commit": False}),
                                                  (1.2, {"arrival": True, "commit": False}),
                                                  (3.0, {"arrival": True, "commit": True})])
def test_a_committed_drone_keeps_its_look_unless_another_is_clearly_better(east, turns_east
                                                                          ) -> None:
    """One drone starts for a look at the west block; the east block then grows. `arrival`
    turns east as soon as the east look is worth more; `arrival-commit` (margin 0.3) only when
    it is worth clearly more, its kept look's value within the margin of the best."""
    n = 21
    problem = SearchProblem(field(n=n, levels=4, p_move=1.0, obs_accuracy=0.95))
    for coordination, name in (("arrival", "arrival"), ("arrival-commit", "commit")):
        belief = _two_blocks(n, 1.0, 0.5)
        team = TeamSearch(problem, 1, TeamSearchSettings(coordination=coordination,
                                                         commit_margin=0.3))
        cells = [(10, 0, 4)]
        actions, _ = team.plan(belief, [where_of(n, cells[0])], 100, None, None)
        first = team.searches[0].macro
        assert first is not None and first[0] < 10  # the west block
        cells = check_round(n, 4, cells, actions)
        belief = _two_blocks(n, 1.0, east)
        for _ in range(2):
            actions, stats = team.plan(belief, [where_of(n, cells[0])], 100, None, None)
            macro = team.searches[0].macro
            assert macro is not None and (macro[0] > 10) == turns_east[name], (name, macro)
            # Kept only where arrival turned: otherwise the plan's best is the west look.
            kept = name == "commit" and turns_east["arrival"] and not turns_east["commit"]
            assert stats["macros"][0].endswith("(kept)") == kept
            cells = check_round(n, 4, cells, actions)


def test_a_looks_value_is_the_last_plans() -> None:
    n = 21
    problem = SearchProblem(field(n=n, levels=4, p_move=1.0, obs_accuracy=0.95))
    search = TeamSearch(problem, 1).searches[0]
    belief = _two_blocks(n, 1.0, 0.5)
    _, stats = search.plan(belief / belief.sum(), where_of(n, (10, 0, 4)), 100, None, None)
    assert search.macro is not None
    assert search.look_value(search.macro) == pytest.approx(stats["value"])
    assert search.look_value((0, 0, 0)) is None
    search.reset()
    assert search.look_value(search.macro or (0, 0, 0)) is None


def test_a_sweep_splits_drones_that_start_together_a_round_sooner() -> None:
    """Two drones side by side, a heavy cell nearer the second and a lighter one to the west.
    In the first round both go for the heavy one (the first plans before the second has an
    intention, the second gets there first); `arrival` sends the first west a round later,
    when it sees the second's intention; one sweep (`arrival-sweep`) in the first round. The
    intentions alone: no `yield_weight`."""
    n = 15
    problem = SearchProblem(field(n=n, levels=3, p_move=1.0))
    west = {}
    for coordination, weight in (("arrival", 1.0), ("arrival-sweep", 1.0)):
        belief = np.full(n * n, 1e-6)
        belief[7 * n + 10] = 1.0
        belief[7 * n + 2] = 0.7
        team = TeamSearch(problem, 2, TeamSearchSettings(coordination=coordination,
                                                         yield_weight=weight))
        cells = [(7, 0, 2), (8, 0, 2)]
        west[coordination, weight] = []
        for _ in range(3):
            actions, stats = team.plan(belief, [where_of(n, c) for c in cells], 100, None, None)
            assert stats["replans"] == (2 if coordination == "arrival-sweep" else 0)
            west[coordination, weight].append(stats["macros"][0] == "tour from (2, 7)")
            assert stats["macros"][1] == "tour from (10, 7)"
            cells = check_round(n, 3, cells, actions)
    assert west["arrival", 1.0] == [False, False, True]
    assert west["arrival-sweep", 1.0] == [False, True, True]


def test_no_sweep_is_arrival_and_a_spent_budget_stops_the_sweep() -> None:
    from research.field_bench import Scenario
    from research.team_bench import run_team_episode

    model = field(n=9, levels=3, max_steps=40, p_target_move=0.05)
    scenario = Scenario("small", model, {"x": 4, "y": 0, "z": 3})
    planner = {"algorithm": "team-search", "drones": 3, "seed": 4, "time_ms": None,
               "coordination": "arrival"}
    arrival = run_team_episode(scenario, planner, 1)
    no_sweep = run_team_episode(scenario, {**planner, "coordination": "arrival-sweep",
                                           "sweeps": 0}, 1)
    for record in (arrival, no_sweep):
        record.pop("latencies_ms")
    assert no_sweep == arrival
    team = TeamSearch(SearchProblem(model), 3, TeamSearchSettings(coordination="arrival-sweep",
                                                                  sweeps=2))
    belief = np.full(81, 1 / 81)
    wheres = [where_of(9, c) for c in [(4, 0, 3), (5, 0, 3), (3, 0, 3)]]
    assert team.plan(belief, wheres, 40, None)[1]["replans"] == 6
    # No time left after the first pass: no re-plan, still a legal round.
    actions, stats = team.plan(belief, wheres, 40, 0.0)
    assert stats["replans"] == 0
    check_round(9, 3, [(4, 0, 3), (5, 0, 3), (3, 0, 3)], actions)


# --- the baseline ---------------------------------------------------------------------------------

def test_the_sector_lawnmower_covers_the_field_in_its_strips() -> None:
    n, levels, k = 6, 2, 3
    team = SectorLawnmower(n, levels, k)
    cells = [(2, 0, 2), (3, 0, 2), (1, 0, 2)]
    team.reset(cells)
    flown = np.zeros((n, n), dtype=bool)
    for _ in range(n * n // k + 2 * n):
        actions, _ = team.plan([where_of(n, c) for c in cells])
        cells = check_round(n, levels, cells, actions)  # exact moves: the reservations
        for x, y, z in cells:
            flown[y, x] |= z == 1
    assert flown.all()
    # Drone 2 started westmost: it sweeps the west strip.
    assert [cell_of(n, where_of(n, c)) for c in cells][2][0] <= 1


@pytest.mark.parametrize("coordination", ["arrival", "arrival-commit", "arrival-sweep", "macro",
                                          "next", "none"])
@pytest.mark.parametrize("yield_weight", [1.0, 0.5])
def test_a_team_of_one_hands_its_planner_the_callers_belief(coordination, yield_weight,
                                                            monkeypatch) -> None:
    """Alone, a drone plans on exactly the weights it is given, as field-search does: cells of
    equal weight stay equal to the last bit (the planner reads their order), so no second
    normalisation on the way (a belief summing to 3 here, as a filter's can drift from 1)."""
    from planner.field_search import FieldSearch

    n = 9
    problem = SearchProblem(field(n=n, levels=3))
    seen: list[np.ndarray] = []
    plan = FieldSearch.plan

    def spy(self, belief, *args, **kwargs):  # noqa: ANN001, ANN202
        seen.append(belief.copy())
        return plan(self, belief, *args, **kwargs)

    monkeypatch.setattr(FieldSearch, "plan", spy)
    belief = np.full(n * n, 0.1)
    belief[20:40] = 0.7
    belief *= 3.0 / belief.sum()
    team = TeamSearch(problem, 1, TeamSearchSettings(coordination=coordination,
                                                     yield_weight=yield_weight))
    team.plan(belief, [where_of(n, (4, 4, 3))], 100, None, None)
    assert seen and all(np.array_equal(view, belief) for view in seen)


def test_a_spent_round_budget_cuts_each_drones_valuation_and_says_so() -> None:
    model = field(n=21, levels=5, max_steps=100)
    wheres = [where_of(21, c) for c in [(10, 0, 5), (11, 0, 5)]]
    belief = np.full(21 * 21, 1 / (21 * 21))
    whole = TeamSearch(SearchProblem(model), 2).plan(belief, wheres, 100, None)
    assert whole[1]["cut"] == 0
    # No time at all: every drone values one batch of its candidates, and the round is legal.
    actions, stats = TeamSearch(SearchProblem(model), 2).plan(belief, wheres, 100, 0.0)
    assert stats["cut"] == 2
    check_round(21, 5, [(10, 0, 5), (11, 0, 5)], actions)
