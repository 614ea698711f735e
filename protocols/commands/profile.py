"""Show a material profile: a built-in name or a profile file, read and validated.

Prints the material, the response curve, the fit quality and where it came from;
--json prints the profile's table as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

from calib.profile import BUILTIN_PROFILES, CONVERGED, load_profile, profile_to_dict

__all__ = ["add_arguments", "run", "describe"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    show = sub.add_parser("show", help="read a profile and print it",
                          description="Read a profile (built-in name or .toml file), validate it, print it.")
    show.add_argument("profile", help=f"built-in profile ({', '.join(BUILTIN_PROFILES)}) or a .toml file")
    show.add_argument("--json", action="store_true", help="print the profile as JSON")


def _number(value) -> str:
    """A parameter for people: 6 significant digits, lists (spline knots) item by item."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{v:.6g}" for v in value) + "]"
    return f"{value:.6g}"


def describe(profile) -> str:
    """Human-readable lines about ``profile``."""
    lines = [
        f"profile   {profile.name}  (schema {profile.schema_version})",
        f"material  {profile.material_name or '-'} {profile.colour or ''}".rstrip(),
        f"albedo    {profile.albedo:g}   bounces {CONVERGED if profile.bounces is None else profile.bounces}",
        f"response  {profile.curve.method}: "
        + ", ".join(f"{k}={_number(v)}" for k, v in profile.curve.params.items()),
    ]
    if profile.fit is not None:
        f = profile.fit
        held = "-" if f.heldout_rms is None else f"{f.heldout_rms:.4f}"
        lines.append(f"fit       RMS {f.rms:.4f}, held-out RMS {held} ({f.n_heldout} pockets), "
                     f"{f.n_points} points, chosen by {f.criterion or '-'}")
        if f.message:
            lines.append(f"          {f.message}")
    v = profile.validity
    for label, rng in (("sizes mm", v.sizes_mm), ("depths mm", v.depths_mm), ("irradiance", v.irradiance)):
        if rng is not None:
            lines.append(f"valid     {label} {rng[0]:g} to {rng[1]:g}")
    if profile.printer.name or profile.printer.nozzle_mm:
        lines.append(f"printer   {profile.printer.name or '-'}  nozzle {profile.printer.nozzle_mm or '-'} mm  "
                     f"layer {profile.printer.layer_height_mm or '-'} mm")
    if profile.lighting:
        lines.append(f"lighting  {profile.lighting}")
    if profile.plate_id:
        lines.append(f"plate     {profile.plate_id}")
    for p in profile.photos:
        lines.append(f"photo     {p.file}  {p.transfer}  sha256 {p.sha256[:16]}...")
    if profile.created:
        lines.append(f"created   {profile.created}")
    if profile.provenance:
        lines.append(f"source    {profile.provenance}")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    if args.json:
        sys.stdout.write(json.dumps(profile_to_dict(profile), indent=2) + "\n")
    else:
        sys.stdout.write(describe(profile))
    return 0
