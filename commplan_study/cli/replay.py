"""`replay`: trial logs in the Rerun viewer, or saved as an .rrd (commplan_study.replay)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from commplan_study.cli.args import port
from commplan_study.replay import check_save_path, load_logs, save_rrd, serve, spawn_viewer, stream_to


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help="replay logged trials in the Rerun viewer (or save a .rrd)",
                       description="Replay trial logs (MCAP) in Rerun: one recording per log, "
                                   "with the kitchen, the dialogue, the belief over x_H, reward, "
                                   "safety and planner statistics on `step` and `time` timelines.")
    p.add_argument("logs", nargs="+", metavar="LOG.mcap", help="trial log(s); several open side by side")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--save", metavar="OUT.rrd",
                       help="write the recording(s) to one .rrd file instead of opening a viewer "
                            "(several logs: one file with one recording per log)")
    where.add_argument("--serve", action="store_true",
                       help="serve to a web browser (gRPC proxy + web viewer) until Ctrl-C")
    where.add_argument("--connect", metavar="URL",
                       help="stream to a viewer or proxy already running, e.g. "
                            "rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--port", type=port, default=9876,
                   help="viewer / gRPC port for the spawned viewer and --serve (default 9876)")
    p.add_argument("--web-port", type=port, default=9090, help="web viewer port of --serve (default 9090)")
    p.add_argument("--no-browser", action="store_true", help="with --serve: do not open a browser")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.save:
        check_save_path(Path(args.save))  # before the (possibly long) reading
    t0 = time.perf_counter()
    logs = load_logs(args.logs)
    if args.save:
        out = save_rrd(logs, args.save)
        n = sum(len(log.records) for log in logs)
        print(f"wrote {out}: {len(logs)} recording(s), {n} steps in {time.perf_counter() - t0:.2f} s",
              file=sys.stderr)
    elif args.serve:
        serve(logs, grpc_port=args.port, web_port=args.web_port, open_browser=not args.no_browser)
    elif args.connect:
        stream_to(logs, args.connect)
    else:
        spawn_viewer(logs, args.port)
    return 0
