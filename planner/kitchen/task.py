"""The kitchen task MMDP of Sec. 3: meal preparation in a shared workspace.

The human's hand moves on a 2-D grid and makes sandwiches (pantry L5 -> cook at L1 or L2 -> wrap at
L3 after L1 or at L4 after L2); the robot arm moves in joint space between its home, the four cups
(one at each of L1-L4) and the juice refill L6, and pours. Four meals = four sandwiches + four cups.

Every state is an integer. The model is built once, by enumerating the product of the factors
with numpy and keeping the states reachable from the start, into tables that the planner's hot
path indexes:

    next_state[s, a_H, a_R, o]   o = 0: the robot's pour/refill does not finish this step, 1: it does
    p_finish[s, a_R]             probability of o = 1 (0 when the robot is not pouring)
    reward[s, a_H, a_R]          -1 per step until done, plus the collision penalty
    collision[s, a_H, a_R], safety_stop[s, a_R], legal_robot[s, a_R]

Modelling choices the paper leaves open (said here, since the paper does not):
- A pour (and a refill) is a macro-action whose duration is geometric: each step of `pour` at an
  unfilled cup finishes it with probability 1/pour_mean_steps. This is the MMDP's stochasticity
  and keeps the robot factor small (no progress counter).
- A human activity (collect, cook, wrap) is completed by one `wait` at the right landmark; how long
  the human then stays there is her behaviour (the human model), not the task's.
- The robot's joint-space path to each target runs through a fixed sequence of waypoints from its
  home; its motion progress is the waypoint index. Moving between two targets retracts through home.
- Once every cup is full the arm's work is done and `wait` retracts it home, out of her way.
- Safety: the robot holds (safety stop) while the human's hand is within `safety_radius` (Manhattan,
  in cells) of the end effector's current or next cell. A human stepping into the end effector's
  cell is a collision: penalty, and the hand stays where it was. So two agents never occupy one
  landmark, and a pour at L_k never runs while the human is at L_k.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

# --- names -------------------------------------------------------------------------------------

LANDMARKS = ("L1", "L2", "L3", "L4", "L5", "L6")
L1, L2, L3, L4, L5, L6 = range(len(LANDMARKS))  # landmark indices, everywhere in the package
HUMAN_ACTIONS = ("wait", "up", "down", "left", "right")
HUMAN_WAIT, HUMAN_UP, HUMAN_DOWN, HUMAN_LEFT, HUMAN_RIGHT = range(len(HUMAN_ACTIONS))
HUMAN_MOVES = np.array([(0, 0), (0, 1), (0, -1), (-1, 0), (1, 0)], dtype=np.int64)
ROBOT_ACTIONS = ("wait", "go-cup-L1", "go-cup-L2", "go-cup-L3", "go-cup-L4", "go-refill-L6", "pour")
WAIT, GO_CUP, GO_REFILL, POUR = 0, 1, 5, 6  # GO_CUP + k for the cup at landmark k in L1..L4
N_MEALS = 4
N_CUPS = 4  # one cup of juice per sandwich, at L1-L4
ALL_CUPS = (1 << N_CUPS) - 1  # the cups_mask once every cup is full
# The robot's targets, in the order of its positions: the four cups, then the refill station.
ROBOT_TARGETS = ("L1", "L2", "L3", "L4", "L6")
REFILL_TARGET = ROBOT_TARGETS.index("L6")
ROBOT_TARGET_LANDMARK = tuple(LANDMARKS.index(name) for name in ROBOT_TARGETS)
# human stage within one sandwich
NEED_INGREDIENTS, HAVE_INGREDIENTS, COOKED_AT_L1, COOKED_AT_L2 = 0, 1, 2, 3
STAGE_NAMES = ("need-ingredients", "have-ingredients", "cooked-at-L1", "cooked-at-L2")
N_PROGRESS = 4 * N_MEALS + 1  # done * 4 + stage, and 16 = all sandwiches done


@dataclass(frozen=True)
class TaskParams:
    """Everything that defines the kitchen. Cells are (x, y); y grows away from the human."""

    grid: tuple[int, int] = (5, 3)
    landmarks: tuple[tuple[str, tuple[int, int]], ...] = (
        ("L1", (0, 1)),
        ("L2", (4, 1)),
        ("L3", (0, 2)),
        ("L4", (4, 2)),
        ("L5", (2, 0)),
        ("L6", (2, 2)),
    )
    # end-effector cell at home and at each waypoint from home to a target (last = the target)
    robot_home: tuple[int, int] = (2, 3)
    robot_paths: tuple[tuple[str, tuple[tuple[int, int], ...]], ...] = (
        ("L1", ((1, 2), (0, 1))),
        ("L2", ((3, 2), (4, 1))),
        ("L3", ((1, 3), (0, 2))),
        ("L4", ((3, 3), (4, 2))),
        ("L6", ((2, 2),)),
    )
    # A UR10 pouring a cup takes seconds, not a step: 24 steps = 7.2 s. With a pour of 8 steps the
    # arm finished its work long before the human and no message could save a step (the Silent
    # robot came within 2.3 steps of her own pace); at 24 the arm's work and hers overlap, as in
    # the paper, whose Silent trials took 95 s.
    pour_mean_steps: float = 24.0
    refill_mean_steps: float = 24.0
    pitcher_capacity: int = 2  # cups per fill: with four cups the pitcher is refilled at least once
    safety_radius: int = 1
    # The arm's speed: steps it takes per waypoint of its path (each waypoint is held that many
    # steps, so that home to a cup, two waypoints, takes 2 * steps_per_waypoint steps). 1: the
    # arm reaches a cup in 0.6 s. The paper gives no distances or speeds (a UR10's joints reach
    # 120-180 deg/s, a collaborative setting runs far below that), so a protocol's value is an
    # assumption it must say.
    steps_per_waypoint: int = 1
    collision_penalty: float = -10.0
    step_reward: float = -1.0
    timestep_s: float = 0.3

    def key(self) -> str:
        """A stable text of the parameters, for cache keys and log metadata."""
        return repr(dataclasses.astuple(self))


# --- the model ---------------------------------------------------------------------------------


class KitchenTask:
    """The enumerated kitchen MMDP. Build with `KitchenTask.build(params)` (cached per params)."""

    def __init__(self, params: TaskParams):
        self.params = params
        p = params
        self.nx, self.ny = p.grid
        self.n_cells = self.nx * self.ny
        self.landmarks = dict(p.landmarks)
        if not (isinstance(p.steps_per_waypoint, int) and p.steps_per_waypoint >= 1):
            raise ValueError(
                f"steps_per_waypoint must be an integer >= 1, got {p.steps_per_waypoint}"
            )
        # the arm's slower motion: each waypoint repeated, one step per repetition
        self.robot_paths = {
            name: tuple(xy for xy in path for _ in range(p.steps_per_waypoint))
            for name, path in dict(p.robot_paths).items()
        }
        if set(self.landmarks) != set(LANDMARKS) or set(self.robot_paths) != set(ROBOT_TARGETS):
            raise ValueError("need landmarks L1-L6 and robot paths to L1-L4 and L6")
        self.landmark_cell = {k: self._cell(*v) for k, v in self.landmarks.items()}
        for name, (x, y) in self.landmarks.items():
            if not (0 <= x < self.nx and 0 <= y < self.ny):
                raise ValueError(f"landmark {name} at {(x, y)} is outside the grid {p.grid}")
        # robot positions: 0 = home, then each target's waypoints in order
        self.robot_targets = ROBOT_TARGETS
        pos_xy = [p.robot_home]
        pos_target, pos_index = [-1], [-1]
        self.target_first_pos = []
        for t, name in enumerate(self.robot_targets):
            self.target_first_pos.append(len(pos_xy))
            for i, xy in enumerate(self.robot_paths[name]):
                pos_xy.append(xy)
                pos_target.append(t)
                pos_index.append(i)
        self.robot_pos_xy = np.array(pos_xy, dtype=np.int64)
        self.robot_pos_target = np.array(pos_target, dtype=np.int64)  # -1 at home
        self.robot_pos_index = np.array(pos_index, dtype=np.int64)
        self.path_len = np.array(
            [len(self.robot_paths[n]) for n in self.robot_targets], dtype=np.int64
        )
        self.n_robot_pos = len(pos_xy)
        self.robot_pos_names = ["home"] + [
            f"{n}"
            if i == len(self.robot_paths[n]) - 1
            else f"to-{n}-{i + 1}/{len(self.robot_paths[n])}"
            for n in self.robot_targets
            for i in range(len(self.robot_paths[n]))
        ]
        self._build()

    @staticmethod
    @functools.lru_cache(maxsize=8)
    def build(params: TaskParams | None = None) -> "KitchenTask":
        return KitchenTask(params or TaskParams())

    def _cell(self, x, y):
        return y * self.nx + x

    # product-space factors: human cell, human progress, robot position, cups mask, pitcher level
    def _factor_sizes(self):
        return (self.n_cells, N_PROGRESS, self.n_robot_pos, 16, self.params.pitcher_capacity + 1)

    def _build(self):
        p = self.params
        sizes = self._factor_sizes()
        n_prod = int(np.prod(sizes))
        cell, prog, rpos, mask, level = np.unravel_index(np.arange(n_prod), sizes)
        nxt, finishes, coll, stop = self._dynamics(cell, prog, rpos, mask, level)
        # nxt: (n_prod, nA_H, nA_R, 2) product indices
        start = self._start_product()
        reach = np.zeros(n_prod, dtype=bool)
        reach[start] = True
        frontier = np.array([start])
        while frontier.size:
            succ = np.unique(nxt[frontier].ravel())
            new = succ[~reach[succ]]
            reach[new] = True
            frontier = new
        prod_ids = np.flatnonzero(reach)
        remap = np.full(n_prod, -1, dtype=np.int64)
        remap[prod_ids] = np.arange(prod_ids.size)
        self.n_states = int(prod_ids.size)
        self.prod_ids = prod_ids
        self.next_state = remap[nxt[prod_ids]].astype(np.int32)
        self.p_finish = finishes[prod_ids].astype(np.float64)
        self.collision = coll[prod_ids]
        self.safety_stop = stop[prod_ids]
        # factor arrays per state, for features and logging
        self.human_cell = cell[prod_ids].astype(np.int64)
        self.human_progress = prog[prod_ids].astype(np.int64)
        self.robot_pos = rpos[prod_ids].astype(np.int64)
        self.cups_mask = mask[prod_ids].astype(np.int64)
        self.pitcher = level[prod_ids].astype(np.int64)
        self.done = (self.human_progress == 4 * N_MEALS) & (self.cups_mask == ALL_CUPS)
        self.stage_of = np.where(self.human_progress >= 4 * N_MEALS, -1, self.human_progress % 4)
        self.reward = np.where(
            self.done[:, None, None], 0.0, p.step_reward + p.collision_penalty * self.collision
        )
        self.legal_robot = self._legal_robot()
        self.start = int(remap[start])
        for arr in (
            self.next_state,
            self.p_finish,
            self.collision,
            self.safety_stop,
            self.reward,
            self.legal_robot,
            self.human_cell,
            self.human_progress,
            self.robot_pos,
            self.cups_mask,
            self.pitcher,
            self.done,
            self.stage_of,
        ):
            arr.setflags(write=False)

    def _start_product(self) -> int:
        sizes = self._factor_sizes()
        return int(
            np.ravel_multi_index(
                (self.landmark_cell["L5"], 0, 0, 0, self.params.pitcher_capacity), sizes
            )
        )

    def _robot_step(self, rpos, a_r, work_done=None):
        """Next robot position if it moves: one waypoint toward the target of a_r, through home.
        Where `work_done` (every cup full), `wait` retracts it one waypoint toward home: parked at
        its last cup it would block that landmark for good (a wrap at L4 could never happen)."""
        target = np.where(
            (a_r >= GO_CUP) & (a_r < GO_CUP + N_CUPS),
            a_r - GO_CUP,
            np.where(a_r == GO_REFILL, REFILL_TARGET, -1),
        )
        cur_t = self.robot_pos_target[rpos]
        cur_i = self.robot_pos_index[rpos]
        at_home = cur_t < 0
        on_target_path = (cur_t == target) & (target >= 0)
        first = np.asarray(self.target_first_pos)[np.maximum(target, 0)]
        last = first + self.path_len[np.maximum(target, 0)] - 1
        forward = np.where(on_target_path, np.minimum(rpos + 1, last), first)
        backward = np.where(cur_i == 0, 0, rpos - 1)  # retract toward home
        moved = np.where(at_home, first, np.where(on_target_path, forward, backward))
        out = np.where(target < 0, rpos, moved)
        if work_done is not None:
            out = np.where(work_done & (a_r == WAIT) & ~at_home, backward, out)
        return out

    def _dynamics(self, cell, prog, rpos, mask, level):
        """Vectorised T and collision/safety flags over the whole product space."""
        p = self.params
        n = cell.size
        nah, nar = len(HUMAN_ACTIONS), len(ROBOT_ACTIONS)
        hx, hy = cell % self.nx, cell // self.nx
        sizes = self._factor_sizes()
        nxt = np.empty((n, nah, nar, 2), dtype=np.int64)
        finishes = np.zeros((n, nar))
        coll = np.zeros((n, nah, nar), dtype=bool)
        stop = np.zeros((n, nar), dtype=bool)
        ee = self.robot_pos_xy[rpos]

        def dist(ax, ay, bxy):
            return np.abs(ax - bxy[:, 0]) + np.abs(ay - bxy[:, 1])

        at_cup = np.full(n, -1)
        for k in range(N_CUPS):
            last = self.target_first_pos[k] + self.path_len[k] - 1
            at_cup = np.where(rpos == last, k, at_cup)
        at_refill = rpos == self.target_first_pos[REFILL_TARGET] + self.path_len[REFILL_TARGET] - 1
        cup_empty = np.where(at_cup >= 0, (mask >> np.maximum(at_cup, 0)) & 1, 1) == 0
        can_pour = (at_cup >= 0) & cup_empty & (level > 0)
        can_refill = at_refill & (level == 0) & (mask != ALL_CUPS)
        for a_r in range(nar):
            moved = self._robot_step(rpos, np.full(n, a_r), work_done=mask == ALL_CUPS)
            ee_next = self.robot_pos_xy[moved]
            safety = (dist(hx, hy, ee) <= p.safety_radius) | (
                dist(hx, hy, ee_next) <= p.safety_radius
            )
            stop[:, a_r] = safety
            rpos2 = np.where(safety, rpos, moved)
            ee2 = self.robot_pos_xy[rpos2]
            pouring = (a_r == POUR) & ~safety & (can_pour | can_refill)
            finishes[:, a_r] = np.where(
                pouring, np.where(can_pour, 1.0 / p.pour_mean_steps, 1.0 / p.refill_mean_steps), 0.0
            )
            mask_f = np.where(pouring & can_pour, mask | (1 << np.maximum(at_cup, 0)), mask)
            level_f = np.where(
                pouring & can_pour,
                level - 1,
                np.where(pouring & can_refill, p.pitcher_capacity, level),
            )
            for a_h in range(nah):
                dx, dy = HUMAN_MOVES[a_h]
                tx = np.clip(hx + dx, 0, self.nx - 1)
                ty = np.clip(hy + dy, 0, self.ny - 1)
                hit = (tx == ee2[:, 0]) & (ty == ee2[:, 1]) & ((tx != hx) | (ty != hy))
                coll[:, a_h, a_r] = hit
                nx_, ny_ = np.where(hit, hx, tx), np.where(hit, hy, ty)
                cell2 = ny_ * self.nx + nx_
                prog2 = prog.copy()
                if a_h == 0:  # a wait at the right landmark completes the current activity
                    stage, done_n = prog % 4, prog // 4
                    lm = self.landmark_cell
                    unfinished = prog < 4 * N_MEALS
                    prog2 = np.where(
                        unfinished & (stage == NEED_INGREDIENTS) & (cell == lm["L5"]),
                        prog + 1,
                        prog2,
                    )
                    prog2 = np.where(
                        unfinished & (stage == HAVE_INGREDIENTS) & (cell == lm["L1"]),
                        done_n * 4 + COOKED_AT_L1,
                        prog2,
                    )
                    prog2 = np.where(
                        unfinished & (stage == HAVE_INGREDIENTS) & (cell == lm["L2"]),
                        done_n * 4 + COOKED_AT_L2,
                        prog2,
                    )
                    wrapped = ((stage == COOKED_AT_L1) & (cell == lm["L3"])) | (
                        (stage == COOKED_AT_L2) & (cell == lm["L4"])
                    )
                    prog2 = np.where(unfinished & wrapped, (done_n + 1) * 4, prog2)
                done = (prog == 4 * N_MEALS) & (mask == ALL_CUPS)
                for o, (m2, l2) in enumerate(((mask, level), (mask_f, level_f))):
                    idx = np.ravel_multi_index((cell2, prog2, rpos2, m2, l2), sizes)
                    own = np.ravel_multi_index((cell, prog, rpos, mask, level), sizes)
                    nxt[:, a_h, a_r, o] = np.where(done, own, idx)  # completion is absorbing
            coll[:, :, a_r] &= ~((prog == 4 * N_MEALS) & (mask == ALL_CUPS))[:, None]
        return nxt, finishes, coll, stop

    def _legal_robot(self):
        """Robot actions that can make progress in each state (wait is always legal)."""
        legal = np.zeros((self.n_states, len(ROBOT_ACTIONS)), dtype=bool)
        legal[:, WAIT] = True
        has_juice = self.pitcher > 0
        for k in range(N_CUPS):
            legal[:, GO_CUP + k] = (((self.cups_mask >> k) & 1) == 0) & has_juice
        legal[:, GO_REFILL] = (self.pitcher < self.params.pitcher_capacity) & (
            self.cups_mask != ALL_CUPS
        )
        at = self.robot_at_landmark(np.arange(self.n_states))
        cup = np.clip(at, 0, N_CUPS - 1)
        at_empty_cup = (at >= 0) & (at < N_CUPS) & (((self.cups_mask >> cup) & 1) == 0) & has_juice
        legal[:, POUR] = at_empty_cup | ((at == L6) & (self.pitcher == 0))
        return legal

    # --- derived robot policies and bounds (static per model, computed once) -----------------

    @functools.cached_property
    def greedy_action(self) -> np.ndarray:
        """Per state, the robot action of a no-communication greedy rule: pour when it can,
        refill when the pitcher is empty, else head for the nearest open cup whose landmark the
        human is not at or next to; when every open cup is blocked, wait, except at a landmark
        whose work is done: there head for the nearest open cup anyway, whose path retracts
        through home and frees the landmark (waiting there, the arm kept her from the landmark she
        needed while she blocked its last cup: a deadlock of 1300 steps). The planner's default
        (rollout) policy, and the `greedy` robot."""
        n = self.n_states
        act = np.full(n, WAIT, dtype=np.int64)
        hx, hy = self.human_xy(np.arange(n))
        rxy = self.robot_pos_xy[self.robot_pos]
        parked = self.robot_at_landmark(np.arange(n)) >= 0  # at a target (its work is done
        # there unless it can pour, which overrides below)
        best_d = np.full(n, np.inf)
        best_blocked_d = np.full(n, np.inf)
        for k in range(N_CUPS):
            cx, cy = self.landmarks[LANDMARKS[L1 + k]]
            blocked = np.abs(hx - cx) + np.abs(hy - cy) <= self.params.safety_radius + 1
            d = np.abs(rxy[:, 0] - cx) + np.abs(rxy[:, 1] - cy)
            better = self.legal_robot[:, GO_CUP + k] & ~blocked & (d < best_d)
            act = np.where(better, GO_CUP + k, act)
            best_d = np.where(better, d, best_d)
            leave = (
                self.legal_robot[:, GO_CUP + k] & parked & np.isinf(best_d) & (d < best_blocked_d)
            )
            act = np.where(leave, GO_CUP + k, act)
            best_blocked_d = np.where(leave, d, best_blocked_d)
        # refill only where a refill is legal: with every cup full there is nothing to refill for
        act = np.where((self.pitcher == 0) & self.legal_robot[:, GO_REFILL], GO_REFILL, act)
        act = np.where(self.legal_robot[:, POUR], POUR, act)
        act[self.done] = WAIT
        return act

    @functools.cached_property
    def continue_action(self) -> np.ndarray:
        """Per state, the robot action that carries on with what the arm is doing: on its way to
        a target it keeps going, at a target it pours if it can, else it waits. This is what the
        arm does on a step the robot spends talking (A_p = A_R u A_RC)."""
        rp = self.robot_pos
        t = self.robot_pos_target[rp]
        at_end = (t >= 0) & (self.robot_pos_index[rp] == self.path_len[np.maximum(t, 0)] - 1)
        go = np.where(t == REFILL_TARGET, GO_REFILL, GO_CUP + np.maximum(t, 0))
        act = np.where((t >= 0) & ~at_end, go, WAIT)
        return np.where(self.legal_robot[:, POUR], POUR, act).astype(np.int64)

    # --- queries used by the trial loop, the human model and the logs -------------------------

    def sample_next(
        self, s: np.ndarray, a_h: np.ndarray, a_r: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        """Batched transition with one uniform per state: s' ~ T(.|s, a_H, a_R)."""
        o = (u < self.p_finish[s, a_r]).astype(np.int64)
        return self.next_state[s, a_h, a_r, o]

    def transition(self, s: int, a_h: int, a_r: int) -> dict[int, float]:
        """T(.|s, a) as a dict {s': probability}."""
        p1 = float(self.p_finish[s, a_r])
        out: dict[int, float] = {}
        for o, pr in ((0, 1.0 - p1), (1, p1)):
            if pr > 0:
                s2 = int(self.next_state[s, a_h, a_r, o])
                out[s2] = out.get(s2, 0.0) + pr
        return out

    def human_xy(self, s) -> tuple[np.ndarray, np.ndarray]:
        c = self.human_cell[s]
        return c % self.nx, c // self.nx

    def robot_xy(self, s) -> np.ndarray:
        return self.robot_pos_xy[self.robot_pos[s]]

    def robot_at_landmark(self, s) -> np.ndarray:
        """Index into LANDMARKS of the landmark the end effector is at, or -1."""
        rp = self.robot_pos[s]
        t = self.robot_pos_target[rp]
        at_end = (t >= 0) & (self.robot_pos_index[rp] == self.path_len[np.maximum(t, 0)] - 1)
        lm = np.array(ROBOT_TARGET_LANDMARK)[np.maximum(t, 0)]
        return np.where(at_end, lm, -1)

    def activity_finished(self, s, s2) -> np.ndarray:
        """LANDMARKS index where the robot finished a pour (the cups at L1-L4) or a refill (L6)
        in the step s -> s2, else -1 (a step finishes at most one)."""
        new = self.cups_mask[s2] & ~self.cups_mask[s]
        cup = np.select(
            [new == 1 << L1, new == 1 << L2, new == 1 << L3, new == 1 << L4], [L1, L2, L3, L4], -1
        )
        return np.where(self.pitcher[s2] > self.pitcher[s], L6, cup)

    def cooked(self, s, s2) -> np.ndarray:
        """The human cooked a sandwich in the step s -> s2 (which consumes a pending command)."""
        return (self.stage(s) == HAVE_INGREDIENTS) & np.isin(
            self.stage(s2), (COOKED_AT_L1, COOKED_AT_L2)
        )

    @functools.cached_property
    def step_events(self) -> tuple[np.ndarray, np.ndarray]:
        """`activity_finished` and `cooked` over every transition, shaped like `next_state`
        (s, a_H, a_R, o): what a compiled step reads instead of recomputing them."""
        s = np.arange(self.n_states)[:, None, None, None]
        finished = self.activity_finished(s, self.next_state).astype(np.int8)
        cooked = self.cooked(s, self.next_state)
        for arr in (finished, cooked):
            arr.setflags(write=False)
        return finished, cooked

    def sandwiches_done(self, s):
        return self.human_progress[s] // 4

    def stage(self, s):
        """The human's stage within her current sandwich (STAGE_NAMES), -1 once all are made."""
        return self.stage_of[s]

    def describe(self, s: int) -> dict:
        """The task state as the log's `state` record."""
        s = int(s)
        hx, hy = self.human_xy(s)
        rp = int(self.robot_pos[s])
        rxy = self.robot_pos_xy[rp]
        t = int(self.robot_pos_target[rp])
        stage = int(self.stage(s))
        return {
            "index": s,
            "human_cell": [int(hx), int(hy)],
            "human_stage": "all-done" if stage < 0 else STAGE_NAMES[stage],
            "sandwiches_done": int(self.sandwiches_done(s)),
            "robot": {
                "config": self.robot_pos_names[rp],
                "target": None if t < 0 else self.robot_targets[t],
                "progress": 0 if t < 0 else int(self.robot_pos_index[rp]) + 1,
                "path_length": 0 if t < 0 else int(self.path_len[t]),
                "end_effector": [int(rxy[0]), int(rxy[1])],
            },
            "cups_filled": [bool((int(self.cups_mask[s]) >> k) & 1) for k in range(N_CUPS)],
            "pitcher": int(self.pitcher[s]),
            "done": bool(self.done[s]),
        }

    def info(self) -> dict:
        return {
            "mmdp_states": self.n_states,
            "human_actions": len(HUMAN_ACTIONS),
            "robot_actions": len(ROBOT_ACTIONS),
            "grid": list(self.params.grid),
            "timestep_s": self.params.timestep_s,
        }
