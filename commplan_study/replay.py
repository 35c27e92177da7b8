"""`commplan-study replay`: logged trials (MCAP, log schema v1) re-logged into Rerun.

One `rr.RecordingStream` per trial, named after the participant and the trial ("P03 02-CommPlan-r1"),
all under one application id, so the conditions of a participant open side by side in one viewer
and share one blueprint. Every step record becomes one row, on two timelines: `step` (sequence) and
`time` (duration, t_s of the log). Everything per step is sent in bulk with `rr.send_columns`, one
call per entity, so a trial converts in milliseconds.

Entities (ENTITIES lists the per-step ones; the tests check one row per step for each):

    /kitchen/grid, /kitchen/landmarks, /kitchen/robot/base          static: the workspace
    /kitchen/human/hand, /kitchen/human/subgoal                       the hand; arrow to true x_H
    /kitchen/robot/arm, /kitchen/robot/end_effector, /kitchen/robot/target
    /kitchen/cups, /kitchen/pitcher                                   cups filled/empty, juice level
    /dialogue/robot, /dialogue/human                                  TextLog, rows only when spoken
    /events                                                           collisions, safety stops, end
    /belief/L1../belief/L5, /belief/true_x_H, /state/x_H_most_likely  Pr(x_H), only if a belief is kept
    /reward/step/{task,comm,total}, /reward/cumulative, /comm/cost   reward parts, R_c of Eq. (1)
    /safety/collisions, /safety/safety_stops                          cumulative counts
    /planner/time_ms, /planner/effort
    /state/{x_H,human_stage,human_activity,robot_activity,robot_target,committed_intent}   lanes

Display coordinates: a cell (x, y) of planner.task is drawn at (x, -y), because y grows away from
the human and Rerun's 2-D views point y down: the human's side is at the bottom, the robot's base
(y = 3, off the grid) at the top.

With several logs, `--save OUT.rrd` writes ONE .rrd holding one recording per trial (and one
blueprint): each trial is first saved to its own file, then the rerun CLI shipped in the wheel
(`rerun rrd merge`) joins them, because the SDK has no sink that writes several recordings to one
file (two `FileSink`s on one path clobber each other, and concatenated .rrd files fail their CRC).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commplan_study.errors import BadInput
from commplan_study.files import check_output_file
from commplan_study.log import TrialLog, read_trial, summaries_agree, summarize_steps

APPLICATION_ID = "commplan-study"
SUBGOALS = ("L1", "L2", "L3", "L4", "L5")  # x_H: the belief's keys in the log (planner.comm.SUBGOALS)

# what every trial logs once per step (the dialogue, events and belief only when they exist)
ENTITIES = (
    "/kitchen/human/hand", "/kitchen/robot/arm", "/kitchen/robot/end_effector",
    "/kitchen/robot/target", "/kitchen/cups", "/kitchen/pitcher",
    "/reward/step/task", "/reward/step/comm", "/reward/step/total", "/reward/cumulative",
    "/comm/cost", "/safety/collisions", "/safety/safety_stops", "/planner/time_ms", "/planner/effort",
    "/state/human_stage", "/state/human_activity", "/state/robot_activity", "/state/robot_target",
    "/state/committed_intent",
)
BELIEF_ENTITIES = tuple(f"/belief/{g}" for g in SUBGOALS) + ("/state/x_H_most_likely",)
TRUTH_ENTITIES = ("/kitchen/human/subgoal", "/state/x_H", "/belief/true_x_H")

# one colour per landmark, shared by the kitchen and the belief series so L3 is the same green everywhere
LANDMARK_COLORS = {"L1": (228, 26, 28), "L2": (55, 126, 184), "L3": (77, 175, 74),
                   "L4": (152, 78, 163), "L5": (255, 127, 0), "L6": (166, 86, 40)}
LANDMARK_ROLES = {"L1": "cup 1 / cook", "L2": "cup 2 / cook", "L3": "cup 3 / wrap",
                  "L4": "cup 4 / wrap", "L5": "pantry", "L6": "juice refill"}
HAND_COLOR, ROBOT_COLOR = (30, 144, 255), (220, 20, 60)
JUICE, EMPTY_CUP = (255, 165, 0), (200, 200, 200)
CUP_OFFSET = np.array([0.3, -0.3])    # cups sit in the corner of their landmark cell, under the label
PITCHER_OFFSET = np.array([0.35, 0.0])


# --- geometry ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class KitchenGeometry:
    """The kitchen as drawn. Log metadata v1 records only the grid size, so the landmark cells and
    robot paths are the task's defaults unless the metadata's `task` record carries them."""

    grid: tuple[int, int]
    landmarks: dict
    robot_home: tuple[int, int]
    robot_paths: dict
    pitcher_capacity: int

    @classmethod
    def from_metadata(cls, metadata: dict) -> "KitchenGeometry":
        from planner.task import TaskParams  # a dataclass of defaults: building the MMDP is not needed

        p, task = TaskParams(), metadata.get("task") or {}
        landmarks = {k: tuple(v) for k, v in dict(task.get("landmarks", p.landmarks)).items()}
        paths = {k: tuple(tuple(c) for c in v) for k, v in dict(task.get("robot_paths", p.robot_paths)).items()}
        return cls(grid=tuple(task.get("grid", p.grid)), landmarks=landmarks,
                   robot_home=tuple(task.get("robot_home", p.robot_home)), robot_paths=paths,
                   pitcher_capacity=int(task.get("pitcher_capacity", p.pitcher_capacity)))


def display_xy(cells) -> np.ndarray:
    """Task cells (x, y) -> 2-D view coordinates (x, -y): human side at the bottom."""
    a = np.asarray(cells, dtype=np.float32).reshape(-1, 2)
    return a * np.array([1.0, -1.0], dtype=np.float32)


# --- reading -----------------------------------------------------------------------------------


def load_logs(paths) -> list[TrialLog]:
    """Read every log before anything is sent, so a bad file stops the command before a viewer
    opens or a file is written. Incomplete logs are kept (up to their last complete step) and
    reported on stderr."""
    logs = []
    for p in paths:
        log = read_trial(p, verify=False)  # a replay must show a damaged trial, so only warn below
        if log.summary is not None and log.complete:
            bad = summaries_agree(log.summary, summarize_steps(log.records, log.timestep_s))
            if bad:
                _warn(f"{log.path}: summary disagrees with its steps in field(s) {', '.join(bad)}")
        if not log.complete:
            why = "; ".join(log.problems) or "no summary"
            _warn(f"{log.path}: incomplete log ({why}): replaying its {len(log.records)} complete steps")
        logs.append(log)
    return logs


def _warn(text: str) -> None:
    print(f"commplan-study replay: warning: {text}", file=sys.stderr)


def recording_name(log: TrialLog) -> str:
    """'P03 02-CommPlan-r1': the participant and the trial as the study directory names it."""
    m = log.metadata
    label = "training" if m.get("training") else f"{m.get('condition', '?')}-r{m.get('repetition', 1)}"
    name = f"{int(m.get('position', 1)):02d}-{label}"
    if m.get("participant"):
        name = f"{m['participant']} {name}"
    return name if log.complete else f"{name} (incomplete)"


def _unique_names(logs: list[TrialLog]) -> list[str]:
    """Recording names; two logs of the same trial (e.g. reruns) get their file names appended."""
    names = [recording_name(log) for log in logs]
    counts = Counter(names)
    return [f"{n} [{log.path.name}]" if counts[n] > 1 else n for n, log in zip(names, logs)]


# --- the recording -----------------------------------------------------------------------------


def send_trial(log: TrialLog, rec, name: str | None = None) -> None:
    """Send one trial to the recording stream `rec`: static kitchen, then each entity in bulk."""
    import rerun as rr

    recs = log.records
    n = len(recs)
    geo = KitchenGeometry.from_metadata(log.metadata)
    rec.send_recording_name(name or recording_name(log))
    _send_properties(log, rec)
    _send_static(geo, rec)
    if n == 0:
        return
    steps = np.fromiter((r["step"] for r in recs), dtype=np.int64, count=n)
    t_ns = _duration(np.fromiter((r["t_s"] for r in recs), dtype=np.float64, count=n))
    index = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("time", duration=t_ns)]

    def columns(path, cols, rows=None):
        """send_columns on all steps, or on the subset `rows` (a boolean mask)."""
        idx = index if rows is None else [rr.TimeColumn("step", sequence=steps[rows]),
                                          rr.TimeColumn("time", duration=t_ns[rows])]
        rr.send_columns(path, indexes=idx, columns=cols, recording=rec)

    _send_kitchen(recs, geo, columns, rec)
    _send_series(recs, columns)
    _send_states(recs, columns)
    _send_belief(recs, columns, rec)
    _send_dialogue(log, steps, t_ns, rec)


def _duration(seconds: np.ndarray) -> np.ndarray:
    """Seconds as timedelta64[ns], rounded: Rerun truncates float seconds (33.3 s -> 33.299999999)."""
    return np.round(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def _send_properties(log: TrialLog, rec) -> None:
    """The trial's identity and summary as recording properties (shown in the viewer's recording
    panel), so a screenshot or an .rrd says which trial it is."""
    import rerun as rr

    m = log.metadata
    keep = ("study", "participant", "condition", "repetition", "position", "training", "seed",
            "human_source", "package_version", "schema_version")
    values = {k: m[k] for k in keep if isinstance(m.get(k), (str, int, float, bool))}
    values["log"] = str(log.path)
    values["log_complete"] = log.complete
    for k, v in (log.summary or {}).items():
        values[f"summary_{k}"] = v
    rec.send_property("trial", rr.AnyValues(**values))


def _send_static(geo: KitchenGeometry, rec) -> None:
    import rerun as rr

    nx, ny = geo.grid
    xs, ys = np.arange(nx + 1) - 0.5, -(np.arange(ny + 1) - 0.5)
    strips = [[(x, ys[0]), (x, ys[-1])] for x in xs] + [[(xs[0], y), (xs[-1], y)] for y in ys]
    rec.log("/kitchen/grid", rr.LineStrips2D(strips, colors=(90, 90, 90), radii=0.01, draw_order=0),
            static=True)
    names = sorted(geo.landmarks)
    rec.log("/kitchen/landmarks",
            rr.Boxes2D(centers=display_xy([geo.landmarks[k] for k in names]), half_sizes=(0.45, 0.45),
                       colors=[LANDMARK_COLORS.get(k, (128, 128, 128)) for k in names],
                       labels=[f"{k} {LANDMARK_ROLES.get(k, '')}".strip() for k in names],
                       show_labels=True, radii=0.02, draw_order=1), static=True)
    rec.log("/kitchen/robot/base", rr.Boxes2D(centers=display_xy(geo.robot_home), half_sizes=(0.45, 0.3),
                                              colors=ROBOT_COLOR, labels="robot base", show_labels=True,
                                              radii=0.02, draw_order=1), static=True)
    for path, color, name in (("/reward/step/task", (120, 120, 120), "task"),
                              ("/reward/step/comm", (0, 150, 136), "communication"),
                              ("/reward/step/total", (0, 0, 0), "total"),
                              ("/reward/cumulative", (0, 0, 0), "shared reward"),
                              ("/comm/cost", (0, 150, 136), "R_c + commitment"),
                              ("/safety/collisions", (200, 0, 0), "collisions"),
                              ("/safety/safety_stops", (255, 160, 0), "safety stops"),
                              ("/planner/time_ms", (63, 81, 181), "planning time (ms)"),
                              ("/planner/effort", (121, 85, 72), "search effort")):
        rec.log(path, rr.SeriesLines(colors=color, names=name), static=True)


def _send_kitchen(recs, geo: KitchenGeometry, columns, rec) -> None:
    import rerun as rr

    # what does not change over a trial (colour, size, label, draw order) is logged once, static;
    # only what moves goes into the per-step columns (a third of the bytes and of the time)
    for path, arch in (
        ("/kitchen/human/hand", rr.Points2D.from_fields(colors=HAND_COLOR, radii=0.28, labels="hand",
                                                        draw_order=5.0)),
        ("/kitchen/robot/end_effector", rr.Points2D.from_fields(colors=ROBOT_COLOR, radii=0.22,
                                                                labels="robot", draw_order=6.0)),
        ("/kitchen/robot/arm", rr.LineStrips2D.from_fields(colors=ROBOT_COLOR, radii=0.06, draw_order=4.0)),
        ("/kitchen/robot/target", rr.Boxes2D.from_fields(half_sizes=(0.49, 0.49), colors=ROBOT_COLOR,
                                                         radii=0.05, draw_order=3.0)),
        ("/kitchen/cups", rr.Points2D.from_fields(radii=0.14, draw_order=2.0)),
        ("/kitchen/pitcher", rr.Boxes2D.from_fields(colors=JUICE, draw_order=2.0)),
        ("/kitchen/human/subgoal", rr.Arrows2D.from_fields(colors=(*HAND_COLOR, 110), radii=0.03)),
    ):
        rec.log(path, arch, static=True)
    n = len(recs)
    states = [r["state"] for r in recs]
    hand = display_xy([s["human_cell"] for s in states])
    columns("/kitchen/human/hand", rr.Points2D.columns(positions=hand))
    columns("/kitchen/robot/end_effector",
            rr.Points2D.columns(positions=display_xy([s["robot"]["end_effector"] for s in states])))
    # the arm: base, then the waypoints of its current target up to its progress (the joint-space
    # path of planner.task, which the end effector alone does not show). Strips are padded to one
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
    # the target: a box around its landmark cell, or an empty row while the robot has none
    targets = [s["robot"]["target"] for s in states]
    aimed = [t for t in targets if t is not None]
    columns("/kitchen/robot/target", rr.Boxes2D.columns(
        centers=display_xy([geo.landmarks[t] for t in aimed]),
        labels=[f"robot target {t}" for t in aimed]).partition([int(t is not None) for t in targets]))
    cups = display_xy([geo.landmarks[f"L{i + 1}"] for i in range(4)]) + CUP_OFFSET
    filled = np.array([s["cups_filled"] for s in states], dtype=bool).reshape(n, 4)
    colors = np.where(filled[..., None], np.array(JUICE, np.uint8), np.array(EMPTY_CUP, np.uint8))
    columns("/kitchen/cups", rr.Points2D.columns(
        positions=np.tile(cups, (n, 1)), colors=colors.reshape(-1, 3),
        labels=np.where(filled, "full", "empty").ravel()).partition([4] * n))
    # the pitcher as a bar beside L6 whose height is the juice level (0..capacity)
    level = np.array([s["pitcher"] for s in states], dtype=np.float32)
    half_h = 0.4 * level / max(geo.pitcher_capacity, 1)
    bottom = display_xy(geo.landmarks["L6"])[0] + PITCHER_OFFSET + np.array([0.0, 0.4])
    columns("/kitchen/pitcher", rr.Boxes2D.columns(
        centers=np.column_stack([np.full(n, bottom[0]), bottom[1] - half_h]),
        half_sizes=np.column_stack([np.full(n, 0.08), np.maximum(half_h, 0.01)]),
        labels=[f"pitcher {int(v)}/{geo.pitcher_capacity}" for v in level]))
    # the human's true subgoal x_H, as an arrow from the hand, where the log knows it
    truth = [r["human"]["subgoal"] for r in recs]
    known = np.array([g in geo.landmarks for g in truth])
    if known.any():
        goal = display_xy([geo.landmarks[g] for g, ok in zip(truth, known) if ok])
        columns("/kitchen/human/subgoal", rr.Arrows2D.columns(
            origins=hand[known], vectors=goal - hand[known],
            labels=[f"x_H = {g}" for g, ok in zip(truth, known) if ok]), rows=known)


def _send_series(recs, columns) -> None:
    import rerun as rr

    def series(key_fn):
        return np.fromiter((key_fn(r) for r in recs), dtype=np.float64, count=len(recs))

    r_task, r_comm = series(lambda r: r["reward"]["task"]), series(lambda r: r["reward"]["comm"])
    r_total = series(lambda r: r["reward"]["total"])
    for path, values in (("/reward/step/task", r_task), ("/reward/step/comm", r_comm),
                         ("/reward/step/total", r_total), ("/reward/cumulative", np.cumsum(r_total)),
                         ("/comm/cost", r_comm),
                         ("/safety/collisions", np.cumsum(series(lambda r: bool(r["collision"])))),
                         ("/safety/safety_stops", np.cumsum(series(lambda r: bool(r["safety_stop"])))),
                         ("/planner/time_ms", 1e3 * series(lambda r: r["planner"].get("time_s", 0.0))),
                         ("/planner/effort", series(lambda r: r["planner"].get("effort", 0)))):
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
        columns("/state/x_H", rr.StateChange.columns(state=[g for g in truth if g is not None]),
                rows=known)


def _send_belief(recs, columns, rec) -> None:
    """Pr(x_H) per subgoal, where the policy keeps a belief (the greedy robot does not), and
    the true x_H drawn as a marker on the line of its subgoal, at the height the robot gives it."""
    import rerun as rr

    has = np.array([r["belief"] is not None for r in recs])
    if not has.any():
        return
    for g in SUBGOALS:
        rec.log(f"/belief/{g}", rr.SeriesLines(colors=LANDMARK_COLORS[g], names=f"Pr(x_H = {g})",
                                               widths=2.0), static=True)
    rec.log("/belief/true_x_H", rr.SeriesPoints(names="Pr(true x_H)", colors=(0, 0, 0),
                                                markers="diamond", marker_sizes=3.0), static=True)
    b = np.array([[float(r["belief"].get(g, math.nan)) for g in SUBGOALS] for r in recs if r["belief"]
                  is not None])
    for j, g in enumerate(SUBGOALS):
        columns(f"/belief/{g}", rr.Scalars.columns(scalars=b[:, j]), rows=has)
    # the robot's best guess as a state lane under the true x_H lane: where they differ, it is wrong.
    # (No bar chart of the current belief: the SDK cannot send tensors, hence BarChart, in bulk.)
    columns("/state/x_H_most_likely", rr.StateChange.columns(state=[SUBGOALS[j] for j in b.argmax(1)]),
            rows=has)
    truth = [r["human"]["subgoal"] for r, h in zip(recs, has) if h]
    known = np.array([g in SUBGOALS for g in truth])
    if known.any():
        p_true = np.array([b[i, SUBGOALS.index(g)] for i, g in enumerate(truth) if g in SUBGOALS])
        rows = has.copy()
        rows[has] = known
        columns("/belief/true_x_H", rr.Scalars.columns(scalars=p_true), rows=rows)


def _send_dialogue(log: TrialLog, steps, t_ns, rec) -> None:
    """Utterances from /commplan/comm (the text the person saw or said), and the events a reader
    looks for (collisions, safety stops, how the trial ended) in one text log."""
    import rerun as rr

    dt = log.timestep_s
    last = int(steps[-1])
    by_speaker: dict[str, list[tuple[int, str]]] = {}
    for u in log.utterances:
        ts = u["timestamp"]["sec"] + u["timestamp"]["nsec"] * 1e-9
        k = int(round(ts / dt))
        if k <= last:  # a killed writer may have logged an utterance of a step it never finished
            by_speaker.setdefault(u.get("name") or "unknown", []).append((k, u["message"]))
    for speaker, rows in by_speaker.items():
        ks = np.array([k for k, _ in rows], dtype=np.int64)
        rr.send_columns(f"/dialogue/{speaker}",
                        indexes=[rr.TimeColumn("step", sequence=ks), rr.TimeColumn("time", duration=_duration(ks * dt))],
                        columns=rr.TextLog.columns(text=[f"{speaker}: {m}" for _, m in rows],
                                                   level=["INFO"] * len(rows)),
                        recording=rec)
    events = []
    for i, r in enumerate(log.records):
        if r["collision"]:
            events.append((i, f"collision: hand at {r['state']['human_cell']}, robot at "
                              f"{r['state']['robot']['end_effector']}", "ERROR"))
        if r["safety_stop"]:
            events.append((i, "safety stop: hand within the safety radius of the arm", "WARN"))
    end = len(log.records) - 1
    if not log.complete:
        events.append((end, "log ends here: the writer did not finish (" + "; ".join(log.problems) + ")",
                       "WARN"))
    elif log.records[-1]["terminated"]:
        events.append((end, "task complete: all four meals done", "INFO"))
    else:
        events.append((end, "step limit reached: task not completed", "WARN"))
    if events:
        rows = np.array([e[0] for e in events])
        rr.send_columns("/events", indexes=[rr.TimeColumn("step", sequence=steps[rows]),
                                            rr.TimeColumn("time", duration=t_ns[rows])],
                        columns=rr.TextLog.columns(text=[e[1] for e in events],
                                                   level=[e[2] for e in events]),
                        recording=rec)


def make_blueprint():
    """Kitchen large on the left with the state lanes under it; dialogue and belief in the middle;
    reward, safety and planner plots on the right; time panel open, side panels collapsed."""
    import rerun.blueprint as rrb

    kitchen = rrb.Spatial2DView(origin="/kitchen", name="Kitchen",
                                visual_bounds=rrb.VisualBounds2D(x_range=[-0.9, 4.9], y_range=[-3.7, 0.9]))
    states = rrb.StateTimelineView(origin="/state", name="States")
    dialogue = rrb.TextLogView(origin="/", contents=["/dialogue/**", "/events"], name="Dialogue and events")
    belief = rrb.TimeSeriesView(origin="/belief", contents=[f"/belief/{g}" for g in SUBGOALS] + ["/belief/true_x_H"],
                                name="Belief over x_H", axis_y=rrb.ScalarAxis(range=(0.0, 1.0)))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(kitchen, states, row_shares=[3, 1]),
            rrb.Vertical(dialogue, belief, row_shares=[1, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/reward/cumulative", name="Shared reward (cumulative)"),
                rrb.TimeSeriesView(origin="/", contents=["/reward/step/**", "/comm/cost"],
                                   name="Reward per step"),
                rrb.TimeSeriesView(origin="/safety", name="Collisions and safety stops"),
                rrb.Tabs(rrb.TimeSeriesView(origin="/planner/time_ms", name="Planning time (ms)"),
                         rrb.TimeSeriesView(origin="/planner/effort", name="Search effort")),
            ),
            column_shares=[5, 3, 3],
        ),
        rrb.TimePanel(state="expanded"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        collapse_panels=False,
    )


def _new_recording():
    import rerun as rr

    # send_properties=False: the SDK's own properties (start time) are not the trial's; ours are
    return rr.RecordingStream(APPLICATION_ID, send_properties=False)


# --- sinks ---------------------------------------------------------------------------------------


def _rerun_cli() -> str:
    """The rerun binary shipped in the rerun-sdk wheel (what `python -m rerun` runs)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    return os.environ.get("RERUN_CLI_PATH", str(exe))


