"""A Movers trial log in Rerun: the grid, both movers, the boxes, the dialogue, the belief.

The Movers domain's `rerun_scene` (`domain.Domain.rerun_scene`): `commplan_study.replay`
does the rest (reading the logs, naming the recordings, one .rrd per trial written atomically,
streaming to a viewer), as it does for the kitchen. Every step record becomes one row on two
timelines, `step` and `time`, sent in bulk with `rr.send_columns`.

Entities:

    /movers/grid, /movers/walls, /movers/truck, /movers/places, /movers/trial   static: the map
    /movers/human, /movers/robot          the two movers (her words as her label, the robot's its)
    /movers/boxes                         at their place, carried on the movers' cell, on the truck
    /movers/human/subgoal                 an arrow from her to what she is going for (true x_H)
    /dialogue/robot, /dialogue/human, /events     TextLog
    /belief/box-1 ... /belief/truck       Pr(x_H), where the robot keeps a belief
    /reward/step/{task,comm,total}, /reward/cumulative, /planner/time_ms
    /state/x_H, /state/x_H_most_likely, /state/boxes   lanes

Coordinates: the map as the lab draws it, its top row (y = 0) on top (Rerun's 2-D views point y
down, so a task cell (x, y) is drawn at (x, y)).
"""

from __future__ import annotations

import numpy as np

