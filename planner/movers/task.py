"""The Movers task MMDP: two movers carry three heavy boxes to a truck, the robot the second one.

The task is the Unhelkar lab's "Movers" box-push domain (Seo & Unhelkar, "Semi-Supervised
Imitation Learning of Team Policies from Suboptimal Demonstrations", IJCAI 2022, BTIL; and the
lab's Team Markov Model work). Implemented here from its published rules, no code copied:

- the map is MAP_MOVERS of `domains/ai_coach_domain/box_push_v2/maps.py` in the public
  repository liubaoryol/ai_coach (the lab's ai-coach code, which BTIL's experiments import as
  `ai_coach_domain.box_push_v2.maps`): a 7 x 7 grid, agent 1 starts at (2, 3), agent 2 at
  (4, 3), boxes at (0, 0), (2, 6), (6, 6), each needing 2 agents ("box_types" 2), the goal (the
  truck) at (3, 3), eleven wall cells (each with a direction, "wall_dir", which only says how
  the wall is drawn);
- the rules are `transition_mixed` of `box_push_v2/transition.py` there (with the helpers of
  `box_push/transition.py`), and the event names of unhelkarlab/Team-Markov-Model's
  `TMM/domains/box_push/define.py` (up, down, left, right, stay, hold; hold is also unhold).

The rules, for boxes that need both agents (all three here). Coordinates are (x, y) with y
growing downward, as the lab's: "up" is y - 1.
- An agent moves one cell a step; a wall or the grid's edge stops it. An agent that carries
  nothing cannot enter the truck's cell and walks over boxes; two agents may share a cell.
- Pick up: both agents on a box's cell choose `hold` on the same step. One agent alone cannot
  pick a heavy box up (its `hold` is a stay).
- Carrying, both agents are on one cell and move together: the same move moves them; opposite
  moves, or both staying, keep them; any other pair (one moves, the other stays or holds, or
  two perpendicular moves) is a lottery, 1/2 each way (the lab's 0.5): one's move or the
  other's. A box still at its place blocks a carrying team; the truck does not.
- Drop: both `hold` on the same step. At the truck the box is loaded and both agents are sent
  back to their start cells (the lab's respawn); at the box's own place it is put back;
  anywhere else nothing happens (the drop fails).
- The task ends when all three boxes are on the truck. Reward -1 per step until then.

Here agent 1 is the person and agent 2 the robot. Her latent state x_H is what she is going
for: one of the three boxes, or the truck while she carries (the lab's latent states
("pickup", k) and ("goal", 0); its ("origin", 0), putting a box back, is no subgoal here).

Every state is an integer. The model is enumerated once over the product of the factors (her
cell, the robot's cell, each box's status) and kept where reachable from the start:

    next_state[s, a_H, a_R, o]   o = 1: the carry lottery went the robot's way (or 0 if none)
    p_lottery[s, a_H, a_R]       probability of o = 1 (0.5 where the two outcomes differ, else 0)
    reward[s, a_H, a_R]          -1 per step until done, 0 once done (absorbing)
    legal_robot[s, a_R]          the robot's actions that can change something
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

# --- names -------------------------------------------------------------------------------------

ACTIONS = ("stay", "up", "down", "left", "right", "hold")  # both agents'; hold is also unhold
STAY, UP, DOWN, LEFT, RIGHT, HOLD = range(len(ACTIONS))
MOVES = np.array([(0, 0), (0, -1), (0, 1), (-1, 0), (1, 0), (0, 0)], dtype=np.int64)
OPPOSITE = {UP: DOWN, DOWN: UP, LEFT: RIGHT, RIGHT: LEFT}
N_ACTIONS = len(ACTIONS)
AT_PLACE, CARRIED, ON_TRUCK = 0, 1, 2  # a box's status
BOX_STATUS = ("at-place", "carried", "on-truck")
N_BOXES = 3
BOX_NAMES = ("box-1", "box-2", "box-3")
# x_H: the box she is going for, or the truck while she carries one
SUBGOALS = (*BOX_NAMES, "truck")
TRUCK = N_BOXES  # the subgoal index of the truck
N_SUBGOALS = len(SUBGOALS)


@dataclass(frozen=True)
class MoversParams:
    """The map and the timing (MAP_MOVERS of the lab's box_push_v2/maps.py, module doc)."""

    grid: tuple[int, int] = (7, 7)
    human_start: tuple[int, int] = (2, 3)
    robot_start: tuple[int, int] = (4, 3)
    boxes: tuple[tuple[int, int], ...] = ((0, 0), (2, 6), (6, 6))
    truck: tuple[int, int] = (3, 3)
    walls: tuple[tuple[int, int], ...] = (
        (4, 0),
        (5, 0),
        (6, 0),
        (5, 1),
        (6, 1),
        (2, 2),
        (5, 2),
        (6, 2),
        (4, 4),
        (2, 5),
        (5, 6),
    )
    # how each wall is drawn (the lab's wall_dir: 0 horizontal, 1 vertical); no effect on moves
    wall_dir: tuple[int, ...] = (0, 0, 0, 1, 1, 0, 1, 1, 0, 0, 1)
    # the carry lottery: P(the robot's way) where the two movers' moves disagree (the lab's 0.5)
    lottery: float = 0.5
    step_reward: float = -1.0
    # a step of the grid, in seconds (the live page's 0.3 s, as the kitchen's)
    timestep_s: float = 0.3

    def key(self) -> str:
        return repr(dataclasses.astuple(self))


class MoversTask:
    """The enumerated Movers MMDP. Build with `MoversTask.build(params)` (cached per params)."""

    def __init__(self, params: MoversParams):
        self.params = p = params
        self.nx, self.ny = p.grid
        self.n_cells = self.nx * self.ny
        if len(p.boxes) != N_BOXES:
            raise ValueError(f"Movers has {N_BOXES} boxes, got {len(p.boxes)}")
        if len(p.wall_dir) != len(p.walls):
            raise ValueError("need one wall_dir per wall")
        if not 0.0 < p.lottery < 1.0:
            raise ValueError(f"lottery must be in (0, 1), got {p.lottery}")
        for name, xy in (
            ("human_start", p.human_start),
            ("robot_start", p.robot_start),
            ("truck", p.truck),
            *((f"box {k + 1}", b) for k, b in enumerate(p.boxes)),
        ):
            if not (0 <= xy[0] < self.nx and 0 <= xy[1] < self.ny) or tuple(xy) in p.walls:
                raise ValueError(f"{name} at {xy} is off the grid or in a wall")
        self.wall = np.zeros(self.n_cells, bool)
        for x, y in p.walls:
            self.wall[self.cell(x, y)] = True
        self.truck_cell = self.cell(*p.truck)
        self.box_cell = np.array([self.cell(*b) for b in p.boxes], dtype=np.int64)
        self.human_start_cell = self.cell(*p.human_start)
        self.robot_start_cell = self.cell(*p.robot_start)
        self._neighbour = self._neighbours()
        self._build()

    @staticmethod
    @functools.lru_cache(maxsize=4)
    def build(params: MoversParams | None = None) -> "MoversTask":
        return MoversTask(params or MoversParams())

    def cell(self, x, y):
        return np.asarray(y) * self.nx + np.asarray(x)

    def xy(self, cell) -> tuple[np.ndarray, np.ndarray]:
        cell = np.asarray(cell)
        return cell % self.nx, cell // self.nx

    def _neighbours(self) -> np.ndarray:
        """(n_cells, N_ACTIONS): the cell a move leads to on the bare map (grid and walls), the
        cell itself where it is blocked or the action is no move."""
        c = np.arange(self.n_cells)
        x, y = self.xy(c)
        out = np.repeat(c[:, None], N_ACTIONS, axis=1)
        for a in (UP, DOWN, LEFT, RIGHT):
            tx, ty = x + MOVES[a, 0], y + MOVES[a, 1]
            inside = (tx >= 0) & (tx < self.nx) & (ty >= 0) & (ty < self.ny)
            t = np.where(inside, ty * self.nx + tx, c)
            out[:, a] = np.where(self.wall[t], c, t)
        return out

    def walk_to(self, cell, action):
        """Where an agent carrying nothing gets: the truck's cell is closed to it."""
        t = self._neighbour[cell, action]
        return np.where(t == self.truck_cell, cell, t)

    def carry_to(self, cell, action, status):
        """Where a carrying team gets: a box at its place blocks it (status (..., 3))."""
        t = self._neighbour[cell, action]
        blocked = np.zeros(np.shape(t), bool)
        for k in range(N_BOXES):
            blocked |= (t == self.box_cell[k]) & (status[..., k] == AT_PLACE)
        return np.where(blocked, cell, t)

    # --- enumeration ---------------------------------------------------------------------------

    def _factor_sizes(self):
        return (self.n_cells, self.n_cells) + (len(BOX_STATUS),) * N_BOXES

    def _encode(self, h, r, status):
        return np.ravel_multi_index(
            (h, r, *(status[..., k] for k in range(N_BOXES))), self._factor_sizes()
        )

    def _build(self):
        sizes = self._factor_sizes()
        n_prod = int(np.prod(sizes))
        h, r, *b = np.unravel_index(np.arange(n_prod), sizes)
        status = np.stack(b, axis=-1)
        nxt, p1 = self._dynamics(h, r, status)
        start = int(self._encode(self.human_start_cell, self.robot_start_cell, np.zeros(3, int)))
        reach = np.zeros(n_prod, bool)
        reach[start] = True
        frontier = np.array([start])
        while frontier.size:
            succ = np.unique(nxt[frontier].ravel())
            new = succ[~reach[succ]]
            reach[new] = True
            frontier = new
        ids = np.flatnonzero(reach)
        remap = np.full(n_prod, -1, dtype=np.int64)
        remap[ids] = np.arange(ids.size)
        self.n_states = int(ids.size)
        self.prod_ids = ids
        self.next_state = remap[nxt[ids]].astype(np.int32)
        self.p_lottery = p1[ids]
        self.human_cell = h[ids].astype(np.int64)
        self.robot_cell = r[ids].astype(np.int64)
        self.box_status = status[ids].astype(np.int64)
        self.done = np.all(self.box_status == ON_TRUCK, axis=1)
        self.carrying = np.any(self.box_status == CARRIED, axis=1)
        self.carried_box = np.where(
            self.carrying, np.argmax(self.box_status == CARRIED, axis=1), -1
        )
        # boxes at their place, as a 3-bit mask (bit k: box k)
        self.at_place_mask = ((self.box_status == AT_PLACE) * (1 << np.arange(N_BOXES))).sum(1)
        self.reward = np.where(self.done, 0.0, self.params.step_reward)[:, None, None] * np.ones(
            (1, N_ACTIONS, N_ACTIONS)
        )
        self.start = int(remap[start])
        self.legal_robot = self._legal_robot()
        for arr in (
            self.next_state,
            self.p_lottery,
            self.human_cell,
            self.robot_cell,
            self.box_status,
            self.done,
            self.carrying,
            self.carried_box,
            self.at_place_mask,
            self.reward,
            self.legal_robot,
        ):
            arr.setflags(write=False)

    def _dynamics(self, h, r, status):
        """T over the whole product space, vectorised: (next (n, A, A, 2), P(o = 1) (n, A, A))."""
        p = self.params
        n = h.size
        nxt = np.empty((n, N_ACTIONS, N_ACTIONS, 2), dtype=np.int64)
        p1 = np.zeros((n, N_ACTIONS, N_ACTIONS))
        own = self._encode(h, r, status)
        done = np.all(status == ON_TRUCK, axis=1)
        carrying = np.any(status == CARRIED, axis=1)
        k_carried = np.argmax(status == CARRIED, axis=1)
        together = h == r
        # the box at her cell that a pick-up would lift (-1: none)
        box_here = np.full(n, -1)
        for k in range(N_BOXES):
            box_here = np.where((status[:, k] == AT_PLACE) & (h == self.box_cell[k]), k, box_here)
        for a_h in range(N_ACTIONS):
            for a_r in range(N_ACTIONS):
                both_hold = a_h == HOLD and a_r == HOLD
                # carrying nothing: each walks (a hold alone is a stay), or both lift a box
                h_free = h if a_h == HOLD else self.walk_to(h, a_h)
                r_free = r if a_r == HOLD else self.walk_to(r, a_r)
                st_free = status.copy()
                lift = together & (box_here >= 0) & both_hold
                if both_hold:
                    rows = np.flatnonzero(lift)
                    st_free[rows, box_here[rows]] = CARRIED
                    h_free = np.where(lift, h, h_free)
                    r_free = np.where(lift, r, r_free)
                free = [self._encode(h_free, r_free, st_free)] * 2
                # carrying: both hold = drop; otherwise the team moves by the two moves
                c = h
                if both_hold:
                    st_drop = status.copy()
                    rows = np.arange(n)
                    kc = k_carried
                    at_truck = c == self.truck_cell
                    at_own = c == self.box_cell[kc]
                    st_drop[rows, kc] = np.where(
                        at_truck, ON_TRUCK, np.where(at_own, AT_PLACE, CARRIED)
                    )
                    h2 = np.where(at_truck, self.human_start_cell, c)
                    r2 = np.where(at_truck, self.robot_start_cell, c)
                    carry = [self._encode(h2, r2, st_drop)] * 2
                    lottery = np.zeros(n, bool)
                else:
                    if a_h == HOLD or a_r == HOLD:  # one holds: the other's move or no move
                        mover = a_r if a_h == HOLD else a_h
                        first = c
                        second = self.carry_to(c, mover, status)
                    elif OPPOSITE.get(a_h) == a_r or (a_h == STAY and a_r == STAY):
                        first = second = c
                    elif a_h == a_r:
                        first = second = self.carry_to(c, a_h, status)
                    else:  # her move, or the robot's
                        first = self.carry_to(c, a_h, status)
                        second = self.carry_to(c, a_r, status)
                    lottery = first != second
                    carry = [
                        self._encode(first, first, status),
                        self._encode(second, second, status),
                    ]
                for o in range(2):
                    nxt[:, a_h, a_r, o] = np.where(done, own, np.where(carrying, carry[o], free[o]))
                p1[:, a_h, a_r] = np.where(~done & carrying & lottery, p.lottery, 0.0)
        return nxt, p1

    def _legal_robot(self):
        """The robot's actions that can change something (stay is always legal): a move that
        leaves its cell, a hold on a box at its place (a pick-up, with her) or at the truck while
        carrying (the drop). Putting a box back, which the rules allow, is never useful."""
        legal = np.zeros((self.n_states, N_ACTIONS), bool)
        legal[:, STAY] = True
        r, st = self.robot_cell, self.box_status
        for a in (UP, DOWN, LEFT, RIGHT):
            moved = np.where(self.carrying, self.carry_to(r, a, st) != r, self.walk_to(r, a) != r)
            legal[:, a] = moved
        on_box = np.zeros(self.n_states, bool)
        for k in range(N_BOXES):
            on_box |= (st[:, k] == AT_PLACE) & (r == self.box_cell[k])
        legal[:, HOLD] = np.where(self.carrying, r == self.truck_cell, on_box)
        legal[self.done] = np.eye(N_ACTIONS, dtype=bool)[STAY]
        return legal

    # --- distances, the default robot, the optimal team --------------------------------------

    @functools.cached_property
    def walk_distance(self) -> np.ndarray:
        """(n_cells, n_cells): steps from a cell to a cell for an agent carrying nothing (inf:
        unreachable; the truck's cell is never entered)."""
        n = self.n_cells
        d = np.full((n, n), np.inf)
        for src in range(n):
            if self.wall[src]:
                continue
            d[src, src] = 0
            frontier = [src]
            while frontier:
                nxt = []
                for c in frontier:
                    for a in (UP, DOWN, LEFT, RIGHT):
                        t = int(self.walk_to(c, a))
                        if d[src, t] == np.inf:
                            d[src, t] = d[src, c] + 1
                            nxt.append(t)
                frontier = nxt
        d.setflags(write=False)
        return d

    @functools.cached_property
    def carry_distance(self) -> np.ndarray:
        """(8, n_cells): steps a carrying team needs from a cell to the truck, per mask of the
        boxes at their place (they block it; the carried box is not at its place)."""
        n = self.n_cells
        d = np.full((1 << N_BOXES, n), np.inf)
        for mask in range(1 << N_BOXES):
            st = np.array([AT_PLACE if (mask >> k) & 1 else CARRIED for k in range(N_BOXES)])
            d[mask, self.truck_cell] = 0
            frontier = [self.truck_cell]
            while frontier:  # backwards: c reaches t by some move
                nxt = []
                for t in frontier:
                    for c in range(n):
                        if d[mask, c] < np.inf or self.wall[c]:
                            continue
                        if any(int(self.carry_to(c, a, st)) == t for a in (UP, DOWN, LEFT, RIGHT)):
                            d[mask, c] = d[mask, t] + 1
                            nxt.append(c)
                frontier = nxt
        d.setflags(write=False)
        return d

    @functools.cached_property
    def default_action(self) -> np.ndarray:
        """Per state, the robot of no communication (the planner's default policy, the robot of
        the demonstrations): carrying, it takes the first move (stay, up, down, left, right
        order) along a shortest carry to the truck and drops there; otherwise it goes for the
        box at its place nearest to her (the box she is likeliest going for, ties by index) and
        holds on it until she holds too."""
        n = self.n_states
        act = np.full(n, STAY, dtype=np.int64)
        h, r = self.human_cell, self.robot_cell
        wd = self.walk_distance
        # target: the box at its place nearest to her
        best = np.full(n, np.inf)
        target = np.full(n, -1)
        for k in range(N_BOXES):
            d = np.where(self.box_status[:, k] == AT_PLACE, wd[h, self.box_cell[k]], np.inf)
            better = d < best
            target = np.where(better, k, target)
            best = np.where(better, d, best)
        tcell = self.box_cell[np.maximum(target, 0)]
        here = wd[r, tcell]
        chosen = np.zeros(n, bool)
        for a in (UP, DOWN, LEFT, RIGHT):
            closer = ~chosen & (wd[self.walk_to(r, a), tcell] < here)
            act = np.where(closer, a, act)
            chosen |= closer
        act = np.where((target >= 0) & (r == tcell), HOLD, act)
        # carrying: toward the truck
        cd = self.carry_distance[self.at_place_mask]  # (n, n_cells)
        rows = np.arange(n)
        here_c = cd[rows, r]
        chosen_c = np.zeros(n, bool)
        act_c = np.full(n, STAY, dtype=np.int64)
        for a in (UP, DOWN, LEFT, RIGHT):
            t = self.carry_to(r, a, self.box_status)
            closer = ~chosen_c & (cd[rows, t] < here_c)
            act_c = np.where(closer, a, act_c)
            chosen_c |= closer
        act_c = np.where(r == self.truck_cell, HOLD, act_c)
        act = np.where(self.carrying, act_c, act)
        act[self.done] = STAY
        act.setflags(write=False)
        return act

    @functools.cached_property
    def steps_to_go(self) -> np.ndarray:
        """(n_states,): the fewest steps to the end from each state over every joint action and
        every lottery outcome (BFS over the joint MMDP backwards from the end). Its negative is an
        upper bound on the value of any robot with any person."""
        d = np.where(self.done, 0.0, np.inf)
        possible = np.ones(self.next_state.shape, bool)
        possible[..., 1] = self.p_lottery > 0
        possible[..., 0] = self.p_lottery < 1
        succ = np.where(possible, self.next_state, self.next_state[..., :1])
        succ = succ.reshape(self.n_states, -1)
        while True:
            new = np.where(self.done, 0.0, 1.0 + d[succ].min(axis=1))
            if np.array_equal(new, d):
                break
            d = new
        d.setflags(write=False)
        return d

    # --- queries of the trial loop, the models and the logs ----------------------------------

    def sample_next(self, s, a_h, a_r, u) -> np.ndarray:
        """Batched transition with one uniform per state: s' ~ T(.|s, a_H, a_R)."""
        o = (np.asarray(u) < self.p_lottery[s, a_h, a_r]).astype(np.int64)
        return self.next_state[s, a_h, a_r, o]

    def transition(self, s: int, a_h: int, a_r: int) -> dict[int, float]:
        """T(.|s, a) as a dict {s': probability}."""
        p1 = float(self.p_lottery[s, a_h, a_r])
        out: dict[int, float] = {}
        for o, pr in ((0, 1.0 - p1), (1, p1)):
            if pr > 0:
                s2 = int(self.next_state[s, a_h, a_r, o])
                out[s2] = out.get(s2, 0.0) + pr
        return out

    @functools.cached_property
    def picked_up(self) -> np.ndarray:
        """(s, a_H, a_R, o) shaped like next_state: the box lifted in that step, else -1 (what a
        committed inform and a pending command are settled by)."""
        before = self.box_status[:, None, None, None, :]
        after = self.box_status[self.next_state]
        lifted = (before == AT_PLACE) & (after == CARRIED)
        out = np.where(lifted.any(-1), np.argmax(lifted, axis=-1), -1).astype(np.int8)
        out.setflags(write=False)
        return out

    def subgoal_cell(self, subgoal: int) -> int:
        return int(self.truck_cell if subgoal == TRUCK else self.box_cell[subgoal])

    def state_of(self, human_xy, robot_xy, status) -> int:
        """The state index of (her cell, the robot's cell, the boxes' statuses), or ValueError."""
        prod = int(self._encode(self.cell(*human_xy), self.cell(*robot_xy), np.asarray(status)))
        i = np.searchsorted(self.prod_ids, prod)
        if i >= self.n_states or self.prod_ids[i] != prod:
            raise ValueError(f"not a reachable state: {human_xy}, {robot_xy}, {list(status)}")
        return int(i)

    def describe(self, s: int) -> dict:
        """The task state as a log's `state` record."""
        s = int(s)
        hx, hy = self.xy(self.human_cell[s])
        rx, ry = self.xy(self.robot_cell[s])
        return {
            "index": s,
            "human_cell": [int(hx), int(hy)],
            "robot_cell": [int(rx), int(ry)],
            "boxes": [BOX_STATUS[int(v)] for v in self.box_status[s]],
            "done": bool(self.done[s]),
        }

    def info(self) -> dict:
        """The log metadata's `task` record: the domain's name (which picks the log's scene and
        readers) and the map, so that a log is drawn and replayed without rebuilding the MMDP."""
        p = self.params
        return {
            "domain": "movers",
            "mmdp_states": self.n_states,
            "human_actions": N_ACTIONS,
            "robot_actions": N_ACTIONS,
            "grid": list(p.grid),
            "human_start": list(p.human_start),
            "robot_start": list(p.robot_start),
            "boxes": [list(b) for b in p.boxes],
            "truck": list(p.truck),
            "walls": [list(w) for w in p.walls],
            "lottery": p.lottery,
            "timestep_s": p.timestep_s,
        }
