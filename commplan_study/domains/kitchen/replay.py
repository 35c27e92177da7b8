"""The kitchen's Rerun replay (`Kitchen.rerun_scene`): a trial log as a recording stream, and the
viewer's layout; the generic part (reading, naming, dialogue, sinks) is `commplan_study.replay`.

Entities (ENTITIES lists the per-step ones; the tests check one row per step for each):

    /kitchen/grid, /kitchen/landmarks, /kitchen/robot/base          static: the workspace
    /kitchen/trial                                                    static: which trial, and if complete
    /kitchen/human/hand, /kitchen/human/subgoal                       the hand; arrow to true x_H
    /kitchen/robot/arm, /kitchen/robot/end_effector, /kitchen/robot/target
    /kitchen/cups, /kitchen/pitcher                                   cups filled/empty, juice level
    /kitchen/robot/says                                               the robot's current message
                                                                      (her words: the hand's label)
    /dialogue/robot, /dialogue/human                                  TextLog, rows only when spoken
    /events                                                           collisions, safety stops, end;
                                                                      a live trial's pauses and reloads
    /belief/L1../belief/L5, /belief/true_x_H, /state/x_H_most_likely  Pr(x_H), only if a belief is kept
    /theta/{p_c1,pref_l1}/{mean,lo,hi,true}                           a typed robot's posterior over her
                                                                      type: mean, 90 % interval, truth
    /reward/step/{task,comm,total}, /reward/cumulative               reward parts (comm: R_c of Eq. (1)
                                                                      plus the commitment reward)
    /safety/collisions, /safety/safety_stops                          cumulative counts
    /planner/time_ms, /planner/effort
    /state/{x_H,human_stage,human_activity,robot_activity,robot_target,committed_intent}   lanes

Display coordinates: a cell (x, y) of planner.kitchen.task is drawn at (x, -y), because y grows away from
the human and Rerun's 2-D views point y down: the human's side is at the bottom, the robot's base
(y = 3, off the grid) at the top.
"""

from __future__ import annotations

import math

import numpy as np

from commplan_study.log import TrialLog
from commplan_study.domains.kitchen.log_scene import (  # the kitchen's look, shared with the log's Foxglove scene
    CUP_OFFSET,
    EMPTY_CUP,
    HAND_COLOR,
    JUICE,
    LANDMARK_COLORS,
    LANDMARK_ROLES,
    PITCHER_OFFSET,
    ROBOT_COLOR,
    KitchenGeometry,
    display_xy,
    shown_s,
)
from commplan_study.replay import (
    LIGHT,
    dialogue_time,
    grid_strips,
    trial_title,
    dialogue_view,
    duration,
    picker_label,
    plot_view,
    recording_name,
    send_utterances,
    shown,
    utterances,
    whole_trial_axis,
)
from planner.kitchen.comm import SUBGOALS  # x_H, the belief's keys
from planner.kitchen.typed_model import THETA_LEVEL, histogram_summary, parameter_marginals

# what every trial logs once per step (the dialogue, events and belief only when they exist)
ENTITIES = (
    "/kitchen/human/hand",
    "/kitchen/robot/arm",
    "/kitchen/robot/end_effector",
    "/kitchen/robot/target",
    "/kitchen/cups",
    "/kitchen/pitcher",
    "/kitchen/robot/says",
    "/reward/step/task",
    "/reward/step/comm",
    "/reward/step/total",
    "/reward/cumulative",
    "/safety/collisions",
    "/safety/safety_stops",
    "/planner/time_ms",
    "/planner/effort",
    "/state/human_stage",
    "/state/human_activity",
    "/state/robot_activity",
    "/state/robot_target",
    "/state/committed_intent",
)


BELIEF_ENTITIES = tuple(f"/belief/{g}" for g in SUBGOALS) + ("/state/x_H_most_likely",)


TRUTH_ENTITIES = ("/kitchen/human/subgoal", "/state/x_H", "/belief/true_x_H")


