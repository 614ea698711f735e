"""Write a printable calibration plate: square pockets graded in size and depth.

Writes plate.stl, plate.3mf, plate.json (the exact geometry the analysis reads back)
and protocol.html (how to print and photograph it) into --out DIR, as one set (plate.json
last): an interrupted run leaves the previous plate's files as they were.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from calib.plate import DEFAULT_DEPTHS, DEFAULT_SIZES, make_plate, write_plate
from sim.errors import InputError
from protocols.commands.options import add_json

__all__ = ["add_arguments", "run"]


def _lengths(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers in mm, got {text!r}") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers > 0 mm, got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for the plate files, written as one set (created if missing; required)")
    parser.add_argument("--sizes", type=_lengths, default=DEFAULT_SIZES, metavar="MM,...",
                        help=f"pocket sizes, mm (default {','.join(f'{v:g}' for v in DEFAULT_SIZES)})")
    parser.add_argument("--depths", type=_lengths, default=DEFAULT_DEPTHS, metavar="MM,...",
                        help=f"pocket depths, mm (default {','.join(f'{v:g}' for v in DEFAULT_DEPTHS)})")
    parser.add_argument("--thickness", type=float, default=None,
                        help="plate thickness, mm (default: deepest pocket + 1.5, at least 4)")
    add_json(parser, "a summary")


#: The plate's files, written as one set; plate.json (what the analysis reads back) last.
PLATE_FILES = ("plate.stl", "plate.3mf", "protocol.html", "plate.json")


def run(args: argparse.Namespace) -> int:
    from dataclasses import fields

    from carve.files import OutputSet

    plate = make_plate(args.sizes, args.depths, args.thickness)
    try:
        with OutputSet(args.out, PLATE_FILES, marker="plate.json") as staged:
            written = write_plate(plate, staged.staging_folder())
    except OSError as exc:  # the folder cannot be made (write_plate words its own failures alike)
        raise InputError(f"cannot write the plate files into {args.out}: {exc.strerror or exc}; "
                         "give --out a folder you can write to") from None
    # the paths where the files now are, not where they were staged
    files = type(written)(*(Path(args.out) / getattr(written, f.name).name for f in fields(written)))
    from sim.versions import stamp

    summary = stamp({
        "id": plate.id,
        "size_mm": [plate.width_mm, plate.height_mm, plate.thickness_mm],
        "pockets": len(plate.pockets),
        "files": {"stl": str(files.stl), "3mf": str(files.three_mf), "json": str(files.json),
                  "protocol": str(files.protocol)},
    })
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        sys.stdout.write(
            f"plate {plate.id}: {plate.width_mm:g} x {plate.height_mm:g} x {plate.thickness_mm:g} mm, "
            f"{len(plate.pockets)} pockets -> {args.out} (read protocol.html before printing)\n"
        )
    return 0
