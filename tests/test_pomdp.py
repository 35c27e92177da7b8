"""The derived POMDP (Sec. 7, Eqs. 2-4) and the study's policies (Sec. 8)."""

import numpy as np
import pytest

from commplan_study.domains.kitchen.learning.model_file import default_human_model
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.trial.loop import run_trial
from planner.kitchen import comm
from planner.kitchen.human_model import HumanModelParams
from planner.kitchen.policies import Observation
from planner.kitchen.bounds import commitment_bonus_left
from planner.kitchen.pomdp import N_TASK_ACTIONS, KitchenPOMDP
from planner.kitchen.task import POUR

FAST = {"budget": {"trials": 4}, "scenarios": 30, "depth": 10}


@pytest.fixture(scope="module")
def human_model():
    return default_human_model()


@pytest.fixture(scope="module")
def pomdp(task, comm_model, human_model):
    return KitchenPOMDP(task, comm_model, human_model, discount=1.0)


def _draw(p, u):
    c = np.cumsum(p)
    return int(min(np.searchsorted(c, u * c[-1], side="right"), len(p) - 1))


def min_steps_to_go(task) -> np.ndarray:
    """A lower bound on the steps until all meals are done from each state: the shortest path
    when both agents are controlled jointly and every pour finishes at once. No policy of the
    robot against any human does better, so -sum of the step rewards over it bounds V above (an
    independent check of the bound tables, by breadth-first relaxation over the task MMDP)."""
    n = task.n_states
    dist = np.where(task.done, 0, n).astype(np.int64)
    succ = task.next_state.reshape(n, -1)
    while True:
        new = np.minimum(dist, 1 + dist[succ].min(axis=1))
        new[task.done] = 0
        if np.array_equal(new, dist):
            return new
        dist = new


def test_compiled_step_agrees_with_the_trial_loops_models(task, comm_model, human_model, pomdp):
    """A second reader of the same specification: the task table, the comm model and the human
    model applied one particle at a time in Python give what the compiled batch step gives."""
    rng = np.random.default_rng(1)
    n = 300
    s = rng.choice(np.flatnonzero(~task.done), n)
    s_rc = rng.integers(0, comm_model.n_states, n)
    x = rng.integers(0, 5, n)
    states = np.stack([s, s_rc, x], axis=1)
    for action in range(pomdp.n_actions):
        u = rng.random((n, 4))
        nxt, obs, rew, term = pomdp.step(states, action, u)
        for k in range(0, n, 7):
            a_r = action if action < N_TASK_ACTIONS else int(task.continue_action[s[k]])
            msg = -1 if action < N_TASK_ACTIONS else action - N_TASK_ACTIONS
            heard = comm_model.apply_message(s_rc[k], msg)
            f = int(human_model.features(np.array([s[k]]), np.array([heard]))[0])
            a_h = _draw(human_model.pi_H[f, x[k]], u[k, 0])
            x2 = _draw(human_model.T_X[f, x[k], a_h], u[k, 1])
            s2 = int(
                task.sample_next(
                    np.array([s[k]]), np.array([a_h]), np.array([a_r]), np.array([u[k, 2]])
                )[0]
            )
            fin = int(task.activity_finished(np.array([s[k]]), np.array([s2]))[0])
            rc2, bonus = comm_model.step(s_rc[k], msg, fin, bool(task.cooked(s[k], s2)))
            r = task.reward[s[k], a_h, a_r] + comm_model.cost(s_rc[k], msg) + bonus
            utter = _draw(human_model.response(np.array([msg]))[0, x2], u[k, 3])
            assert tuple(nxt[k]) == (s2, int(rc2), x2)
            assert rew[k] == pytest.approx(float(r))
            assert obs[k] == (s2 * 5 + a_h) * 6 + utter and term[k] == task.done[s2]


