"""The Movers MMDP (planner.movers.task): the lab's rules, reachability, legality, the optimum."""

import numpy as np
import pytest

from planner.movers.task import (
    AT_PLACE,
    CARRIED,
    DOWN,
    HOLD,
    LEFT,
    N_ACTIONS,
    ON_TRUCK,
    RIGHT,
    STAY,
    UP,
    MoversParams,
    MoversTask,
)


@pytest.fixture(scope="module")
def task():
    return MoversTask.build()


def moves(text: str) -> list[int]:
    return [{"S": STAY, "U": UP, "D": DOWN, "L": LEFT, "R": RIGHT, "H": HOLD}[c] for c in text]


# A joint plan written by hand from the map (not from the model): for each box, her walk and
# the robot's walk to it (the one who arrives first waits), the lift, the carry to the truck
# along a shortest path around the walls, the drop (which sends both back to their starts).
# Box 1 (0,0): she walks 5, the robot 7 around the truck; carry 6.   7 + 1 + 6 + 1 = 15
# Box 2 (2,6): she walks 5 around the wall (2,5), the robot 7; carry 4.  7 + 1 + 4 + 1 = 13
# Box 3 (6,6): she walks 7, the robot 5; carry 6.                    7 + 1 + 6 + 1 = 15
HER = "LLUUUSS" + "H" + "RRRDDD" + "H" + "LDDDRSS" + "H" + "RUUU" + "H"
HER += "DRDRRRD" + "H" + "ULLLUU" + "H"
ROBOT = "ULULLLU" + "H" + "RRRDDD" + "H" + "RDDLLDL" + "H" + "RUUU" + "H"
ROBOT += "RDDRDSS" + "H" + "ULLLUU" + "H"
HAND_PLAN_STEPS = 43


def test_the_map_is_the_labs(task):
    p = task.params
    assert p.grid == (7, 7) and p.human_start == (2, 3) and p.robot_start == (4, 3)
    assert p.boxes == ((0, 0), (2, 6), (6, 6)) and p.truck == (3, 3) and len(p.walls) == 11
    assert task.describe(task.start)["boxes"] == ["at-place"] * 3


def test_a_hand_written_joint_plan_is_optimal(task):
    assert len(HER) == len(ROBOT) == HAND_PLAN_STEPS
    s = task.start
    for t, (a_h, a_r) in enumerate(zip(moves(HER), moves(ROBOT))):
        assert not task.done[s], f"done early, at step {t}"
        assert task.p_lottery[s, a_h, a_r] == 0  # the plan never leaves anything to the lottery
        s = int(task.next_state[s, a_h, a_r, 0])
    assert task.done[s]
    # the BFS over the joint MMDP finds no shorter plan
    assert task.steps_to_go[task.start] == HAND_PLAN_STEPS


def test_every_state_can_still_finish(task):
    assert np.isfinite(task.steps_to_go).all()
    assert task.done.sum() == 1  # both back at their starts, every box on the truck
    assert (task.steps_to_go[task.next_state[..., 0]] >= task.steps_to_go[:, None, None] - 1).all()


def test_one_agent_cannot_lift_or_move_a_heavy_box(task):
    # the robot walks to box 3 alone and holds; she stays at her start
    s = task.start
    for a in moves("RDDRD"):
        s = int(task.next_state[s, STAY, a, 0])
    assert tuple(task.describe(s)["robot_cell"]) == (6, 6)
    s2 = int(task.next_state[s, STAY, HOLD, 0])
    assert s2 == s and task.box_status[s2, 2] == AT_PLACE
    # over the whole model: a step in which she does not hold never lifts a box
    for a_h in range(N_ACTIONS):
        if a_h == HOLD:
            continue
        lifted = task.picked_up[:, a_h] >= 0
        assert not lifted.any()
    lifted_by_robot_alone = task.picked_up[:, :, STAY] >= 0
    assert not lifted_by_robot_alone.any()