SERIES_STYLE = {  # entity: (colour, legend name)
    "/reward/step/task": ((150, 150, 150), "task"),
    "/reward/step/comm": ((0, 170, 155), "communication (R_c + commitment)"),
    "/reward/step/total": (LIGHT, "total"),
    "/reward/cumulative": (LIGHT, "shared reward"),
    "/safety/collisions": ((240, 70, 70), "collisions"),
    "/safety/safety_stops": ((255, 160, 0), "safety stops"),
    "/planner/time_ms": ((130, 150, 255), "planning time (ms)"),
    "/planner/effort": ((210, 160, 120), "search effort"),
}


# a typed robot's type parameters, each in its own colour (amber, violet: no landmark's)
THETA_COLORS = {"p_c1": (255, 179, 0), "pref_l1": (171, 130, 255)}


TRUE_XH_EVERY = (
    10  # steps between the Pr(true x_H) markers (3 s): one per step would hide the lines
)


# the views above : the state lanes, which span the window's width so that a short activity
# keeps its name ("working", not "workin"), and all seven lanes show at 1600 x 900
STATES_ROW_SHARES = [4, 3]


# the robot's current message, centred above the robot base
SAYS_AT_Y = -3.75


# in a landmark cell: its name at the top, the cup in the lower right corner, the pitcher (L6) on
# the right edge, the hand and the end effector in the middle (Rerun draws a box's label under the
# box, over the cell below, so the names are labels of points)
NAME_OFFSET = np.array([0.0, -0.36])


def send_trial(log: TrialLog, rec, name: str | None = None) -> None:
    """Send one trial to the recording stream `rec`: static kitchen, then each entity in bulk."""
    import rerun as rr

    recs = log.records
    n = len(recs)
    geo = KitchenGeometry.from_metadata(log.metadata)
    name = name or recording_name(log)
    rec.send_recording_name(picker_label(name))
    _send_properties(log, rec)
    _send_static(
        geo,
        rec,
        trial_title(log, name, "task completed", "step limit reached, task not completed"),
    )
    if n == 0:
        return
    steps = np.fromiter((r["step"] for r in recs), dtype=np.int64, count=n)
    t_ns = duration(np.fromiter((r["t_s"] for r in recs), dtype=np.float64, count=n))
    index = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("time", duration=t_ns)]

    def columns(path, cols, rows=None):
        """send_columns on all steps, or on the subset `rows` (a boolean mask)."""
        idx = (
            index
            if rows is None
            else [
                rr.TimeColumn("step", sequence=steps[rows]),
                rr.TimeColumn("time", duration=t_ns[rows]),
            ]
        )
        rr.send_columns(path, indexes=idx, columns=cols, recording=rec)

    _send_kitchen(log, geo, columns, rec)
    _send_series(recs, columns)
    _send_states(recs, columns)
    _send_belief(recs, columns, rec)
    _send_theta(log, recs, columns, rec)
    _send_dialogue(log, steps, t_ns, rec)


def _send_properties(log: TrialLog, rec) -> None:
    """The trial's identity and summary as recording properties (shown in the viewer's recording
    panel), so a screenshot or an .rrd says which trial it is."""
    import rerun as rr

    m = log.metadata
    keep = (
        "study",
        "participant",
        "condition",
        "repetition",
        "position",
        "training",
        "seed",
        "human_source",
        "package_version",
        "schema_version",
    )
    values = {k: m[k] for k in keep if isinstance(m.get(k), (str, int, float, bool))}
    values["log"] = str(log.path)
    values["log_complete"] = log.complete
    for k, v in (log.summary or {}).items():
        values[f"summary_{k}"] = v
    rec.send_property("trial", rr.AnyValues(**values))