def test_a_believed_listening_slowdown_prices_each_message_by_its_speech(
    task, comm_model, human_model, pomdp
):
    """human_model.listen_slowdown b adds -b x speech steps to a message's reward in the model,
    and changes nothing else: same successors and observations, same reward for task actions."""
    slow = default_human_model(HumanModelParams(listen_slowdown=0.25))
    priced = KitchenPOMDP(task, comm_model, slow, discount=1.0)
    rng = np.random.default_rng(5)
    n = 200
    states = np.stack(
        [
            rng.choice(np.flatnonzero(~task.done), n),
            rng.integers(0, comm_model.n_states, n),
            rng.integers(0, 5, n),
        ],
        axis=1,
    )
    for action in range(pomdp.n_actions):
        u = rng.random((n, 4))
        a, b = pomdp.step(states, action, u), priced.step(states, action, u)
        for got, want in zip(b[:2], a[:2]):
            np.testing.assert_array_equal(got, want)
        msg = action - N_TASK_ACTIONS
        extra = 0.0 if msg < 0 else -0.25 * comm.speech_steps(msg, comm_model.timestep_s)
        np.testing.assert_allclose(b[2] - a[2], extra, atol=1e-12)
    # an inform of 6 words, 2.4 s, 8 steps: 2 steps of her work
    assert comm.speech_steps(comm.INFORM_L3, 0.3) * 0.25 == 2.0


def test_equations_3_and_4_are_distributions_and_the_sampler_follows_them(
    task, human_model, pomdp, comm_model
):
    rng = np.random.default_rng(2)
    for s in rng.choice(np.flatnonzero(~task.done), 5):
        x, a_r = int(rng.integers(0, 5)), int(rng.integers(0, 7))
        f = int(human_model.features(np.array([s]), np.array([comm_model.initial]))[0])
        # Eq. (3): T_ps(s'|s_p, a_p) = sum_aH T(s'|s, a_R, a_H) pi_H(a_H|s_A, x_H)
        t_ps = {}
        for a_h in range(5):
            for s2, p in task.transition(int(s), a_h, a_r).items():
                t_ps[s2] = t_ps.get(s2, 0.0) + p * human_model.pi_H[f, x, a_h]
        assert sum(t_ps.values()) == pytest.approx(1.0)
        # Eq. (4): T_px(x'|x, s_A) = sum_aH T_X pi_H
        t_px = np.einsum("a,ay->y", human_model.pi_H[f, x], human_model.T_X[f, x])
        assert t_px.sum() == pytest.approx(1.0)
        # the sampler's frequencies follow both
        n = 20000
        states = np.tile([s, comm_model.initial, x], (n, 1))
        nxt, _, _, _ = pomdp.step(states, a_r, rng.random((n, 4)))
        for s2, p in t_ps.items():
            assert np.mean(nxt[:, 0] == s2) == pytest.approx(
                p, abs=4 * np.sqrt(p * (1 - p) / n) + 1e-3
            )
        freq = np.bincount(nxt[:, 2], minlength=5) / n
        assert np.allclose(freq, t_px, atol=0.02)


def test_bounds_bracket_and_terminal_values(task, comm_model, pomdp):
    """Without any clamp, upper >= lower at every (s, intent, pending, x_H) of the tables."""
    b = pomdp._bounds
    ip = np.arange(b.lower.shape[1])
    rc = comm_model.encode(
        comm.NO_MESSAGE, comm_model.t_cap, ip // comm.N_PENDING, ip % comm.N_PENDING
    )
    s, r, x = np.meshgrid(np.arange(task.n_states), rc, np.arange(5), indexing="ij")
    states = np.stack([s.ravel(), r.ravel(), x.ravel()], axis=1)
    upper, lower = pomdp.upper_bound(states), pomdp.lower_bound(states)
    assert np.all(upper >= lower - 1e-9)
    assert np.array_equal(lower, b.lower.ravel())
    done = task.done[states[:, 0]]
    assert np.all(upper[done] == 0) and np.all(lower[done] == 0)
    # from the start the task takes at least the jointly controlled shortest path
    assert b.upper[task.start].max() <= -min_steps_to_go(task)[task.start]
    # and from no state is the model stuck: the whole task takes a few hundred steps, so a value
    # of -1000 is a state in which the model's human and robot block each other for good (it
    # happened twice: the arm parked at its last cup on her wrap station, and the finished
    # person walking x first into the arm at the refill; values fell to -16,500)
    assert b.upper.min() > -1000 and b.lower.min() > -1000


