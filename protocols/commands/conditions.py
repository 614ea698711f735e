"""Show a panel of viewing conditions: a built-in name or a conditions file, read and validated.

``shadowqr conditions show room`` prints the built-in ``room`` panel (every lighting,
camera and view, and the decoders that must read); ``--toml`` prints it as the TOML a
user edits into a file of their own (a lab's light box, a shop window) and passes to
``shadowqr carve --conditions FILE``; ``--json`` prints the same table as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

from carve.conditions import BUILTIN_CONDITIONS, conditions_to_dict, conditions_to_toml, load_conditions

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    show = sub.add_parser("show", help="read a conditions panel and print it",
                          description="Read conditions (built-in name or .toml file), validate them, print them.")
    show.add_argument("conditions", help=f"built-in conditions ({', '.join(BUILTIN_CONDITIONS)}) or a .toml file")
    fmt = show.add_mutually_exclusive_group()
    fmt.add_argument("--toml", action="store_true", help="print the panel as a conditions file")
    fmt.add_argument("--json", action="store_true", help="print the panel as JSON")


def run(args: argparse.Namespace) -> int:
    conditions = load_conditions(args.conditions)
    if args.json:
        sys.stdout.write(json.dumps(conditions_to_dict(conditions), indent=2) + "\n")
    elif args.toml:
        sys.stdout.write(conditions_to_toml(conditions))
    else:
        sys.stdout.write(conditions.describe())
    return 0
