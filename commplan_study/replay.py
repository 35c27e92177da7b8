"""`commplan-study replay`: logged trials (MCAP, log schema v1) re-logged into Rerun.

One `rr.RecordingStream` per trial, named after the participant and the trial ("P03 02-CommPlan-r1"),
all under one application id, so the conditions of a participant open side by side in one viewer
and share one blueprint. Every step record becomes one row, on two timelines: `step` (sequence) and
`time` (duration, t_s of the log). Everything per step is sent in bulk with `rr.send_columns`, one
call per entity, so a trial converts in milliseconds.

A trial is drawn in its domain's scene (`Domain.rerun_scene`: what a log becomes in a recording
stream, and the viewer's layout; the kitchen's is `domains.kitchen.replay`, Movers'
`domains.movers.replay`); this module is what every scene shares: reading the logs, naming the
recordings, the dialogue, the plots' axes and views, and the sinks (files, a viewer, a server).

With several logs, `--save DIR` writes one .rrd per trial into DIR, named by recording id: the
Rerun 0.41 viewer loads a local .rrd through its "Viewer catalog" as ONE segment, so a file holding
several recordings opens on one of them (a different one each time) with no way to pick another,
while `rerun DIR/*.rrd` lists every trial in its Sources panel.

Servers (`--serve`, and the viewer spawned by default) are the `rerun` executable of the wheel run
with `--bind`, 127.0.0.1 unless `--host` says otherwise: the SDK's `serve_grpc`, `serve_web_viewer`
and `spawn` take no bind address and listen on 0.0.0.0.
"""

from __future__ import annotations

import ipaddress
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections import Counter
from pathlib import Path

import numpy as np

from commplan_study.errors import BadInput
from commplan_study.vocabulary import CONDITION_REGISTRY
from commplan_study.files import check_output_file
from commplan_study.log import TrialLog, read_trial, summaries_agree, summarize_steps

APPLICATION_ID = "commplan-study"


# the viewer's dark background (the default theme of Rerun 0.41 and of 0.47, measured on
# screenshots): every series and marker is drawn at WCAG non-text contrast >= 3 against it. (0.47's
# web viewer follows the browser: under a light preference it is light, and the white series fade)
VIEWER_BACKGROUND = (13, 13, 13)
LIGHT = (245, 245, 245)  # white lines and text
INCOMPLETE_MARK = (
    "\u26a0"  # leads the name of an incomplete trial, so a cut-off name still shows it
)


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
            _warn(
                f"{log.path}: incomplete log ({why}): replaying its {len(log.records)} complete steps"
            )
        logs.append(log)
    return logs


def _warn(text: str) -> None:
    print(f"commplan-study replay: warning: {text}", file=sys.stderr)


def recording_name(log: TrialLog) -> str:
    """'P03 02-CommPlan-r1': the participant and the trial as the study directory names it;
    '\u26a0 P03 02-CommPlan-r1 (incomplete)' for a log whose writer did not finish."""
    m = log.metadata
    label = (
        "training" if m.get("training") else f"{m.get('condition', '?')}-r{m.get('repetition', 1)}"
    )
    name = f"{int(m.get('position', 1)):02d}-{label}"
    if m.get("participant"):
        name = f"{m['participant']} {name}"
    return name if log.complete else f"{INCOMPLETE_MARK} {name} (incomplete)"


# the viewer's recording list shows about 12 characters of a name (Rerun 0.41 cannot widen the
# panel from a blueprint): the list shows the conditions abbreviated, the title under the kitchen
# the full name
PICKER_ABBREVIATIONS = {
    # longest first: Oracle-params before Oracle
    **{
        f"-{c.name}-": f"-{c.abbreviation}-"
        for c in sorted(CONDITION_REGISTRY.values(), key=lambda c: -len(c.name))
    },
    "-training": "-train",
    " (incomplete)": "",
}