def test_commitment_bonus_left_counts_open_activities(task, comm_model):
    """The upper bound's communication part: the bonus of the intent in s_RC while its activity
    is open, and bonus - rho_a (<= 0 with the paper's values: nothing) for every other one."""
    left = commitment_bonus_left(task, comm_model)
    bonus = comm_model.params.commitment_bonus
    start = task.start
    assert left[start, 0] == 0.0  # no intent: every bonus needs an inform
    assert np.all(left[start, 1:] == bonus)  # L3, L4 open; a refill is still needed
    full = np.flatnonzero(task.cups_mask == 15)
    assert np.all(left[full] == 0.0)
    # the cup at L3 filled: an L3 intent has nothing left to earn
    l3_filled = np.flatnonzero(((task.cups_mask >> 2) & 1) == 1)
    assert np.all(left[l3_filled, 1] == 0.0)
    richer = comm.CommModel(comm.CommParams(commitment_bonus=3.0, rho_a=1.0))
    left3 = commitment_bonus_left(task, richer)
    assert left3[start, 0] == pytest.approx(3 * (3.0 - 1.0))  # L3, L4 and one refill


class Recorder:
    """A policy's decisions (a_R, a_RC) over a trial, the policy itself unchanged."""

    def __init__(self, pol):
        self.pol, self.name, self.decisions = pol, pol.name, []

    def reset(self, o, rng):
        self.pol.reset(o, rng)

    def act(self, o):
        d = self.pol.act(o)
        self.decisions.append((d.robot_action, d.message))
        return d

    def update(self, o):
        self.pol.update(o)


def test_effort_budget_is_deterministic(task, comm_model):
    def actions():
        rec = Recorder(make_policy("CommPlan", task, comm_model, settings=FAST))
        human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, 2), comm_model)
        run_trial(task, comm_model, rec, human, 11, max_steps=40)
        return rec.decisions

    assert actions() == actions()


def test_belief_is_exact_and_the_oracle_is_told(task, comm_model):
    pol = make_policy("Oracle", task, comm_model, settings=FAST)
    obs = Observation(0, task.start, comm_model.initial, true_subgoal=3)
    pol.reset(obs, np.random.default_rng(0))
    d = pol.act(obs)
    assert np.allclose(d.belief, np.eye(5)[3])
    cp = make_policy("CommPlan", task, comm_model, settings=FAST)
    cp.reset(obs, np.random.default_rng(0))
    d = cp.act(obs)
    assert d.belief.sum() == pytest.approx(1.0) and d.belief.argmax() == 4  # she starts for L5


def test_silent_and_hand_crafted_never_plan_messages(task, comm_model):
    silent = make_policy("Silent", task, comm_model, settings=FAST)
    assert silent.pomdp.n_actions == 7 and silent.pomdp.messages == ()
    cp = make_policy("CommPlan", task, comm_model, settings=FAST)
    assert cp.pomdp.n_actions == 13  # A_p = A_R u A_RC, the paper's 13


def _said(hc, obs: Observation, a_r: int, *, carried_out: bool = True) -> int:
    """The rule's message for `obs`, then the step's outcome told to the policy: the decision was
    carried out, or (a live step that missed its deadline) the arm did a_r and said nothing."""
    msg = hc._rule(obs, a_r)
    hc.update(
        Observation(
            obs.step + 1,
            obs.state,
            obs.comm_state,
            robot_action=a_r,
            message=msg if carried_out else comm.NO_MESSAGE,
        )
    )
    return msg