def _send_static(geo: KitchenGeometry, rec, title: str) -> None:
    import rerun as rr

    nx, ny = geo.grid
    strips, xs, ys = grid_strips(nx, ny, y_sign=-1.0)
    rec.log(
        "/kitchen/grid",
        rr.LineStrips2D(strips, colors=(90, 90, 90), radii=0.01, draw_order=0),
        static=True,
    )
    # under the human's side of the grid, centred
    rec.log(
        "/kitchen/trial",
        rr.Points2D(
            positions=[((xs[0] + xs[-1]) / 2, ys[0] + 0.3)],
            radii=0.001,
            labels=title,
            colors=LIGHT,
            show_labels=True,
        ),
        static=True,
    )
    names = sorted(geo.landmarks)
    centers = display_xy([geo.landmarks[k] for k in names])
    colors = [LANDMARK_COLORS.get(k, (128, 128, 128)) for k in names]
    # one half-size per box: Rerun 0.41 draws as many boxes as it has half-sizes, not centres
    rec.log(
        "/kitchen/landmarks",
        rr.Boxes2D(
            centers=centers,
            half_sizes=np.full((len(names), 2), 0.45),
            colors=colors,
            radii=0.02,
            draw_order=1,
        ),
        static=True,
    )
    rec.log(
        "/kitchen/landmark_names",
        rr.Points2D(
            positions=centers + NAME_OFFSET,
            radii=0.001,
            colors=colors,
            show_labels=True,
            labels=[f"{k} {LANDMARK_ROLES.get(k, '')}".strip() for k in names],
        ),
        static=True,
    )
    rec.log(
        "/kitchen/robot/base",
        rr.Boxes2D(
            centers=display_xy(geo.robot_home),
            half_sizes=(0.45, 0.3),
            colors=ROBOT_COLOR,
            labels="robot base",
            show_labels=True,
            radii=0.02,
            draw_order=1,
        ),
        static=True,
    )
    for path, (color, name) in SERIES_STYLE.items():
        rec.log(path, rr.SeriesLines(colors=color, names=name), static=True)