def picker_label(name: str) -> str:
    """'P03 02-CP-r1' for 'P03 02-CommPlan-r1': the name in the viewer's recording list, whose
    first 12 characters tell the trials of a participant apart ('⚠' leads an incomplete one)."""
    for long, short in PICKER_ABBREVIATIONS.items():
        name = name.replace(long, short)
    return name


def recording_id(name: str) -> str:
    """The name as an id, in the recording list's short form ('P03-02-CP-r1',
    'P03-02-CP-r1-incomplete'; also the .rrd's file name): the viewer lists an .rrd it has not
    loaded yet by its recording id, and shows about ten characters of it."""
    incomplete = INCOMPLETE_MARK in name
    label = picker_label(name).replace(INCOMPLETE_MARK, "")
    kept = "".join(c if c.isalnum() or c in "-_." else "-" for c in label)
    return "-".join(
        [part for part in kept.split("-") if part] + (["incomplete"] if incomplete else [])
    )


def unique_names(logs: list[TrialLog]) -> list[str]:
    """Recording names; two logs of the same trial (e.g. reruns) get their file names appended."""
    names = [recording_name(log) for log in logs]
    counts = Counter(names)
    return [f"{n} [{log.path.name}]" if counts[n] > 1 else n for n, log in zip(names, logs)]


def describe(logs: list[TrialLog], names: list[str]) -> list[dict]:
    return [
        {
            "name": n,
            "recording_id": recording_id(n),
            "log": str(log.path),
            "steps": len(log.records),
            "complete": log.complete,
        }
        for log, n in zip(logs, names)
    ]


# --- the recording -----------------------------------------------------------------------------


def duration(seconds: np.ndarray) -> np.ndarray:
    """Seconds as timedelta64[ns], rounded: Rerun truncates float seconds (33.3 s -> 33.299999999)."""
    return (
        np.round(np.asarray(seconds, dtype=np.float64) * 1e9)
        .astype(np.int64)
        .astype("timedelta64[ns]")
    )


def utterances(log: TrialLog, last: int) -> dict[str, list[tuple[int, str]]]:
    """Each speaker's utterances (from /commplan/comm: the text the person saw or said) as
    (step, text), up to the step `last`."""
    out: dict[str, list[tuple[int, str]]] = {}
    for u in log.utterances:
        ts = u["timestamp"]["sec"] + u["timestamp"]["nsec"] * 1e-9
        k = int(round(ts / log.timestep_s))
        if k <= last:  # a killed writer may have logged an utterance of a step it never finished
            out.setdefault(u.get("name") or "unknown", []).append((k, u["message"]))
    return out


def shown(rows: list[tuple[int, str]], n: int, dt: float, hold_s) -> list[str | None]:
    """What is on screen at each of `n` steps, given utterances `rows` (step, text): each from
    its step for `hold_s(text)` seconds or until the next one, whichever comes first."""
    out: list[str | None] = [None] * n
    for j, (k, text) in enumerate(rows):
        until = k + max(1, int(round(hold_s(text) / dt)))
        if j + 1 < len(rows):
            until = min(until, rows[j + 1][0])
        for i in range(max(k, 0), min(until, n)):
            out[i] = text
    return out


def send_utterances(log: TrialLog, said: dict, rec) -> None:
    """Each speaker's utterances (`utterances`: the text the person saw or said) as the text log
    `/dialogue/SPEAKER`, a row at each one's step and time."""
    import rerun as rr

    dt = log.timestep_s
    for speaker, rows in said.items():
        ks = np.array([k for k, _ in rows], dtype=np.int64)
        rr.send_columns(
            f"/dialogue/{speaker}",
            indexes=[
                rr.TimeColumn("step", sequence=ks),
                rr.TimeColumn("time", duration=duration(ks * dt)),
            ],
            columns=rr.TextLog.columns(
                text=[f"{dialogue_time(k * dt)}  {speaker}: {m}" for k, m in rows],
                level=["INFO"] * len(rows),
            ),
            recording=rec,
        )