@pytest.mark.parametrize("once", [False, True])
def test_hand_crafted_rules(task, comm_model, once):
    """The paper's four rules (once=False), and with the two extra limits switched on."""
    hc = make_policy(
        "Hand-crafted", task, comm_model, settings={**FAST, "ask_once": once, "inform_once": once}
    )
    obs = Observation(5, task.start, comm_model.initial)
    hc.reset(obs, np.random.default_rng(0))
    hc.belief = np.full(5, 0.2)  # ambiguous: max Pr(x_H) < 0.35
    assert _said(hc, obs, 0) == comm.ASK
    inside, _ = comm_model.step(comm_model.initial, comm.ASK, -1, False)
    assert hc._rule(Observation(6, task.start, int(inside)), 0) == comm.NO_MESSAGE
    # still ambiguous later, on this sandwich or the next: the rule asks again, unless ask_once;
    # after a reset (a new trial) it asks in either case
    for progress in (1, 4):
        later = int(np.flatnonzero((task.human_progress == progress) & (task.robot_pos == 0))[0])
        assert _said(hc, Observation(90, later, comm_model.initial), 0) == (
            comm.NO_MESSAGE if once else comm.ASK
        )
    hc.reset(obs, np.random.default_rng(0))
    hc.belief = np.full(5, 0.2)
    assert _said(hc, Observation(90, later, comm_model.initial), 0) == comm.ASK
    hc.belief = np.eye(5)[0]  # she is going to L1, away from the pantry
    away = int(
        np.flatnonzero(
            (task.human_cell == task.landmark_cell["L2"])
            & (task.robot_pos == 0)
            & (task.human_progress == 1)
        )[0]
    )
    obs = Observation(5, away, comm_model.initial)
    assert _said(hc, obs, 3) == comm.INFORM_L3  # selected its next activity: the cup at L3
    assert _said(hc, obs, 3) == comm.NO_MESSAGE  # still the same activity: nothing new to say
    assert _said(hc, obs, 5) == comm.INFORM_L6  # going to refill
    refilled = int(
        np.flatnonzero(
            (task.human_cell == task.landmark_cell["L2"])
            & (task.robot_pos == 0)
            & (task.human_progress == 1)
            & (task.pitcher != task.pitcher[away])
        )[0]
    )
    _said(
        hc, Observation(40, refilled, comm_model.initial), 3
    )  # back to the cup at L3 (once: silent)
    # a second refill selected later: announced again by the paper's rule, not with inform_once
    assert _said(hc, Observation(40, refilled, comm_model.initial), 5) == (
        comm.NO_MESSAGE if once else comm.INFORM_L6
    )
    # at the pantry, heading for L1 while the robot goes to the L1/L3 side: command L2
    at_pantry = int(
        np.flatnonzero(
            (task.human_cell == task.landmark_cell["L5"])
            & (task.robot_pos == 0)
            & (task.human_progress == 1)
        )[0]
    )
    hc.reset(obs, np.random.default_rng(0))
    hc.belief = np.eye(5)[0]
    assert hc._rule(Observation(5, at_pantry, comm_model.initial), 3) == comm.COMMAND_L2


def test_hand_crafted_remembers_what_was_said_not_what_it_decided(task, comm_model):
    """A live step whose decision missed its deadline says nothing (web.planner_process): the
    once-a-trial ask and a new activity's inform are then still owed. CI's browser test once
    waited 50 steps for an ask the planner had 'made' in a dropped decision."""
    hc = make_policy(
        "Hand-crafted", task, comm_model, settings={**FAST, "ask_once": True, "inform_once": True}
    )
    obs = Observation(5, task.start, comm_model.initial)
    hc.reset(obs, np.random.default_rng(0))
    hc.belief = np.full(5, 0.2)
    assert _said(hc, obs, 0, carried_out=False) == comm.ASK  # decided, dropped
    assert _said(hc, obs, 0) == comm.ASK  # still owed; now said
    assert _said(hc, obs, 0) == comm.NO_MESSAGE  # asked once
    hc.belief = np.eye(5)[0]
    away = int(
        np.flatnonzero(
            (task.human_cell == task.landmark_cell["L2"])
            & (task.robot_pos == 0)
            & (task.human_progress == 1)
        )[0]
    )
    obs = Observation(5, away, comm_model.initial)
    assert _said(hc, obs, 3, carried_out=False) == comm.INFORM_L3
    assert _said(hc, obs, 3) == comm.INFORM_L3
    assert _said(hc, obs, 3) == comm.NO_MESSAGE


def test_commplan_does_not_repeat_a_message_inside_the_interruption_interval(task, comm_model):
    """She has just been asked and has answered: asking again at once costs ~11 and can tell the
    robot nothing new, so CommPlan must not repeat it."""
    pol = make_policy("CommPlan", task, comm_model, settings={**FAST, "budget": {"trials": 30}})
    asked, _ = comm_model.step(comm_model.initial, comm.ASK, -1, False)
    s = int(task.start)
    repeats = 0
    for seed in range(8):
        obs = Observation(3, s, int(asked))
        pol.reset(obs, np.random.default_rng(seed))
        pol.belief = np.eye(5)[4] * 0.96 + 0.01
        d = pol.act(obs)
        repeats += d.message == comm.ASK
    assert repeats == 0