def _send_kitchen(log: TrialLog, geo: KitchenGeometry, columns, rec) -> None:
    import rerun as rr

    recs = log.records
    # what does not change over a trial (colour, size, label, draw order) is logged once, static;
    # only what moves goes into the per-step columns (a third of the bytes and of the time)
    for path, arch in (
        # labels only where nothing else is drawn: the end effector hangs off the labelled robot
        # base, the target box and the x_H arrow speak for themselves (and have state lanes)
        (
            "/kitchen/human/hand",
            rr.Points2D.from_fields(colors=HAND_COLOR, radii=0.2, labels="hand", draw_order=5.0),
        ),
        (
            "/kitchen/robot/end_effector",
            rr.Points2D.from_fields(colors=ROBOT_COLOR, radii=0.16, draw_order=6.0),
        ),
        (
            "/kitchen/robot/arm",
            rr.LineStrips2D.from_fields(colors=ROBOT_COLOR, radii=0.06, draw_order=4.0),
        ),
        (
            "/kitchen/robot/target",
            rr.Boxes2D.from_fields(colors=ROBOT_COLOR, radii=0.05, draw_order=3.0),
        ),
        ("/kitchen/cups", rr.Points2D.from_fields(radii=0.14, draw_order=2.0)),
        ("/kitchen/pitcher", rr.Boxes2D.from_fields(colors=JUICE, draw_order=2.0)),
        ("/kitchen/human/subgoal", rr.Arrows2D.from_fields(colors=(*HAND_COLOR, 110), radii=0.03)),
        (
            "/kitchen/robot/says",
            rr.Points2D.from_fields(colors=LIGHT, radii=0.001, show_labels=True),
        ),
    ):
        rec.log(path, arch, static=True)
    n = len(recs)
    states = [r["state"] for r in recs]
    hand = display_xy([s["human_cell"] for s in states])
    # the message of the moment, where it is seen: the robot's above its base, her words as her
    # hand's label, for as long as her page shows them (the dialogue list has the whole trial)
    said = utterances(log, int(recs[-1]["step"]))
    dt = log.timestep_s
    # (how long her page shows each: log_scene.shown_s)
    robot_says = shown(said.get("robot", []), n, dt, lambda t: shown_s("robot", t))
    human_says = shown(said.get("human", []), n, dt, lambda t: shown_s("human", t))
    columns(
        "/kitchen/human/hand",
        rr.Points2D.columns(
            positions=hand,
            labels=["hand" if t is None else f"hand: \u201c{t}\u201d" for t in human_says],
        ),
    )
    talking = [t for t in robot_says if t is not None]
    centre = (geo.grid[0] - 1) / 2
    columns(
        "/kitchen/robot/says",
        rr.Points2D.columns(
            positions=np.tile([centre, SAYS_AT_Y], (len(talking), 1)),
            labels=[f"robot: \u201c{t}\u201d" for t in talking],
        ).partition([int(t is not None) for t in robot_says]),
    )
    columns(
        "/kitchen/robot/end_effector",
        rr.Points2D.columns(positions=display_xy([s["robot"]["end_effector"] for s in states])),
    )
    # the arm: base, then the waypoints of its current target up to its progress (the joint-space
    # path of planner.kitchen.task, which the end effector alone does not show). Strips are padded to one
    # length by repeating their last point, so they go to Rerun as one (n, k, 2) array: per-strip
    # conversion is the slowest thing the SDK does here
    home = display_xy(geo.robot_home)[0]
    k_max = 1 + max(len(v) for v in geo.robot_paths.values())
    shapes: dict[tuple, np.ndarray] = {}  # (target, progress) -> strip: a handful per trial

    def arm(target, progress):
        if (target, progress) not in shapes:
            way = geo.robot_paths[target][:progress] if target else ()
            pts = np.vstack([home, *display_xy(way)]) if way else home[None]
            shapes[target, progress] = np.vstack([pts, np.repeat(pts[-1:], k_max - len(pts), 0)])
        return shapes[target, progress]

    arms = np.stack([arm(s["robot"]["target"], int(s["robot"]["progress"])) for s in states])
    columns("/kitchen/robot/arm", rr.LineStrips2D.columns(strips=arms))
    # the target: a box around its landmark cell, or an empty row while the robot has none. The
    # half-sizes go with the centres: a static half-size alone is drawn as a box at (0, 0)
    targets = [s["robot"]["target"] for s in states]
    aimed = [t for t in targets if t is not None]
    columns(
        "/kitchen/robot/target",
        rr.Boxes2D.columns(
            centers=display_xy([geo.landmarks[t] for t in aimed]),
            half_sizes=np.full((len(aimed), 2), 0.49),
        ).partition([int(t is not None) for t in targets]),
    )
    cups = display_xy([np.add(geo.landmarks[f"L{i + 1}"], CUP_OFFSET) for i in range(4)])
    filled = np.array([s["cups_filled"] for s in states], dtype=bool).reshape(n, 4)
    colors = np.where(filled[..., None], np.array(JUICE, np.uint8), np.array(EMPTY_CUP, np.uint8))
    columns(
        "/kitchen/cups",
        rr.Points2D.columns(
            positions=np.tile(cups, (n, 1)), colors=colors.reshape(-1, 3)
        ).partition([4] * n),
    )
    # the pitcher as a bar beside L6 whose height is the juice level (0..capacity)
    level = np.array([s["pitcher"] for s in states], dtype=np.float32)
    half_h = 0.4 * level / max(geo.pitcher_capacity, 1)
    bottom = display_xy(np.add(geo.landmarks["L6"], PITCHER_OFFSET))[0] + np.array([0.0, 0.4])
    columns(
        "/kitchen/pitcher",
        rr.Boxes2D.columns(
            centers=np.column_stack([np.full(n, bottom[0]), bottom[1] - half_h]),
            half_sizes=np.column_stack([np.full(n, 0.06), np.maximum(half_h, 0.01)]),
            labels=[f"pitcher {int(v)}/{geo.pitcher_capacity}" for v in level],
        ),
    )
    # the human's true subgoal x_H, as an arrow from the hand, where the log knows it
    truth = [r["human"]["subgoal"] for r in recs]
    known = np.array([g in geo.landmarks for g in truth])
    if known.any():
        goal = display_xy([geo.landmarks[g] for g, ok in zip(truth, known) if ok])
        columns(
            "/kitchen/human/subgoal",
            rr.Arrows2D.columns(origins=hand[known], vectors=goal - hand[known]),
            rows=known,
        )


