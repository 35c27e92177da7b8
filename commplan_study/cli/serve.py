"""The serve command: an online study, many participants at once (`web.online`)."""

from __future__ import annotations

import shlex

from commplan_study.cli.args import listen_port, positive_int, protocol_help
from commplan_study.web import DEFAULT_HOST, DEFAULT_PORT


def add_parser(sub) -> None:
    p = sub.add_parser(
        "serve",
        help="an online study: one server, each arriving participant gets the next free "
        "slot of the schedule, several sessions at once",
        description="Serves the study's participants' link (/join) and the study's "
        "experimenter page. Each participant who arrives gets the next free slot of the "
        "counterbalanced schedule (assigned in the manifest) and a session of her own, with "
        "its own planner process; beyond --capacity sessions at once she is told the study "
        "is full and how long a place usually takes to free. Killed and started again, the "
        "same command continues every session given out. Ctrl-C stops it (exit 130).",
    )
    p.add_argument(
        "protocol", metavar="PROTOCOL", help=protocol_help() + "; a live one, as hri2020-live"
    )
    p.add_argument("--study", required=True, help="the study directory (created if new)")
    p.add_argument(
        "--capacity",
        type=positive_int,
        default=None,
        help="sessions at once (default: the machine's cores less one)",
    )
    p.add_argument(
        "--participants",
        type=positive_int,
        default=None,
        help="the study's participants: extend it to this many first (default: as planned)",
    )
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"the address to listen on (default {DEFAULT_HOST}: this machine only)",
    )
    p.add_argument(
        "--port",
        type=listen_port,
        default=DEFAULT_PORT,
        help=f"the port (default {DEFAULT_PORT}; 0 picks a free one)",
    )
    p.add_argument(
        "--root-path",
        default="",
        help="behind a reverse proxy that passes a sub-path on (e.g. /study): the path the "
        "pages are served under (a proxy that strips it needs none: the pages' addresses are "
        "relative)",
    )
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        default=None,
        help="run each session's planner on a worker of this Dask scheduler, not in a local "
        "process (default --capacity then: its workers; start them with --nthreads 1)",
    )
    p.set_defaults(func=run_serve)


def run_serve(args) -> int:
    from commplan_study.web.online import serve_online

    again = ["commplan-study", "serve", args.protocol, "--study", args.study]
    if args.capacity is not None:
        again += ["--capacity", str(args.capacity)]
    if args.host != DEFAULT_HOST:
        again += ["--host", args.host]
    if args.port != DEFAULT_PORT:
        again += ["--port", str(args.port)]
    if args.root_path:
        again += ["--root-path", args.root_path]
    if args.dask:
        again += ["--dask", args.dask]
    try:
        serve_online(
            args.protocol,
            args.study,
            capacity=args.capacity,
            host=args.host,
            port=args.port,
            participants=args.participants,
            command=shlex.join(again),
            root_path=args.root_path,
            dask=args.dask,
        )
    except KeyboardInterrupt:
        raise KeyboardInterrupt(
            "stopped; every finished trial and stored form is kept, a trial that was running "
            "starts again from its beginning; the same command continues: " + shlex.join(again)
        ) from None
    return 0