def check_save_path(out: Path) -> None:
    """`out` can take an .rrd recording (BadInput naming the field `save` if not)."""
    if out.suffix != ".rrd" and not out.is_dir():
        raise BadInput("expected a file name ending in .rrd", field="save", value=out)
    check_output_file(out, ".rrd", field="save")


def save_rrd(logs: list[TrialLog], out: str | os.PathLike) -> Path:
    """Write all trials to one .rrd (one recording each, one default blueprint), atomically: the
    file appears complete or not at all."""
    out = Path(out)
    check_save_path(out)
    blueprint = make_blueprint()
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as tmp:
        parts = []
        for i, (log, name) in enumerate(zip(logs, _unique_names(logs))):
            part = Path(tmp) / f"{i:04d}.rrd"
            rec = _new_recording()
            # the blueprint belongs to the application, so the first recording carries it for all
            rec.save(part, default_blueprint=blueprint if i == 0 else None)
            send_trial(log, rec, name)
            rec.flush()
            rec.disconnect()  # closes the file sink: writes the footer
            parts.append(part)
        if len(parts) == 1:
            staged = parts[0]
        else:
            staged = Path(tmp) / "merged.rrd"
            done = subprocess.run([_rerun_cli(), "rrd", "merge", "-o", str(staged), *map(str, parts)],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"rerun rrd merge failed: {done.stderr.strip()[-500:]}")
        os.replace(staged, out)
    return out