def _send_series(recs, columns) -> None:
    import rerun as rr

    def series(key_fn):
        return np.fromiter((key_fn(r) for r in recs), dtype=np.float64, count=len(recs))

    r_task, r_comm = series(lambda r: r["reward"]["task"]), series(lambda r: r["reward"]["comm"])
    r_total = series(lambda r: r["reward"]["total"])
    for path, values in (
        ("/reward/step/task", r_task),
        ("/reward/step/comm", r_comm),
        ("/reward/step/total", r_total),
        ("/reward/cumulative", np.cumsum(r_total)),
        ("/safety/collisions", np.cumsum(series(lambda r: bool(r["collision"])))),
        ("/safety/safety_stops", np.cumsum(series(lambda r: bool(r["safety_stop"])))),
        ("/planner/time_ms", 1e3 * series(lambda r: r["planner"].get("time_s", 0.0))),
        ("/planner/effort", series(lambda r: r["planner"].get("effort", 0))),
    ):
        columns(path, rr.Scalars.columns(scalars=values))


def _send_states(recs, columns) -> None:
    """Discrete states as state-timeline lanes: what each agent is doing, and why."""
    import rerun as rr

    lanes = {
        "/state/human_stage": lambda r: r["state"]["human_stage"],
        "/state/human_activity": lambda r: r["human"].get("activity") or "unknown",
        "/state/robot_activity": lambda r: r["robot"].get("activity") or "unknown",
        "/state/robot_target": lambda r: r["state"]["robot"]["target"] or "none",
        "/state/committed_intent": lambda r: r["comm_state"].get("committed_intent") or "none",
    }
    for path, fn in lanes.items():
        columns(path, rr.StateChange.columns(state=[fn(r) for r in recs]))
    truth = [r["human"]["subgoal"] for r in recs]
    known = np.array([g is not None for g in truth])
    if known.any():
        columns(
            "/state/x_H",
            rr.StateChange.columns(state=[g for g in truth if g is not None]),
            rows=known,
        )


def _send_belief(recs, columns, rec) -> None:
    """Pr(x_H) per subgoal, where the policy keeps a belief (the greedy placeholder does not), and
    the true x_H drawn as a marker on the line of its subgoal, at the height the robot gives it."""
    import rerun as rr

    has = np.array([r["belief"] is not None for r in recs])
    if not has.any():
        return
    for g in SUBGOALS:
        rec.log(
            f"/belief/{g}",
            rr.SeriesLines(colors=LANDMARK_COLORS[g], names=f"Pr(x_H = {g})", widths=2.0),
            static=True,
        )
    rec.log(
        "/belief/true_x_H",
        rr.SeriesPoints(names="Pr(true x_H)", colors=LIGHT, markers="diamond", marker_sizes=3.0),
        static=True,
    )
    b = np.array(
        [
            [float(r["belief"].get(g, math.nan)) for g in SUBGOALS]
            for r in recs
            if r["belief"] is not None
        ]
    )
    for j, g in enumerate(SUBGOALS):
        columns(f"/belief/{g}", rr.Scalars.columns(scalars=b[:, j]), rows=has)
    # the robot's best guess as a state lane under the true x_H lane: where they differ, it is wrong.
    # (No bar chart of the current belief: the SDK cannot send tensors, hence BarChart, in bulk.)
    columns(
        "/state/x_H_most_likely",
        rr.StateChange.columns(state=[SUBGOALS[j] for j in b.argmax(1)]),
        rows=has,
    )
    # a marker every TRUE_XH_EVERY steps and wherever x_H changes: on every step they would merge
    # into a bar over the lines
    truth = [r["human"]["subgoal"] for r, h in zip(recs, has) if h]
    marked = true_xh_marked(truth, [r["step"] for r, h in zip(recs, has) if h])
    if marked.any():
        p_true = np.array([b[i, SUBGOALS.index(g)] for i, g in enumerate(truth) if marked[i]])
        rows = has.copy()
        rows[has] = marked
        columns("/belief/true_x_H", rr.Scalars.columns(scalars=p_true), rows=rows)