def test_a_carried_box_moves_with_both_and_a_disagreement_is_a_lottery(task):
    s = task.start
    for a_h, a_r in zip(moves("DRDRRRDH"), moves("RDDRDSSH")):
        s = int(task.next_state[s, a_h, a_r, 0])
    assert task.box_status[s, 2] == CARRIED
    here = task.describe(s)["human_cell"]
    assert here == task.describe(s)["robot_cell"] == [6, 6]
    up = int(task.next_state[s, UP, UP, 0])
    assert task.describe(up)["human_cell"] == [6, 5] == task.describe(up)["robot_cell"]
    # opposite moves: nowhere (down is the wall's edge here, so try from one cell up)
    assert int(task.next_state[up, UP, DOWN, 0]) == up and task.p_lottery[up, UP, DOWN] == 0
    # she moves, the robot stays: half the time her way, half the time nowhere
    assert task.p_lottery[up, LEFT, STAY] == 0.5
    outcomes = {
        tuple(task.describe(int(task.next_state[up, LEFT, STAY, o]))["human_cell"])
        for o in range(2)
    }
    assert outcomes == {(5, 5), (6, 5)}
    # every carried state keeps both agents on one cell
    carrying = task.carrying
    assert (task.human_cell[carrying] == task.robot_cell[carrying]).all()


def test_the_truck_is_closed_to_an_empty_agent_and_a_drop_there_respawns(task):
    s = task.start
    assert int(task.next_state[s, RIGHT, LEFT, 0]) == s  # both step toward the truck: blocked
    for a_h, a_r in zip(moves("DRDRRRDH" + "ULLLUU"), moves("RDDRDSSH" + "ULLLUU")):
        s = int(task.next_state[s, a_h, a_r, 0])
    assert task.describe(s)["human_cell"] == [3, 3]
    s2 = int(task.next_state[s, HOLD, HOLD, 0])
    assert task.box_status[s2, 2] == ON_TRUCK
    assert task.describe(s2)["human_cell"] == [2, 3] and task.describe(s2)["robot_cell"] == [4, 3]


def test_legality(task):
    legal = task.legal_robot
    assert legal[:, STAY].all()
    free = ~task.carrying
    r = task.robot_cell
    for a in (UP, DOWN, LEFT, RIGHT):
        moved = task.robot_cell[task.next_state[:, STAY, a, 0]] != r
        # carrying nothing, a legal move is one that moves it, whatever she does
        assert np.array_equal(legal[free, a], moved[free])
        # carrying, a legal move moves the team when she makes it too
        both = task.robot_cell[task.next_state[:, a, a, 0]] != r
        assert np.array_equal(legal[~free, a], both[~free])
    # a legal hold lifts a box or loads the truck where she is with it and holds too (on a box
    # without her, it waits for her there)
    holds = np.flatnonzero(legal[:, HOLD] & (task.human_cell == task.robot_cell))
    assert holds.size and (task.next_state[holds, HOLD, HOLD, 0] != holds).all()
    assert legal[task.done].sum() == task.done.sum()  # only stay once done


def test_default_robot_finishes_with_a_person_who_goes_for_her_nearest_box(task):
    # she walks to the box at its place nearest to her and holds on it; carrying, she makes the
    # robot's move: the default robot, which goes for the box nearest to her, joins her
    wd = task.walk_distance
    s, steps = task.start, 0
    while not task.done[s] and steps < 500:
        a_r = int(task.default_action[s])
        h = int(task.human_cell[s])
        if task.carrying[s]:
            a_h = a_r
        else:
            left = [k for k in range(3) if task.box_status[s, k] == AT_PLACE]
            goal = int(task.box_cell[min(left, key=lambda k: (wd[h, task.box_cell[k]], k))])
            closer = [
                a for a in (UP, DOWN, LEFT, RIGHT) if wd[task.walk_to(h, a), goal] < wd[h, goal]
            ]
            a_h = HOLD if h == goal else closer[0]
        s = int(task.next_state[s, a_h, a_r, 0])
        steps += 1
    assert task.done[s]
    assert HAND_PLAN_STEPS <= steps <= HAND_PLAN_STEPS + 6, steps


def test_bad_params_are_refused():
    with pytest.raises(ValueError, match="wall"):
        MoversTask(MoversParams(truck=(4, 0)))
    with pytest.raises(ValueError, match="lottery"):
        MoversTask(MoversParams(lottery=1.0))