def test_messages_are_legal_only_about_what_is_still_to_do(task, comm_model, human_model):
    """Inform names an activity the robot still has to do; command and ask need her to be busy."""
    from planner.kitchen.pomdp import message_legality

    legal = message_legality(task)
    filled = [(task.cups_mask >> k) & 1 == 1 for k in range(4)]
    at = task.robot_at_landmark(np.arange(task.n_states))
    mid = task.legal_robot[:, POUR]  # the arm is at a target whose pour or refill is still to do
    assert (
        not legal[filled[2], comm.INFORM_L3].any()
        and legal[~filled[2] & ~mid, comm.INFORM_L3].all()
    )
    assert (
        not legal[filled[3], comm.INFORM_L4].any()
        and legal[~filled[3] & ~mid, comm.INFORM_L4].all()
    )
    # mid-pour at L2 it may say only what it is doing: "I am going to L3" would break itself
    pouring_l2 = mid & (at == 1) & ~filled[2] & ~filled[3]
    assert pouring_l2.any() and not legal[pouring_l2][:, [comm.INFORM_L3, comm.INFORM_L4]].any()
    pouring_l3 = mid & (at == 2)
    assert legal[pouring_l3, comm.INFORM_L3].all() and not legal[pouring_l3, comm.INFORM_L4].any()
    all_full = task.cups_mask == 15
    assert not legal[all_full, comm.INFORM_L6].any()  # no refill once every cup is full
    assert legal[task.start, comm.INFORM_L6] == (4 > task.pitcher[task.start])
    she_done = task.human_progress == task.human_progress.max()
    for m in (comm.COMMAND_L1, comm.COMMAND_L2, comm.ASK):
        assert not legal[she_done, m].any() and legal[~she_done, m].all()
    # the POMDP offers exactly those messages (Silent: none)
    pomdp = KitchenPOMDP(task, comm_model, human_model, discount=1.0)
    rows = np.flatnonzero(filled[2])[:50]
    parts = np.stack([rows, np.full(rows.size, comm_model.initial), np.zeros(rows.size, int)], 1)
    mask = pomdp.legal_actions(parts)
    assert not mask[:, N_TASK_ACTIONS + comm.INFORM_L3].any()
    assert (mask[:, :N_TASK_ACTIONS] == task.legal_robot[rows]).all()
    silent = KitchenPOMDP(task, comm_model, human_model, discount=1.0, messages=())
    assert silent.legal_actions(parts).shape == (rows.size, N_TASK_ACTIONS)


def test_simulated_person_keeps_her_pace_and_choices_across_conditions(task, comm_model):
    """Common random numbers: with one seed, her n-th cook and wrap take the same time whatever
    station she is sent to, and her own preference for a sandwich does not depend on how many
    steps or messages came before."""
    params = DEFAULT_POPULATION.participant(0, 3)
    a, b = SimulatedHuman(task, params, comm_model), SimulatedHuman(task, params, comm_model)
    a.reset(np.random.default_rng(11))
    b.reset(np.random.default_rng(11))
    b._talk_rng.random(57)  # b has been asked and has answered many times: another stream
    b.rng.random(101)  # and has walked differently
    assert [a._draw_dwell(g) for g in ("L5", "L1", "L3", "L5", "L2")] == [
        b._draw_dwell(g) for g in ("L5", "L2", "L4", "L5", "L1")
    ]
    s = int(task.start)
    assert a._choose_station(s, 0, 0) == b._choose_station(s, 0, 0)


def test_commplan_speaks_inside_the_interruption_interval_only_as_far_as_the_gain_pays(
    task, comm_model
):
    """The paper's video situation: the arm is at the L2 cup, she is at the pantry with her
    ingredients and may choose L2. "Make the next sandwich at L1" then pays outside the
    interruption interval (cost 1). Just after another message (t_RC = 0.3 s, cost 11.4) it no
    longer does; somewhere inside the interval, where the cost meets the gain, it pays for some
    seeds only; and the later in the interval (the cheaper), the more often it pays."""
    at_l2 = np.flatnonzero(
        (task.human_cell == task.landmark_cell["L5"])
        & (task.human_progress == 1)
        & (task.robot_at_landmark(np.arange(task.n_states)) == 1)
        & (task.cups_mask == 0b0101)
        & (task.pitcher == 2)
        & task.legal_robot[:, 6]
    )
    assert at_l2.size == 1
    s = int(at_l2[0])
    pol = make_policy(
        "CommPlan",
        task,
        comm_model,
        settings={"budget": {"trials": 60}, "scenarios": 100, "depth": 20},
    )
    commands = {}
    for t in range(1, comm_model.t_cap + 1):
        s_rc = int(comm_model.encode(comm.ASK if t < comm_model.t_cap else -1, t, 0, 0))
        said = []
        for seed in range(8):
            obs = Observation(3, s, s_rc)
            pol.reset(obs, np.random.default_rng(seed))
            pol.belief = np.eye(5)[4] * 0.96 + 0.01  # she is still at the pantry
            said.append(pol.act(obs).message)
        commands[t] = sum(m == comm.COMMAND_L1 for m in said)
        assert set(said) <= {comm.NO_MESSAGE, comm.COMMAND_L1}
    print("command L1 in 8 seeds, by steps since the last message:", commands)
    assert commands[comm_model.t_cap] >= 5  # outside the interval: it pays
    assert commands[1] == 0  # at cost 11.4: it does not
    assert any(0 < c < commands[comm_model.t_cap] for c in commands.values())  # where cost ~ gain
    counts = [commands[t] for t in range(1, comm_model.t_cap + 1)]
    assert all(b >= a - 1 for a, b in zip(counts, counts[1:]))  # cheaper: as often, up to 1 seed