def _send_theta(log, recs, columns, rec) -> None:
    """A typed robot's posterior over her person type (the steps' `theta_belief`): per type
    parameter, its posterior mean and central 90 % interval (`typed_model.histogram_summary`),
    and, where the log's `human` metadata says it (a simulated person), her true value as a
    dashed line: how the robot learns who she is during the trial."""
    import rerun as rr

    has = np.array([r.get("theta_belief") is not None for r in recs])
    if not has.any():
        return
    summaries = [
        {
            name: histogram_summary(grid, probs, THETA_LEVEL)
            for name, (grid, probs) in parameter_marginals(
                r["theta_belief"]["types"], r["theta_belief"]["p"]
            ).items()
        }
        for r in recs
        if r.get("theta_belief") is not None
    ]
    truth = log.metadata.get("human") or {}
    for name, colour in THETA_COLORS.items():
        if name not in summaries[0]:
            continue
        label = f"{name}: posterior mean"
        rec.log(
            f"/theta/{name}/mean",
            rr.SeriesLines(colors=colour, names=label, widths=2.0),
            static=True,
        )
        for bound in ("lo", "hi"):
            rec.log(
                f"/theta/{name}/{bound}",
                rr.SeriesLines(colors=colour, names=f"{name}: 90 % {bound}", widths=0.7),
                static=True,
            )
            columns(
                f"/theta/{name}/{bound}",
                rr.Scalars.columns(scalars=[sm[name][bound] for sm in summaries]),
                rows=has,
            )
        columns(
            f"/theta/{name}/mean",
            rr.Scalars.columns(scalars=[sm[name]["mean"] for sm in summaries]),
            rows=has,
        )
        if isinstance(truth.get(name), (int, float)):
            rec.log(
                f"/theta/{name}/true",
                rr.SeriesPoints(
                    names=f"{name}: true", colors=colour, markers="diamond", marker_sizes=2.0
                ),
                static=True,
            )
            marked = np.zeros(len(recs), dtype=bool)
            marked[has] = [r["step"] % TRUE_XH_EVERY == 0 for r, h in zip(recs, has) if h]
            columns(
                f"/theta/{name}/true",
                rr.Scalars.columns(scalars=[float(truth[name])] * int(marked.sum())),
                rows=marked,
            )


def true_xh_marked(truth: list, steps: list) -> np.ndarray:
    """Which steps get a Pr(true x_H) marker: x_H known, and a multiple of TRUE_XH_EVERY or a change."""
    out = np.zeros(len(truth), dtype=bool)
    for i, (g, k) in enumerate(zip(truth, steps)):
        out[i] = g in SUBGOALS and (k % TRUE_XH_EVERY == 0 or i == 0 or truth[i - 1] != g)
    return out


def _send_dialogue(log: TrialLog, steps, t_ns, rec) -> None:
    """Utterances from /commplan/comm (the text the person saw or said), and the events a reader
    looks for (collisions, safety stops, how the trial ended) in one text log."""
    import rerun as rr

    send_utterances(log, utterances(log, int(steps[-1])), rec)
    events = []
    for i, r in enumerate(log.records):
        if r["collision"]:
            events.append(
                (
                    i,
                    f"collision: hand at {r['state']['human_cell']}, robot at "
                    f"{r['state']['robot']['end_effector']}",
                    "ERROR",
                )
            )
        if r["safety_stop"]:
            events.append((i, "safety stop: the hand is near the arm", "WARN"))
    end = len(log.records) - 1
    for e in log.events:  # a live trial's: it stood still here (its steps' times do not show it)
        events.append((min(int(e["step"]), end), _event_text(e), "WARN"))
    events.sort(key=lambda e: e[0])
    if not log.complete:
        events.append(
            (
                end,
                "log ends here: the writer did not finish (" + "; ".join(log.problems) + ")",
                "WARN",
            )
        )
    elif log.records[-1]["terminated"]:
        events.append((end, "task complete: all four meals done", "INFO"))
    else:
        events.append((end, "step limit reached: task not completed", "WARN"))
    if events:
        rows = np.array([e[0] for e in events])
        t_s = [log.records[i]["t_s"] for i, _, _ in events]
        rr.send_columns(
            "/events",
            indexes=[
                rr.TimeColumn("step", sequence=steps[rows]),
                rr.TimeColumn("time", duration=t_ns[rows]),
            ],
            columns=rr.TextLog.columns(
                text=[f"{dialogue_time(t)}  {e[1]}" for t, e in zip(t_s, events)],
                level=[e[2] for e in events],
            ),
            recording=rec,
        )


