"""`commplan-study`: the command-line interface.

Every subcommand lives in the module that owns the capability and registers itself here through
an `add_parser(subparsers)` function that sets `func=run` (run(args) -> exit status). Errors the user
can fix are `BadInput`: one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from commplan_study.errors import BadInput

# module that registers each command; imported lazily so a command does not pay for the others
_COMMAND_MODULES = [
    "commplan_study.commands",
    "commplan_study.study_commands",  # schedule, run, session, bench study
    "commplan_study.demos",           # demos, learn
    "commplan_study.replay",          # replay
    "commplan_study.bench",           # bench
    "analysis.cli",                   # analyze
]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="commplan-study", description=__doc__.splitlines()[0])
    from commplan_study import __version__

    parser.add_argument("--version", action="version", version=__version__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except BadInput as exc:
        print(f"commplan-study {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"commplan-study {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