def trial_title(log: TrialLog, name: str, completed: str, not_completed: str) -> str:
    """What a scene says under its map: the full trial name and how the log ends, in the
    domain's words (the viewer's recording list has room for a dozen characters)."""
    if not log.complete:
        return f"{name}: the log ends after {len(log.records)} steps"
    s = log.summary or {}
    end = completed if s.get("completed") else not_completed
    return f"{name}: {end}, {s.get('steps', len(log.records))} steps"


def grid_strips(nx: int, ny: int, y_sign: float = 1.0):
    """(the line strips, xs, ys) of an nx x ny grid of unit cells centred on integer points, y
    scaled by y_sign (the kitchen draws y downward): xs and ys are the lines' coordinates."""
    xs, ys = np.arange(nx + 1) - 0.5, y_sign * (np.arange(ny + 1) - 0.5)
    strips = [[(x, ys[0]), (x, ys[-1])] for x in xs] + [[(xs[0], y), (xs[-1], y)] for y in ys]
    return strips, xs, ys


def dialogue_time(t_s: float) -> str:
    """The task time that leads a dialogue or event text: '  7.8 s', '112.5 s'."""
    return f"{t_s:5.1f} s"


def whole_trial_axis():
    """A time axis from the trial's start (0) to its end, for every plot and lane of a replay."""
    import rerun.blueprint as rrb

    return rrb.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(0), end=rrb.TimeRangeBoundary.infinite()
        )
    )


def plot_view(origin: str, name: str, **kw):
    """A time-series view over the whole trial, without a legend (the viewer draws it inside
    the plot, over the lines): its title names its colours."""
    import rerun.blueprint as rrb

    return rrb.TimeSeriesView(
        origin=origin,
        name=name,
        axis_x=whole_trial_axis(),
        plot_legend=rrb.PlotLegend(visible=False),
        **kw,
    )


def dialogue_view():
    """The dialogue and the events (`/dialogue/**`, `/events`), the text alone, which starts with
    its time: the viewer sizes a column to its header, so a `time` column shows "+4…"; the
    entity path and level columns took a third of the width (the level shows as the row's
    colour, and every text says who spoke)."""
    import rerun.blueprint as rrb

    return rrb.TextLogView(
        origin="/",
        contents=["/dialogue/**", "/events"],
        name="Dialogue and events (whole trial)",
        columns=rrb.TextLogColumns(
            timeline_columns=[
                rrb.encodings.TimelineColumn(visible=False, timeline=t) for t in ("step", "time")
            ],
            text_log_columns=[
                rrb.encodings.TextLogColumn(kind=k, visible=k == "Body")
                for k in ("Body", "EntityPath", "LogLevel")
            ],
        ),
    )


def _new_recording(name: str):
    import rerun as rr

    # send_properties=False: the SDK's own properties (start time) are not the trial's; ours are
    return rr.RecordingStream(
        APPLICATION_ID, recording_id=recording_id(name), send_properties=False
    )


# --- sinks ---------------------------------------------------------------------------------------