def _event_text(e: dict) -> str:
    """A `/commplan/event` record as the events panel says it, with its wall-clock time."""
    at = f"(wall clock {e['wall_s']:.1f} s)"
    if e["kind"] == "pause":
        who = "by the experimenter" if e.get("reason") == "experimenter" else "her page was away"
        return f"paused: {who} {at}"
    if e["kind"] == "resume":
        paused = e.get("paused_s")
        return f"resumed after {paused:.1f} s {at}" if paused is not None else f"resumed {at}"
    return {"page_lost": "her page lost its connection", "page_back": "her page is back"}.get(
        e["kind"], e["kind"]
    ) + f" {at}"


def safety_axis_top(logs) -> float:
    """The top of the collisions-and-safety-stops axis: the largest count the trials reach (at
    least 1), so the axis runs 0..n as counts do (the viewer's own range for a flat 0 is -1..1)."""
    top = max(
        (
            sum(bool(r[k]) for r in log.records)
            for log in logs
            for k in ("collision", "safety_stop")
        ),
        default=0,
    )
    return float(max(top, 1))


def make_blueprint(logs=()):
    """Kitchen, dialogue and belief, the reward, safety and planner plots side by side, and under
    them the state lanes across the whole width (a lane as wide as the window keeps its names).
    The left panel is open: its Sources list is where a trial is picked. Every plot's time axis
    runs from the trial's start (0) to its end; a plot's legend, which the viewer draws inside
    the plot over the lines, is replaced by the colours in its title. `logs`: the trials the
    blueprint is for, whose largest count tops the collisions axis."""
    import rerun.blueprint as rrb

    whole_trial, plot = whole_trial_axis(), plot_view

    kitchen = rrb.Spatial2DView(
        origin="/kitchen",
        name="Kitchen",
        visual_bounds=rrb.VisualBounds2D(x_range=[-0.9, 4.9], y_range=[-4.2, 1.1]),
    )
    states = rrb.StateTimelineView(origin="/state", name="States", time_view=whole_trial)
    dialogue = dialogue_view()
    belief = plot(
        "/belief",
        "Belief over x_H (landmark colours; \u25c6 true x_H)",
        contents=[f"/belief/{g}" for g in SUBGOALS] + ["/belief/true_x_H"],
        axis_y=rrb.ScalarAxis(range=(0.0, 1.0)),
    )
    # a typed robot's posterior over her type, in a tab beside it (empty for an untyped robot)
    theta = plot(
        "/theta",
        "Person type \u03b8: posterior mean, 90 % interval; \u25c6 true "
        "(p_c1 amber, pref_l1 violet)",
        axis_y=rrb.ScalarAxis(range=(0.0, 1.0)),
    )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                kitchen,
                rrb.Vertical(dialogue, rrb.Tabs(belief, theta), row_shares=[1, 1]),
                rrb.Vertical(
                    plot("/reward/cumulative", "Shared reward (cumulative)"),
                    plot("/reward/step", "Reward per step: total white, task grey, comm. teal"),
                    plot(
                        "/safety",
                        "Collisions (red), safety stops (orange): counts",
                        axis_y=rrb.ScalarAxis(range=(0.0, safety_axis_top(logs))),
                    ),
                    rrb.Tabs(
                        plot("/planner/time_ms", "Planning time (ms)"),
                        plot("/planner/effort", "Search effort"),
                    ),
                ),
                # equal: the kitchen's height, not its width, bounds it now; the plots' titles,
                # which name their colours, need the width
                column_shares=[1, 1, 1],
            ),
            states,
            row_shares=STATES_ROW_SHARES,
        ),
        rrb.TimePanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="expanded"),
        collapse_panels=False,
    )
