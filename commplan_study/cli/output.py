"""What every command prints."""

from __future__ import annotations

import json
import sys


def emit(args, payload: dict, lines: list[str]) -> None:
    """With --json one JSON document on stdout, else the lines."""
    if getattr(args, "json", False):
        json.dump(payload, sys.stdout, indent=2, sort_keys=False)
        sys.stdout.write("\n")
    else:
        print("\n".join(lines))
