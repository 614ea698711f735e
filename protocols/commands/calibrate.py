"""Calibrate a printer + material from photos of the reference plate: write a profile.

Finds the plate in each photo, measures the pocket floors and the white margin,
simulates each floor's irradiance on the plate's mesh (bounces at --albedo), fits the
response curve (several models, chosen by an information criterion, scored on
held-out pockets) and writes PROFILE.toml, a plot of the fit (PNG) and the calibration
report (HTML: the photos with the plate as found, the fit with its band, residuals,
held-out error, the models compared, the valid range, the verdict). Exit 1 when the
fit is poor (the profile and report are still written, marked so).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from calib.fit import (
    CRITERIA,
    DEFAULT_CRITERION,
    DEFAULT_METHODS,
    FIT_METHODS,
    HOLDOUT_FRACTION,
    IRRADIANCE_RAYS,
    SIGMA_FLOOR,
    calibrate_response,
    pocket_irradiance,
)
from calib.photo import TRANSFERS, load_photo, measure_plate
from calib.plate import plate_mesh, read_plate
from calib.profile import CONVERGED, Printer, calibration_profile, read_profile, write_profile
from calib.report import plot_fit, report_html, write_report
from sim.files import atomic_write_bytes, check_not_input
from protocols.commands.options import (
    MAX_SEED,
    add_option,
    bounces_type,
    flag_names,
    number_in,
    positive_int,
    positive_mm,
    seed_type,
)
from sim.errors import InputError
from sim.material import PLA_WHITE_ALBEDO

__all__ = ["add_arguments", "run"]


#: argparse type of ``--holdout``: a share in [0, 1).
_fraction = number_in(lambda x: 0.0 <= x < 1.0, "a share in [0, 1)")


def _name(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("the profile name must not be blank")
    return text


def _finite(value):
    """JSON-safe: nan and inf (a fit that failed) become null, as JSON has neither."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _methods(text: str) -> tuple[str, ...]:
    names = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in names if m not in FIT_METHODS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"fit methods must be among {', '.join(FIT_METHODS)}, got {text!r}")
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("photos", nargs="+", help="photos of the plate: RAW (DNG, CR2, NEF, ...), JPEG, PNG, TIFF")
    parser.add_argument("--plate", required=True, help="plate.json of the photographed plate")
    parser.add_argument("--out", required=True, help="profile to write (.toml); the plot goes beside it (.png)")
    parser.add_argument("--plot", default=None, help="plot of the fit (default: --out with .png)")
    parser.add_argument("--report", default=None, help="calibration report (default: --out with .html)")
    parser.add_argument("--name", type=_name, default=None, help="profile name (default: the --out file's stem)")
    about = parser.add_argument_group("what was printed and how it was lit")
    about.add_argument("--printer", default="", help="printer name (default: not recorded)")
    about.add_argument("--nozzle", type=positive_mm(), default=None, metavar="MM",
                       help="nozzle diameter, mm (default: not recorded)")
    about.add_argument("--layer-height", type=positive_mm(), default=None, metavar="MM",
                       help="layer height, mm (default: not recorded)")
    # --material is the profile (NAME|FILE) in the other commands; here the printed material's name
    add_option(about, "--material-name", "--material", default="", metavar="TEXT",
               help="the printed material, e.g. PLA (default: not recorded)")
    about.add_argument("--colour", default="", help="colour, e.g. white (default: not recorded)")
    about.add_argument("--lighting", default="", help="the light the photos were taken under (default: not recorded)")
    model = parser.add_argument_group("model")
    model.add_argument("--albedo", type=float, default=PLA_WHITE_ALBEDO,
                       help=f"albedo for the simulated bounced light (default {PLA_WHITE_ALBEDO})")
    model.add_argument("--bounces", type=bounces_type(), default=None,
                       help=f"inter-reflections simulated: {CONVERGED!r} (default) or an integer (0 = AO)")
    model.add_argument("--methods", type=_methods, default=DEFAULT_METHODS, metavar="M,...",
                       help=f"models compared (default {','.join(DEFAULT_METHODS)}; of {','.join(FIT_METHODS)})")
    model.add_argument("--criterion", choices=CRITERIA, default=DEFAULT_CRITERION, help="model choice (default bic)")
    model.add_argument("--holdout", type=_fraction, default=HOLDOUT_FRACTION,
                       help=f"share of pockets held out (default {HOLDOUT_FRACTION})")
    model.add_argument("--rays", type=positive_int, default=IRRADIANCE_RAYS, help=f"paths per floor point (default {IRRADIANCE_RAYS})")
    model.add_argument("--seed", type=seed_type, default=0, metavar="N",
                       help=f"seed of the hold-out and the rays, 0 to {MAX_SEED} (default 0)")
    photo = parser.add_argument_group("photos")
    photo.add_argument("--transfer", choices=TRANSFERS, default="auto",
                       help="JPEG/PNG/TIFF values: auto (8/16-bit sRGB, float linear), srgb, linear (default auto)")
    photo.add_argument("--white-reference", type=float, default=None,
                       help="scale grays so the flat margin reads this (default: keep the photo's level)")
    parser.add_argument("--json", action="store_true", help="print a machine-readable summary")


