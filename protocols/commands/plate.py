"""Write a printable calibration plate: square pockets graded in size and depth.

Writes plate.stl, plate.3mf, plate.json (the exact geometry the analysis reads back),
protocol.html (the technician's sheet: how to print, light and photograph it, and the
calibrate command) and plate.png (the plate's picture, also in the sheet) into --out DIR,
as one set (plate.json last): an interrupted run leaves the previous plate's files as they
were. Pocket sizes narrower than two nozzle widths are left out with a warning unless
--keep-narrow.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from calib.plate import (
    DEFAULT_DEPTHS,
    DEFAULT_NOZZLE_MM,
    DEFAULT_SIZES,
    MIN_POCKET_NOZZLES,
    make_plate,
    narrow_sizes,
    write_plate,
)
from calib.sheet import DEFAULT_LAYER_HEIGHT_MM, PrintSettings, write_sheet
from sim.files import OutputSet
from protocols.commands.options import add_json, flag_names, positive_mm
from sim.errors import InputError
from sim.versions import stamp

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
    parser.add_argument("--nozzle", type=positive_mm(), default=DEFAULT_NOZZLE_MM,
                        help=f"nozzle the plate is printed with, mm (default {DEFAULT_NOZZLE_MM:g}); sizes under "
                             f"{MIN_POCKET_NOZZLES:g} nozzle widths are left out")
    parser.add_argument("--keep-narrow", action="store_true",
                        help="keep pocket sizes too narrow for the nozzle (they print closed up)")
    parser.add_argument("--layer-height", type=positive_mm(), default=DEFAULT_LAYER_HEIGHT_MM,
                        help=f"layer height the sheet names, mm (default {DEFAULT_LAYER_HEIGHT_MM:g})")
    add_json(parser, "a summary")


#: The plate's files, written as one set; plate.json (what the analysis reads back) last.
PLATE_FILES = ("plate.stl", "plate.3mf", "protocol.html", "plate.png", "plate.json")


def _sizes(args: argparse.Namespace) -> tuple[tuple[float, ...], tuple[float, ...], list[str]]:
    """The sizes to lay out, those left out and the warnings to say."""
    narrow = narrow_sizes(args.sizes, args.nozzle)
    if not narrow:
        return tuple(args.sizes), (), []
    listed = ", ".join(f"{s:g}" for s in narrow)
    why = f"pocket sizes {listed} mm are narrower than {MIN_POCKET_NOZZLES:g} widths of the {args.nozzle:g} mm nozzle"
    if args.keep_narrow:
        return tuple(args.sizes), (), [f"{why} and print closed up; kept (--keep-narrow)"]
    kept = tuple(s for s in args.sizes if s not in narrow)
    if not kept:
        raise InputError(f"every pocket size is narrower than {MIN_POCKET_NOZZLES:g} widths of the "
                         f"{args.nozzle:g} mm nozzle; give larger --sizes, a finer --nozzle, or --keep-narrow")
    return kept, narrow, [f"{why}; left out (--keep-narrow keeps them)"]


def run(args: argparse.Namespace) -> int:
    with flag_names({"sizes": "--sizes", "depths": "--depths", "thickness": "--thickness"}):
        sizes, left_out, warnings = _sizes(args)
        plate = make_plate(sizes, args.depths, args.thickness)
    settings = PrintSettings(args.nozzle, args.layer_height, left_out)
    out = Path(args.out)
    try:
        with OutputSet(out, PLATE_FILES, marker="plate.json") as staged:
            write_plate(plate, staged.staging_folder())
            write_sheet(plate, staged.staging_folder(), settings)
    except OSError as exc:  # the folder cannot be made (write_plate words its own failures alike)
        raise InputError(f"cannot write the plate files into {args.out}: {exc.strerror or exc}; "
                         "give --out a folder you can write to") from None
    # the paths where the files now are, not where they were staged
    summary = stamp({
        "id": plate.id,
        "size_mm": [plate.width_mm, plate.height_mm, plate.thickness_mm],
        "pockets": len(plate.pockets),
        "sizes_mm": list(plate.sizes_mm),
        "left_out_mm": list(left_out),
        "nozzle_mm": settings.nozzle_mm,
        "layer_height_mm": settings.layer_height_mm,
        "warnings": warnings,
        "files": {"stl": str(out / "plate.stl"), "3mf": str(out / "plate.3mf"), "json": str(out / "plate.json"),
                  "protocol": str(out / "protocol.html"), "picture": str(out / "plate.png")},
    })
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        for warning in warnings:
            sys.stdout.write(f"warning: {warning}\n")
        sys.stdout.write(
            f"plate {plate.id}: {plate.width_mm:g} x {plate.height_mm:g} x {plate.thickness_mm:g} mm, "
            f"{len(plate.pockets)} pockets -> {args.out} (read protocol.html before printing)\n"
        )
    return 0
