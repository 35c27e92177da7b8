"""An option renamed for what it counts, its old spelling kept for one release: shared by the
commands (`cli/`) and the benchmarks that parse their own arguments (`domains.kitchen.online`), so
both say the same thing the same way. Imports nothing of the package."""

from __future__ import annotations

import argparse
import sys


class _OldName(argparse.Action):
    """An option's old spelling, kept for one release: it sets the new option and says so."""

    def __init__(self, option_strings, dest, new: str, **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.new = new

    def __call__(self, parser, namespace, values, option_string=None):
        print(
            f"{parser.prog}: note: {option_string} is now {self.new} (the old name goes in the "
            "next release)",
            file=sys.stderr,
        )
        setattr(namespace, self.dest, values)


def add_count(parser: argparse.ArgumentParser, name: str, *, old: str | None = None, **kwargs):
    """A counting option named for what it counts; `old`, its previous spelling, still works for
    one release (hidden from --help, with a note on stderr)."""
    action = parser.add_argument(name, **kwargs)
    if old is not None:
        parser.add_argument(
            old,
            dest=action.dest,
            type=kwargs.get("type"),
            action=_OldName,
            new=name,
            default=argparse.SUPPRESS,
            help=argparse.SUPPRESS,
        )
    return action