def _outputs(args: argparse.Namespace, inputs: list[str]) -> tuple[Path, Path, Path]:
    """The profile, plot and report paths, checked apart from each other and from the inputs."""
    out = Path(args.out)
    if out.suffix.lower() != ".toml":
        raise InputError(f"--out {out} must end in .toml (a profile file)")
    check_not_input(out, inputs)
    paths = [out]
    for option, given, suffix in (("--plot", args.plot, ".png"), ("--report", args.report, ".html")):
        path = Path(given) if given else out.with_suffix(suffix)
        taken = next((p for p in paths if p.resolve() == path.resolve()), None)
        if taken is not None:
            raise InputError(f"{option} {path} is the path of another output ({taken}); give it a path of its own")
        try:
            check_not_input(path, inputs)
        except InputError:
            if given:
                raise
            raise InputError(f"the default {option[2:]} path {path} (--out with {suffix}) is one of the inputs; "
                             f"give {option} another path") from None
        paths.append(path)
    return paths[0], paths[1], paths[2]


def run(args: argparse.Namespace) -> int:
    inputs = [*args.photos, args.plate]
    out, plot, report = _outputs(args, inputs)
    for target in (out, plot, report):  # before the work: a folder that cannot be made fails now
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise InputError(f"cannot write {target}: {target.parent} is a file, not a folder") from None
        except OSError as exc:
            raise InputError(f"cannot write {target}: {exc.strerror or exc}; choose a path you can write to") from None
    if not (0 < args.albedo <= 1):
        raise InputError(f"--albedo must lie in (0, 1], got {args.albedo}")
    plate = read_plate(args.plate)
    photos = [load_photo(p, transfer=args.transfer) for p in args.photos]
    with flag_names({"white_reference": "--white-reference"}):
        measurements = [measure_plate(ph, plate, white_reference=args.white_reference) for ph in photos]
    E_all = pocket_irradiance(plate, plate_mesh(plate), albedo=args.albedo, bounces=args.bounces,
                              n_rays=args.rays, seed=args.seed)
    # photos at other exposures: scale each to the first one's white
    ref = measurements[0].white
    E = np.concatenate([E_all[np.isfinite(m.floor_gray)] for m in measurements])
    gray = np.concatenate([m.floor_gray[np.isfinite(m.floor_gray)] * ref / m.white for m in measurements])
    # standard error of each floor's mean: small pockets, few pixels, count less
    sigma = np.concatenate([
        np.maximum(m.floor_spread / np.sqrt(m.floor_pixels), SIGMA_FLOOR)[np.isfinite(m.floor_gray)] * ref / m.white
        for m in measurements
    ])
    # a pocket seen in several photos is held out of the fit in all of them, or in none
    pockets = np.concatenate([np.flatnonzero(np.isfinite(m.floor_gray)) for m in measurements])
    calibration = calibrate_response(E, gray, methods=args.methods, criterion=args.criterion,
                                     holdout_fraction=args.holdout, seed=args.seed, sigma=sigma, groups=pockets)
    summary = {
        "ok": calibration.ok,
        "message": calibration.message,
        "plate": plate.id,
        "photos": [{"path": m.path, "source": m.source, "px_per_mm": round(m.location.px_per_mm, 3),
                    "white": m.white, "gradient": m.gradient, "pockets_measured": int(np.isfinite(m.floor_gray).sum()),
                    "id_read": m.id_read, "warnings": list(m.warnings)} for m in measurements],
        "candidates": [{"method": c.method, "ok": c.ok, "rms": c.rms, "aic": c.aic, "bic": c.bic,
                        "message": c.message} for c in calibration.candidates],
        "heldout_rms": calibration.heldout_rms,
    }
    written, profile = {}, None
    if calibration.fit.curve is not None:
        profile = calibration_profile(
            calibration, name=args.name or out.stem, albedo=args.albedo, bounces=args.bounces, irradiance=E,
            plate=plate, used=np.any([np.isfinite(m.floor_gray) for m in measurements], axis=0),
            measurements=measurements,
            printer=Printer(args.printer, args.nozzle, args.layer_height),
            material_name=args.material_name, colour=args.colour, lighting=args.lighting,
        )
        written["profile"] = str(write_profile(profile, out, inputs=inputs))
        profile = read_profile(out)  # as filed: with its time of creation
        summary["method"] = calibration.fit.method
        summary["params"] = calibration.fit.params
        summary["rms"] = calibration.fit.rms
    try:
        written["plot"] = str(atomic_write_bytes(plot, plot_fit(E, gray, calibration)))
    except OSError as exc:
        raise InputError(f"cannot write the plot {plot}: {exc.strerror or exc}") from None
    written["report"] = str(report)
    settings = {"albedo": f"{args.albedo:g}",
                "bounces": CONVERGED if args.bounces is None else str(args.bounces),
                "models compared": ", ".join(args.methods), "criterion": args.criterion,
                "held-out share": f"{args.holdout:g}", "paths per floor point": str(args.rays), "seed": str(args.seed)}
    write_report(report, report_html(plate=plate, photos=photos, measurements=measurements, irradiance=E, gray=gray,
                                     pockets=pockets, calibration=calibration, profile=profile, files=written,
                                     settings=settings))
    summary["files"] = written
    if args.json:
        from sim.versions import stamp

        sys.stdout.write(json.dumps(stamp(_finite(summary)), indent=2, allow_nan=False) + "\n")
    else:
        for m in measurements:  # what --json lists per photo, said here too
            for warning in m.warnings:
                sys.stdout.write(f"warning: {Path(m.path).name if m.path else 'photo'}: {warning}\n")
        sys.stdout.write(f"{'ok' if calibration.ok else 'NOT OK'}: {calibration.message}; "
                         f"wrote {', '.join(written.values())}\n")
    return 0 if calibration.ok else 1