def _stream(logs: list[TrialLog], attach_first, where: str):
    """Send every trial as its own recording over gRPC. The first trial's stream attaches (spawns
    a viewer, hosts a server or connects: `attach_first(rec, blueprint) -> url`); the others
    connect to that URL. Returns the first stream: a stream that hosts the server must live on."""
    blueprint = make_blueprint()
    first, url = None, None
    for log, name in zip(logs, _unique_names(logs)):
        rec = _new_recording()
        if first is None:
            first, url = rec, attach_first(rec, blueprint)
        else:
            rec.connect_grpc(url, default_blueprint=blueprint)
        send_trial(log, rec, name)
        try:
            rec.flush()
        except RuntimeError as exc:  # the SDK's only signal that nobody is listening at `url`
            raise BadInput(f"{where}: no Rerun viewer or server answered at {url} ({exc})") from None
        if rec is not first:
            rec.disconnect()
    return first, url


def stream_to(logs: list[TrialLog], url: str) -> None:
    """Stream every trial to a running viewer or gRPC proxy at `url`."""
    def connect(rec, blueprint):
        rec.connect_grpc(url, default_blueprint=blueprint)
        return url

    first, _ = _stream(logs, connect, f"--connect {url}")
    first.disconnect()


def spawn_viewer(logs: list[TrialLog], port: int) -> None:
    """Start a native viewer (or reuse the one listening on `port`) and stream every trial to it."""
    def spawn(rec, blueprint):
        rec.spawn(port=port, default_blueprint=blueprint)
        return f"rerun+http://127.0.0.1:{port}/proxy"

    first, _ = _stream(logs, spawn, f"viewer on port {port}")
    first.disconnect()


def serve(logs: list[TrialLog], *, grpc_port: int, web_port: int, open_browser: bool) -> None:
    """Host a gRPC proxy holding the trials and a web viewer connected to it; run until Ctrl-C."""
    import rerun as rr

    host, url = _stream(logs, lambda rec, bp: rec.serve_grpc(grpc_port=grpc_port, default_blueprint=bp),
                        f"--serve on port {grpc_port}")
    rr.serve_web_viewer(web_port=web_port, open_browser=open_browser, connect_to=url)
    print(f"serving {len(logs)} recording(s): web viewer http://localhost:{web_port}/?url={url} , "
          f"gRPC {url} (a native viewer: rerun {url}); Ctrl-C stops", file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        host.disconnect()