from commplan_study.domains.movers.log_scene import (
    BOX_COLORS,
    GRID_COLOR,
    HUMAN_COLOR,
    HUMAN_OFFSET,
    ROBOT_COLOR,
    ROBOT_OFFSET,
    SUBGOAL_COLORS,
    TRUCK_COLOR,
    WALL_COLOR,
    MoversGeometry,
    shown_s,
)
from commplan_study.log import TrialLog
from commplan_study.replay import (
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
from planner.movers.task import BOX_NAMES, SUBGOALS

LIGHT = (245, 245, 245)
SERIES_STYLE = {
    "/reward/step/task": ((150, 150, 150), "task"),
    "/reward/step/comm": ((0, 170, 155), "communication (R_c + commitment)"),
    "/reward/step/total": (LIGHT, "total"),
    "/reward/cumulative": (LIGHT, "shared reward"),
    "/planner/time_ms": (LIGHT, "planning time (ms)"),
}
BOX_HALF, LOADED_HALF = 0.28, 0.12


def box_centres(geo: MoversGeometry, state: dict) -> np.ndarray:
    """(3, 2): where each box is drawn in a state: its place, the movers' cell while carried,
    on the truck (side by side) once loaded."""
    out, loaded = [], 0
    for k, status in enumerate(state["boxes"]):
        if status == "at-place":
            out.append(geo.boxes[k])
        elif status == "carried":
            out.append(state["human_cell"])
        else:
            out.append((geo.truck[0] - 0.3 + 0.3 * loaded, geo.truck[1] + 0.25))
            loaded += 1
    return np.asarray(out, dtype=np.float32)


def send_trial(log: TrialLog, rec, name: str | None = None) -> None:
    """One Movers trial into the recording stream `rec`: the map, then each entity in bulk."""
    import rerun as rr

    recs, geo = log.records, MoversGeometry.from_metadata(log.metadata)
    name = name or recording_name(log)
    rec.send_recording_name(picker_label(name))
    rec.send_property(
        "trial",
        rr.AnyValues(
            **{
                k: v
                for k, v in log.metadata.items()
                if k in ("study", "participant", "condition", "repetition", "seed")
                and isinstance(v, (str, int, float, bool))
            },
            log_complete=log.complete,
            **{f"summary_{k}": v for k, v in (log.summary or {}).items()},
        ),
    )
    _send_map(geo, rec, trial_title(log, name, "all boxes on the truck", "step limit reached"))
    n = len(recs)
    if n == 0:
        return
    steps = np.array([r["step"] for r in recs], dtype=np.int64)
    t_ns = duration([r["t_s"] for r in recs])

    def columns(path, cols, rows=None):
        rows = np.ones(n, bool) if rows is None else rows
        rr.send_columns(
            path,
            indexes=[
                rr.TimeColumn("step", sequence=steps[rows]),
                rr.TimeColumn("time", duration=t_ns[rows]),
            ],
            columns=cols,
            recording=rec,
        )

    states = [r["state"] for r in recs]
    said = utterances(log, int(steps[-1]))
    dt = log.timestep_s
    robot_says = shown(said.get("robot", []), n, dt, lambda t: shown_s("robot", t))
    human_says = shown(said.get("human", []), n, dt, lambda t: shown_s("human", t))
    for path, arch in (
        ("/movers/human", rr.Points2D.from_fields(colors=HUMAN_COLOR, radii=0.2, draw_order=6.0)),
        ("/movers/robot", rr.Points2D.from_fields(colors=ROBOT_COLOR, radii=0.2, draw_order=6.0)),
        ("/movers/boxes", rr.Boxes2D.from_fields(radii=0.03, draw_order=5.0)),
        (
            "/movers/human/subgoal",
            rr.Arrows2D.from_fields(colors=(*HUMAN_COLOR, 110), radii=0.03, draw_order=4.0),
        ),
    ):
        rec.log(path, arch, static=True)
    human = np.array([s["human_cell"] for s in states], dtype=np.float32) + [HUMAN_OFFSET, 0]
    robot = np.array([s["robot_cell"] for s in states], dtype=np.float32) + [ROBOT_OFFSET, 0]
    columns(
        "/movers/human",
        rr.Points2D.columns(
            positions=human,
            labels=["her" if t is None else f"her: \u201c{t}\u201d" for t in human_says],
        ),
    )
    columns(
        "/movers/robot",
        rr.Points2D.columns(
            positions=robot,
            labels=["robot" if t is None else f"robot: \u201c{t}\u201d" for t in robot_says],
        ),
    )
    centres = np.concatenate([box_centres(geo, s) for s in states])
    half = np.array(
        [[LOADED_HALF if b == "on-truck" else BOX_HALF] * 2 for s in states for b in s["boxes"]],
        dtype=np.float32,
    )
    columns(
        "/movers/boxes",
        rr.Boxes2D.columns(
            centers=centres,
            half_sizes=half,
            colors=np.tile(np.array([BOX_COLORS[b] for b in BOX_NAMES], np.uint8), (n, 1)),
        ).partition([len(BOX_NAMES)] * n),
    )
    # her true x_H as an arrow from her to its cell (the truck's, while she carries)
    truth = [r["human"]["subgoal"] for r in recs]
    known = np.array([g in SUBGOALS for g in truth])
    if known.any():
        goal_cell = {**dict(zip(BOX_NAMES, geo.boxes)), "truck": geo.truck}
        goals = np.array([goal_cell[g] for g in truth if g in SUBGOALS], dtype=np.float32)
        columns(
            "/movers/human/subgoal",
            rr.Arrows2D.columns(origins=human[known], vectors=goals - human[known]),
            rows=known,
        )
    _send_series(recs, columns, rec)
    _send_belief(recs, columns, rec)
    lanes = {
        "/state/boxes": lambda r: ", ".join(
            f"{b[-1]} {s}" for b, s in zip(BOX_NAMES, r["state"]["boxes"])
        ),
    }
    for path, fn in lanes.items():
        columns(path, rr.StateChange.columns(state=[fn(r) for r in recs]))
    if known.any():
        columns("/state/x_H", rr.StateChange.columns(state=[g for g in truth if g]), rows=known)
    _send_dialogue(log, steps, t_ns, said, rec)


def _send_map(geo: MoversGeometry, rec, title: str) -> None:
    import rerun as rr

    nx, ny = geo.grid
    strips, xs, ys = grid_strips(nx, ny)
    rec.log(
        "/movers/grid",
        rr.LineStrips2D(strips, colors=GRID_COLOR, radii=0.01, draw_order=0),
        static=True,
    )
    rec.log(
        "/movers/walls",
        rr.Boxes2D(
            centers=np.asarray(geo.walls, dtype=np.float32),
            # 2-D boxes have no fill: an outline as thick as half the cell fills it
            half_sizes=np.full((len(geo.walls), 2), 0.25),
            radii=0.25,
            colors=WALL_COLOR,
            draw_order=1,
        ),
        static=True,
    )
    rec.log(
        "/movers/truck",
        rr.Boxes2D(
            centers=[geo.truck],
            half_sizes=[(0.47, 0.47)],
            colors=TRUCK_COLOR,
            radii=0.04,
            labels="truck",
            show_labels=True,
            draw_order=2,
        ),
        static=True,
    )
    rec.log(
        "/movers/places",
        rr.Boxes2D(
            centers=np.asarray(geo.boxes, dtype=np.float32),
            half_sizes=np.full((len(geo.boxes), 2), 0.45),
            colors=[(*BOX_COLORS[b], 120) for b in BOX_NAMES],
            radii=0.02,
            labels=list(BOX_NAMES),
            show_labels=True,
            draw_order=2,
        ),
        static=True,
    )
    rec.log(
        "/movers/trial",
        rr.Points2D(
            positions=[((xs[0] + xs[-1]) / 2, ys[-1] + 0.35)],
            radii=0.001,
            labels=title,
            colors=LIGHT,
            show_labels=True,
        ),
        static=True,
    )
    for path, (color, label) in SERIES_STYLE.items():
        rec.log(path, rr.SeriesLines(colors=color, names=label), static=True)


def _send_series(recs, columns, rec) -> None:
    import rerun as rr

    def series(fn):
        return np.array([fn(r) for r in recs], dtype=np.float64)

    total = series(lambda r: r["reward"]["total"])
    for path, values in (
        ("/reward/step/task", series(lambda r: r["reward"]["task"])),
        ("/reward/step/comm", series(lambda r: r["reward"]["comm"])),
        ("/reward/step/total", total),
        ("/reward/cumulative", np.cumsum(total)),
        ("/planner/time_ms", 1e3 * series(lambda r: (r.get("planner") or {}).get("time_s", 0.0))),
    ):
        columns(path, rr.Scalars.columns(scalars=values))


def _send_belief(recs, columns, rec) -> None:
    import rerun as rr

    has = np.array([r["belief"] is not None for r in recs])
    if not has.any():
        return
    b = np.array([[r["belief"][g] for g in SUBGOALS] for r in recs if r["belief"] is not None])
    for j, g in enumerate(SUBGOALS):
        rec.log(
            f"/belief/{g}",
            rr.SeriesLines(colors=SUBGOAL_COLORS[g], names=f"Pr(x_H = {g})", widths=2.0),
            static=True,
        )
        columns(f"/belief/{g}", rr.Scalars.columns(scalars=b[:, j]), rows=has)
    columns(
        "/state/x_H_most_likely",
        rr.StateChange.columns(state=[SUBGOALS[j] for j in b.argmax(1)]),
        rows=has,
    )


def _send_dialogue(log: TrialLog, steps, t_ns, said, rec) -> None:
    """The dialogue (`replay.send_utterances`) and how the trial ended (`/events`)."""
    import rerun as rr

    send_utterances(log, said, rec)
    end = len(log.records) - 1
    if not log.complete:
        text, level = "log ends here: the writer did not finish", "WARN"
    elif log.records[-1]["terminated"]:
        text, level = "task complete: the three boxes are on the truck", "INFO"
    else:
        text, level = "step limit reached: task not completed", "WARN"
    rr.send_columns(
        "/events",
        indexes=[
            rr.TimeColumn("step", sequence=steps[[end]]),
            rr.TimeColumn("time", duration=t_ns[[end]]),
        ],
        columns=rr.TextLog.columns(
            text=[f"{dialogue_time(log.records[end]['t_s'])}  {text}"], level=[level]
        ),
        recording=rec,
    )


def make_blueprint(logs=()):
    """The grid beside the dialogue and the belief, the reward plots, the state lanes below."""
    import rerun.blueprint as rrb

    whole_trial, plot = whole_trial_axis(), plot_view

    grid = rrb.Spatial2DView(
        origin="/movers",
        name="Movers",
        visual_bounds=rrb.VisualBounds2D(x_range=[-0.8, 6.8], y_range=[-0.8, 7.4]),
    )
    dialogue = dialogue_view()
    belief = plot(
        "/belief",
        "Belief over x_H: box-1 red, box-2 blue, box-3 green, truck orange",
        axis_y=rrb.ScalarAxis(range=(0.0, 1.0)),
    )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                grid,
                rrb.Vertical(dialogue, belief, row_shares=[1, 1]),
                rrb.Vertical(
                    plot("/reward/cumulative", "Shared reward (cumulative)"),
                    plot("/reward/step", "Reward per step: total white, task grey, comm. teal"),
                    plot("/planner/time_ms", "Planning time (ms)"),
                ),
                column_shares=[1, 1, 1],
            ),
            rrb.StateTimelineView(origin="/state", name="States", time_view=whole_trial),
            row_shares=[4, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="expanded"),
        collapse_panels=False,
    )
