"""The online study under load, measured (issue 43, item 5): N participants at once on one
`serve` (websocket clients on loopback, as their pages are), each a CommPlan trial at the paper's
0.3 s wall-clock budget; per N the step period p50/p99, the planner's decision p99, the
decision's round trip p50/p99 (sent by the session to received by it: the search and the way
there and back) and the missed deadlines, read from the trials' logs, and the capacity the
server sets by default. `--planners local,dask` runs each N twice: the planners in local
processes, then on the workers of a Dask LocalCluster on loopback (one worker process per
participant, one thread each; `serve --dask`).

    python tests/bench_online.py [--protocol quick|hri2020-live] [--n 1,2,3] [--steps 100]
                                 [--planners local,dask] [--json]

Bounded: N clients, one trial each of `--steps` steps, on 127.0.0.1 only; it stops by itself.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from browser import Experimenter, ServeProcess, free_port  # noqa: E402
from test_live import answer_forms, env, live_text, participant_socket, recv_until  # noqa: E402
from test_online import arrive, sessions  # noqa: E402


def protocol_text(name: str, n: int, steps: int) -> str:
    """`quick` as the live tests make it, or a built-in live protocol (hri2020-live: the paper's
    DESPOT at 0.3 s a decision) cut to one CommPlan trial of `steps` steps for each of n."""
    if name == "quick":
        return live_text(conditions=["CommPlan"], participants=n, max_steps=steps)
    import re

    from commplan_study.design.protocol import load_protocol

    text = load_protocol(name).raw.decode()
    for key, v in (
        ("conditions", '["CommPlan"]'),
        ("training", "false"),
        ("repetitions", "1"),
        ("participants", str(max(n, 1))),
        ("max_steps", str(steps)),
    ):
        text, k = re.subn(rf"(?m)^{key} = [^#\n]*", f"{key} = {v}  ", text, count=1)
        assert k == 1, key
    return text


def one_load(n: int, steps: int, tmp: Path, protocol: str, dask: str | None = None) -> dict:
    from commplan_study.log import quantiles, read_trial

    where = "dask" if dask else "local"
    proto = tmp / f"load{n}{where}.toml"
    proto.write_text(protocol_text(protocol, n, steps))
    study = tmp / f"S{n}{where}"
    extra = ("--dask", dask) if dask else ()
    s = ServeProcess(proto, study, port=free_port(), capacity=n, env=env(), extra=extra)
    try:
        join, ex_url = s.urls()
        base = join.split("/join?")[0]
        pages = [arrive(join)[1]["Location"] for _ in range(n)]
        sockets = []
        for page in pages:
            ws = participant_socket(f"{base}/{page[2:]}")
            answer_forms(ws, "consent", "demographics")
            sockets.append(ws)
        exs = [
            Experimenter(f"{base}/{r['experimenter_page']}") for r in sessions(ex_url)["sessions"]
        ]
        for ex in exs:
            ex.wait_until(lambda x: x.status.get("planner_ready"), timeout=600)
        for ex in exs:  # every trial at once
            ex.command("start")

        def play(ws):
            recv_until(ws, lambda m: m.get("phase") == "questionnaire", timeout=steps * 0.3 + 120)

        threads = [threading.Thread(target=play, args=(ws,)) for ws in sockets]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        s.kill()
    trials = [read_trial(p) for p in sorted(study.glob("logs/P*/0*.mcap"))]
    timing = [t.summary["timing"] for t in trials]
    period = [t["step_period_s"] for t in timing]
    arrived = [r["planner"] for t in trials for r in t.records if "round_trip_s" in r["planner"]]
    trip = quantiles([p["round_trip_s"] for p in arrived])
    # what the planner's place adds: the round trip less the search, per decision
    added = quantiles([p["round_trip_s"] - p["decision_s"] for p in arrived], ndigits=5)
    return {
        "n": n,
        "planners": where,
        "round_trip_p50_s": trip["p50"],
        "round_trip_p99_s": trip["p99"],
        "added_p50_ms": round(1000 * added["p50"], 2),
        "added_p99_ms": round(1000 * added["p99"], 2),
        "trials": len(timing),
        "steps": sum(p["n"] for p in period) + len(timing),
        "step_p50_s": max(p["p50"] for p in period),
        "step_p99_s": max(p["p99"] for p in period),
        "decision_p99_s": max(t["decision_s"]["p99"] for t in timing),
        "deadline_missed": sum(t["deadline_missed"] for t in timing),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,2,3")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--protocol", default="quick", help="quick (as the tests) or hri2020-live")
    ap.add_argument("--planners", default="local", help="local, dask or local,dask")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from commplan_study.web.online import default_capacity

    rows = []
    ns = [int(v) for v in args.n.split(",")]
    kinds = args.planners.split(",")
    with tempfile.TemporaryDirectory(prefix="commplan-load-") as tmp:
        cluster = None
        if "dask" in kinds:
            import distributed

            cluster = distributed.LocalCluster(
                n_workers=max(ns),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
            )
        try:
            for n in ns:
                for kind in kinds:
                    t0 = time.monotonic()
                    dask = cluster.scheduler_address if kind == "dask" else None
                    rows.append(one_load(n, args.steps, Path(tmp), args.protocol, dask))
                    print(f"N={n} {kind}: {time.monotonic() - t0:.0f} s", file=sys.stderr)
        finally:
            if cluster is not None:
                cluster.close()
    doc = {
        "protocol": args.protocol,
        "cores": os.cpu_count(),
        "default_capacity": default_capacity(),
        "loads": rows,
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(
        f"{args.protocol}; {doc['cores']} cores; serve's default capacity: "
        f"{doc['default_capacity']}"
    )
    print(
        "| N | planners | trials | steps | step p50 (s) | step p99 (s) | decision p99 (s) | "
        "round trip p50 (s) | round trip p99 (s) | added p50 / p99 (ms) | missed deadlines |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['n']} | {r['planners']} | {r['trials']} | {r['steps']} | "
            f"{r['step_p50_s']:.3f} | {r['step_p99_s']:.3f} | {r['decision_p99_s']:.3f} | "
            f"{r['round_trip_p50_s']:.4f} | {r['round_trip_p99_s']:.4f} | "
            f"{r['added_p50_ms']:.2f} / {r['added_p99_ms']:.2f} | "
            f"{r['deadline_missed']} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
