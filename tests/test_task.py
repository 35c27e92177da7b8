"""The kitchen MMDP: recipe, shared-workspace constraints, safety stop, and T's well-formedness."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.kitchen.task import (
    COOKED_AT_L1,
    COOKED_AT_L2,
    GO_CUP,
    GO_REFILL,
    HAVE_INGREDIENTS,
    HUMAN_ACTIONS,
    NEED_INGREDIENTS,
    POUR,
    ROBOT_ACTIONS,
    WAIT,
    KitchenTask,
    TaskParams,
)


def states_where(task, **factors):
    ok = np.ones(task.n_states, dtype=bool)
    for name, value in factors.items():
        ok &= getattr(task, name) == value
    return np.flatnonzero(ok)


def test_size_is_the_papers_order_of_magnitude(task):
    # the paper's MMDP has 39,816 states; ours must be enumerable and of that order
    assert 10_000 <= task.n_states <= 200_000
    assert len(HUMAN_ACTIONS) == 5 and len(ROBOT_ACTIONS) == 7  # 7 + 6 messages = 13 (Sec. 8)


def test_transition_rows_are_distributions_over_enumerated_states(task):
    assert task.next_state.min() >= 0 and task.next_state.max() < task.n_states
    assert np.all((task.p_finish >= 0) & (task.p_finish <= 1))
    rng = np.random.default_rng(0)
    for s in rng.choice(task.n_states, 300, replace=False):
        for a_h in range(5):
            for a_r in range(7):
                dist = task.transition(int(s), a_h, a_r)
                assert sum(dist.values()) == pytest.approx(1.0)
                assert all(0 <= s2 < task.n_states for s2 in dist)


def test_some_transitions_are_stochastic(task):
    # pouring is a macro-action of geometric duration: T must put mass on two successors
    assert (task.p_finish[:, POUR] > 0).sum() > 1000


def test_recipe_order_is_enforced(task):
    lm = task.landmark_cell
    # waiting at a cooking station without ingredients cooks nothing
    for s in states_where(task, human_cell=lm["L1"], human_progress=NEED_INGREDIENTS)[:50]:
        assert task.stage(task.next_state[s, WAIT, WAIT, 0]) == NEED_INGREDIENTS
    # with ingredients, a wait at L1 cooks at L1, at L2 at L2
    for s in states_where(task, human_cell=lm["L1"], human_progress=HAVE_INGREDIENTS)[:50]:
        assert task.stage(task.next_state[s, WAIT, WAIT, 0]) == COOKED_AT_L1
    for s in states_where(task, human_cell=lm["L2"], human_progress=HAVE_INGREDIENTS)[:50]:
        assert task.stage(task.next_state[s, WAIT, WAIT, 0]) == COOKED_AT_L2
    # a sandwich cooked at L1 cannot be wrapped at L4, nor one cooked at L2 at L3
    for s in states_where(task, human_cell=lm["L4"], human_progress=COOKED_AT_L1)[:50]:
        assert task.stage(task.next_state[s, WAIT, WAIT, 0]) == COOKED_AT_L1
    for s in states_where(task, human_cell=lm["L3"], human_progress=COOKED_AT_L2)[:50]:
        assert task.stage(task.next_state[s, WAIT, WAIT, 0]) == COOKED_AT_L2
    # wrapping at the right station finishes the sandwich
    for s in states_where(task, human_cell=lm["L3"], human_progress=COOKED_AT_L1)[:50]:
        s2 = task.next_state[s, WAIT, WAIT, 0]
        assert task.sandwiches_done(s2) == 1 and task.stage(s2) == NEED_INGREDIENTS
    # moving never advances the recipe
    prog = task.human_progress
    for a_h in range(1, 5):
        assert np.all(prog[task.next_state[:, a_h, WAIT, 0]] == prog)


def test_no_two_agents_at_one_cell_in_any_reachable_state(task):
    rxy = task.robot_pos_xy[task.robot_pos]
    hx, hy = task.human_xy(np.arange(task.n_states))
    assert not np.any((rxy[:, 0] == hx) & (rxy[:, 1] == hy))


def test_a_pour_never_runs_with_the_human_at_that_landmark(task):
    at = task.robot_at_landmark(np.arange(task.n_states))
    for k in range(4):
        human_there = task.human_cell == task.landmark_cell[f"L{k + 1}"]
        assert not np.any(human_there & (at == k))


def test_safety_stop_holds_the_robot(task):
    stopped = np.argwhere(task.safety_stop)
    assert len(stopped) > 1000
    s, a_r = stopped[:, 0], stopped[:, 1]
    for a_h in range(5):
        for o in (0, 1):
            s2 = task.next_state[s, a_h, a_r, o]
            assert np.all(task.robot_pos[s2] == task.robot_pos[s])
            assert np.all(task.cups_mask[s2] == task.cups_mask[s])
            assert np.all(task.pitcher[s2] == task.pitcher[s])
    # and it is triggered by the human inside the safety radius of the end effector
    rxy = task.robot_pos_xy[task.robot_pos[s]]
    hx, hy = task.human_xy(s)
    near_now = np.abs(hx - rxy[:, 0]) + np.abs(hy - rxy[:, 1]) <= task.params.safety_radius
    assert near_now.mean() > 0.3  # the rest: the robot's *next* cell is inside the radius


def test_collision_penalty_and_the_hand_stays(task):
    hits = np.argwhere(task.collision)
    assert len(hits) > 0
    s, a_h, a_r = hits[:, 0], hits[:, 1], hits[:, 2]
    assert np.all(
        task.reward[s, a_h, a_r] == task.params.step_reward + task.params.collision_penalty
    )
    assert np.all(task.human_cell[task.next_state[s, a_h, a_r, 0]] == task.human_cell[s])


def test_reward_is_minus_one_per_step_until_done_and_done_is_absorbing(task):
    done = np.flatnonzero(task.done)
    assert done.size > 0
    assert np.all(task.reward[done] == 0)
    assert np.all(task.next_state[done] == done[:, None, None, None])
    live = ~task.done
    assert np.all(
        (task.reward[live] == -1) | (task.reward[live] == -1 + task.params.collision_penalty)
    )


def test_pitcher_needs_a_refill_to_fill_four_cups(task):
    # from the start the pitcher holds two cups: no state with 3+ cups filled and no refill is reachable
    filled = np.array([bin(m).count("1") for m in range(16)])[task.cups_mask]
    assert task.pitcher[task.start] == 2
    assert np.all(task.pitcher + filled <= 4)
    assert not np.any((filled >= 3) & (task.pitcher == 2))


def test_robot_motion_progress_goes_through_waypoints(task):
    s = task.start  # robot at home
    path = [task.describe(s)["robot"]["config"]]
    for _ in range(5):
        s = int(task.next_state[s, WAIT, GO_CUP + 2, 0])
        path.append(task.describe(s)["robot"]["config"])
    assert path[:3] == ["home", "to-L3-1/2", "L3"] and path[-1] == "L3"
    s = int(task.next_state[s, WAIT, GO_REFILL, 0])
    assert task.describe(s)["robot"]["config"] == "to-L3-1/2"  # retracts before heading elsewhere


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_random_joint_play_keeps_invariants(seed):
    task = KitchenTask.build(TaskParams())
    rng = np.random.default_rng(seed)
    s = np.full(64, task.start)
    prog_before = task.human_progress[s]
    for _ in range(200):
        a_h = rng.integers(0, 5, s.size)
        a_r = rng.integers(0, 7, s.size)
        s2 = task.sample_next(s, a_h, a_r, rng.random(s.size))
        # progress and cups only ever increase; at most one activity per step
        assert np.all(task.human_progress[s2] >= task.human_progress[s])
        assert np.all(task.human_progress[s2] - task.human_progress[s] <= 1 + 2)
        assert np.all((task.cups_mask[s2] & task.cups_mask[s]) == task.cups_mask[s])
        s = s2
    assert np.all(task.human_progress[s] >= prog_before)


def test_bad_task_params_are_refused():
    with pytest.raises(ValueError):
        KitchenTask(
            TaskParams(
                landmarks=(
                    ("L1", (9, 9)),
                    ("L2", (4, 1)),
                    ("L3", (0, 2)),
                    ("L4", (4, 2)),
                    ("L5", (2, 0)),
                    ("L6", (2, 2)),
                )
            )
        )


def test_the_arm_goes_home_once_every_cup_is_full(task):
    """Its work done, `wait` retracts the arm toward home; parked at its last cup it would keep her
    from wrapping there for ever."""
    from planner.kitchen.task import WAIT

    rp = task.robot_pos
    at_l4 = rp == task.target_first_pos[3] + task.path_len[3] - 1
    clear = ~task.safety_stop[:, WAIT] & ~task.done  # she is not in its way; not the end
    for full, moves in ((task.cups_mask == 15, True), (task.cups_mask == 0b0111, False)):
        s = np.flatnonzero(full & at_l4 & clear)
        assert s.size
        s2 = task.next_state[s, 0, WAIT, 0]
        assert np.all((task.robot_pos[s2] != rp[s]) == moves)


def test_greedy_action_is_legal_in_every_state(task):
    """The default policy of the planner (and the greedy robot) only takes legal actions: it
    once sent the arm to the refill with every cup full and the pitcher empty."""
    states = np.arange(task.n_states)
    illegal = ~task.legal_robot[states, task.greedy_action]
    assert int(illegal.sum()) == 0, (
        f"{int(illegal.sum())} states, e.g. {task.describe(int(np.flatnonzero(illegal)[0]))}"
    )