def test_simulated_person_keeps_clear_of_the_arm_working_at_her_station(task, comm_model):
    """The arm is at L1, her station; she stands on its way out (1, 2). She steps out of its way
    and does not come back within its safety radius or onto its path while it is there."""
    from planner.kitchen.task import HUMAN_MOVES

    at_l1 = task.robot_at_landmark(np.arange(task.n_states)) == 0
    cell = task._cell(1, 2)
    rows = np.flatnonzero(at_l1 & (task.human_cell == cell) & (task.human_progress == 1))
    assert rows.size
    h = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, 1), comm_model)
    keep = h._keep_clear[(0, 1)]
    assert {(0, 1), (0, 2), (1, 1), (1, 2), (0, 0), (2, 2)} == keep
    for seed in range(20):
        h.reset(np.random.default_rng(seed))
        h.subgoal, h.dwell_left = "L1", None
        # from (1, 2) every step stays in the arm's way: she takes the one away from it, (2, 2),
        # and from there steps out
        a = h._step_toward(np.array([1, 2]), np.array([0, 1]), np.array([0, 1]))
        assert tuple(np.array([1, 2]) + HUMAN_MOVES[a]) == (2, 2)
        a = h._step_toward(np.array([2, 2]), np.array([0, 1]), np.array([0, 1]))
        assert tuple(np.array([2, 2]) + HUMAN_MOVES[a]) not in keep
        # outside it, she waits rather than step back in
        for here in ((1, 0), (2, 1)):
            a = h._step_toward(np.array(here), np.array([0, 1]), np.array([0, 1]))
            assert tuple(np.array(here) + HUMAN_MOVES[a]) not in keep


@pytest.mark.slow
def test_commplan_commands_and_informs_in_full_trials(task, comm_model):
    """Full trials at the default budget (participants 1-2 of the default population): CommPlan
    both commands and informs. It does not ask: 0 asks among its 177 messages in the 30 trials of
    the hri2020 replication (README, Results), where the paper's CommPlan did. Her motion shows
    where she is going within a step or two, and a command both tells the robot and steers her,
    so asking rarely beats either; the README reports it as a finding, and this test does not
    pretend otherwise."""
    said = []
    for k in (1, 2):
        rec = Recorder(make_policy("CommPlan", task, comm_model))
        human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, k), comm_model)
        run_trial(task, comm_model, rec, human, k)
        said += [comm.MESSAGE_TYPE[m] for _, m in rec.decisions if m != comm.NO_MESSAGE]
    assert {"command", "inform"} <= set(said), sorted(set(said))


def test_planning_is_undiscounted_by_default(task, comm_model, human_model):
    assert KitchenPOMDP(task, comm_model, human_model, messages=()).discount == 1.0


def test_the_bound_cache_key_holds_the_solver_settings(task, comm_model, human_model):
    from planner.kitchen.bounds import BOUND_SOLVER, BoundTables

    key = BoundTables.key(task, comm_model, human_model, 1.0, BOUND_SOLVER)
    for name, value in BOUND_SOLVER.items():
        assert (
            BoundTables.key(task, comm_model, human_model, 1.0, {**BOUND_SOLVER, name: value * 2})
            != key
        )
    assert BoundTables.key(task, comm_model, human_model, 0.95, BOUND_SOLVER) != key