def _rerun_cli() -> str:
    """The rerun binary shipped in the rerun-sdk wheel (what `python -m rerun` runs)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / (
        "rerun.exe" if sys.platform.startswith("win") else "rerun"
    )
    return os.environ.get("RERUN_CLI_PATH", str(exe))


def saves_one_file(out: Path) -> bool:
    """`--save OUT` names one .rrd file (OUT ends in .rrd and is no directory); otherwise OUT is
    a directory (existing, or made in an existing one) that gets one .rrd per trial."""
    return out.suffix == ".rrd" and not out.is_dir()


def check_save_path(out: Path, n_logs: int, overwrite: bool = False) -> None:
    """`out` can take the recordings of `n_logs` logs: a directory (one .rrd per trial, for one
    log or several) or, for one log, an .rrd file (not an existing one unless `overwrite`);
    BadInput naming the field `save` if not."""
    if saves_one_file(out):
        if n_logs > 1:
            raise BadInput(
                f"{n_logs} logs are saved one .rrd per trial (the Rerun viewer opens one "
                f"recording of a file), so --save takes a directory for them, e.g. "
                f"--save {out.with_suffix('')}",
                field="save",
                value=out,
            )
        check_output_file(out, ".rrd", field="save", overwrite=overwrite)
        return
    if out.exists() and not out.is_dir():
        raise BadInput(
            "exists and is not a directory; expected a directory or a new file name ending in .rrd",
            field="save",
            value=out,
        )
    if out.suffix and not out.exists():
        raise BadInput(
            "expected a directory or a file name ending in .rrd", field="save", value=out
        )
    parent = out if out.is_dir() else out.parent
    if not parent.is_dir():
        raise BadInput(f"directory {parent} does not exist", field="save", value=out)
    if not os.access(parent, os.W_OK):
        raise BadInput(f"directory {parent} is not writable", field="save", value=out)


def scene_of(logs: list[TrialLog]):
    """(send(log, rec, name), make_blueprint(logs)) of the logs' domain (`Domain.rerun_scene`).
    Logs of two domains are refused (one blueprint shows them side by side)."""
    from commplan_study import registry

    names = sorted({registry.of_metadata(log.metadata) for log in logs}) or [registry.DEFAULT]
    if len(names) > 1:
        raise BadInput(f"the logs are of {' and '.join(names)}: replay the trials of one task")
    scene = registry.get(names[0]).rerun_scene()
    if scene is None:
        raise BadInput(f"the {names[0]} domain has no replay scene", field="task.domain")
    return scene


def save_rrd(logs: list[TrialLog], out: str | os.PathLike, overwrite: bool = False) -> list[Path]:
    """An .rrd file `out` (one log), or a directory `out`: `out`/<recording id>.rrd, one per
    trial, each with the default blueprint, in the scene of the logs' domain (`scene_of`).
    Written atomically: every file appears complete, or none does."""
    out = Path(out)
    check_save_path(out, len(logs), overwrite)
    send, blueprint = scene_of(logs)
    try:
        return _save_rrd(logs, out, send, blueprint)
    except OSError as exc:  # a directory that says writable and is not (/proc), a full disk
        raise BadInput(
            f"cannot write there ({exc.strerror or exc})", field="save", value=out
        ) from None


def _save_rrd(logs: list[TrialLog], out: Path, send, make_blueprint) -> list[Path]:
    names = unique_names(logs)
    one_file = saves_one_file(out)
    targets = [out] if one_file else [out / f"{recording_id(n)}.rrd" for n in names]
    taken = [] if one_file else [t for t in targets if t.exists()]
    if taken:
        raise BadInput(
            f"{taken[0].name} exists already"
            + (f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""),
            field="save",
            value=out,
        )
    blueprint = make_blueprint(logs)
    staging = out if out.is_dir() else out.parent
    with tempfile.TemporaryDirectory(dir=staging, prefix=f".{out.name}.") as tmp:
        staged = []
        for i, (log, name) in enumerate(zip(logs, names)):
            part = Path(tmp) / f"{i:04d}.rrd"
            rec = _new_recording(name)
            rec.save(part, default_blueprint=blueprint)
            send(log, rec, name)
            rec.flush()
            rec.disconnect()  # closes the file sink: writes the footer
            staged.append(part)
        if not one_file:
            out.mkdir(exist_ok=True)
        for part, target in zip(staged, targets):
            os.replace(part, target)
    return targets


def stream(logs: list[TrialLog], url: str, where: str) -> None:
    """Send every trial as its own recording over gRPC to the viewer or proxy at `url`."""
    send, make = scene_of(logs)
    blueprint = make(logs)
    for log, name in zip(logs, unique_names(logs)):
        rec = _new_recording(name)
        rec.connect_grpc(url, default_blueprint=blueprint)
        send(log, rec, name)
        try:
            rec.flush()
        except RuntimeError as exc:  # the SDK's only signal that nobody is listening at `url`
            raise BadInput(
                f"{where}: no Rerun viewer or server answered at {url} ({exc})"
            ) from None
        rec.disconnect()


# --- servers: the rerun executable, bound to one address ----------------------------------------


def _url_host(host: str, *, local: bool) -> str:
    """The host part of a URL for a server bound to `host`: this machine's loopback (`local`) or
    the name other machines reach it by. A wildcard address has no one address, so others get the
    host name."""
    ip = ipaddress.ip_address(host)
    if ip.is_unspecified:
        h = ("::1" if ip.version == 6 else "127.0.0.1") if local else socket.gethostname()
    else:
        h = host
    return f"[{h}]" if ":" in h else h


def grpc_url(host: str, port: int, *, local: bool = False) -> str:
    return f"rerun+http://{_url_host(host, local=local)}:{port}/proxy"


def web_url(host: str, web_port: int, grpc_port: int) -> str:
    query = urllib.parse.quote(grpc_url(host, grpc_port), safe="")
    return f"http://{_url_host(host, local=False)}:{web_port}/?url={query}"


def warn_if_exposed(host: str) -> None:
    if not ipaddress.ip_address(host).is_loopback:
        _warn(
            f"--host {host}: listening beyond this machine, without a password: anyone who can "
            "reach it can watch these trials and add to them"
        )


def _accepting(host: str, port: int) -> bool:
    try:
        with socket.create_connection((_url_host(host, local=True).strip("[]"), port), timeout=0.5):
            return True
    except OSError:
        return False


def _start_rerun(args: list[str], host: str, ports: list[int], *, detach: bool):
    """Run `rerun --bind host ARGS` and wait until it accepts connections on every port."""
    for port in ports:
        if _accepting(host, port):
            raise BadInput(
                f"port {port} on {host}: in use already (choose another with --port / --web-port)"
            )
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen(
        [_rerun_cli(), "--bind", host, *args],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=log,
        start_new_session=detach,
        env={**os.environ, "RERUN_APP_ONLY": "true"},
    )
    deadline = time.monotonic() + 60
    while not all(_accepting(host, p) for p in ports):
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop(proc)
            log.seek(0)
            last = (log.read().decode(errors="replace").strip().splitlines() or ["no output"])[-1]
            raise BadInput(
                f"the Rerun viewer/server did not start on {host}, port(s) "
                f"{', '.join(map(str, ports))}: {last[-300:]}"
            )
        time.sleep(0.1)
    return proc


def _stop(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def spawn_viewer(logs: list[TrialLog], host: str, port: int) -> str:
    """Start a native viewer listening on host:port (or reuse the one there) and stream every
    trial to it; the viewer outlives the command. Returns its gRPC URL."""
    if not _accepting(host, port):
        _start_rerun(["--port", str(port), "--expect-data-soon"], host, [port], detach=True)
    url = grpc_url(host, port, local=True)
    stream(logs, url, f"viewer on port {port}")
    return url


def _interrupted(signum, frame):
    raise KeyboardInterrupt


def serve(
    logs: list[TrialLog], *, host: str, grpc_port: int, web_port: int, open_browser: bool, ready
) -> None:
    """Host a gRPC proxy holding the trials and a web viewer connected to it; run until Ctrl-C.
    `ready(web_viewer_url, grpc_url)` is called once both are up and hold every trial."""
    signal.signal(signal.SIGTERM, _interrupted)  # `kill` stops the server as Ctrl-C does
    proc = _start_rerun(
        ["--serve-web", "--port", str(grpc_port), "--web-viewer-port", str(web_port)],
        host,
        [grpc_port, web_port],
        detach=False,
    )
    try:
        stream(logs, grpc_url(host, grpc_port, local=True), f"--serve on port {grpc_port}")
        viewer, grpc = web_url(host, web_port, grpc_port), grpc_url(host, grpc_port)
        ready(viewer, grpc)
        if open_browser:
            import webbrowser

            webbrowser.open(viewer)
        proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        _stop(proc)
