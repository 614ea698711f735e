"""Calibrate a printer + material from photos of the reference plate: write a profile.

Finds the plate in each photo, measures the pocket floors and the white margin,
simulates each floor's irradiance on the plate's mesh (bounces at --albedo), fits the
response curve (several models, chosen by an information criterion, scored on
held-out pockets) and writes PROFILE.toml and a plot of the fit (PNG). Exit 1 when the
fit is poor (the profile is still written, its fit message says so).
"""

from __future__ import annotations

import argparse
import io
import json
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
from calib.profile import CONVERGED, Printer, calibration_profile, write_profile
from carve.files import atomic_write_bytes, check_not_input
from sim.errors import InputError
from sim.material import PLA_WHITE_ALBEDO

__all__ = ["add_arguments", "run", "plot_fit"]


def _bounces(text: str):
    if text.lower() in (CONVERGED, "none"):
        return None
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {CONVERGED!r} or an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"bounces must be >= 0, got {value}")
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
    parser.add_argument("--name", default=None, help="profile name (default: the --out file's stem)")
    about = parser.add_argument_group("what was printed and how it was lit")
    about.add_argument("--printer", default="", help="printer name")
    about.add_argument("--nozzle", type=float, default=None, help="nozzle diameter, mm")
    about.add_argument("--layer-height", type=float, default=None, help="layer height, mm")
    about.add_argument("--material", default="", help="material, e.g. PLA")
    about.add_argument("--colour", default="", help="colour, e.g. white")
    about.add_argument("--lighting", default="", help="the light the photos were taken under")
    model = parser.add_argument_group("model")
    model.add_argument("--albedo", type=float, default=PLA_WHITE_ALBEDO,
                       help=f"albedo for the simulated bounced light (default {PLA_WHITE_ALBEDO})")
    model.add_argument("--bounces", type=_bounces, default=None,
                       help=f"inter-reflections simulated: {CONVERGED!r} (default) or an integer (0 = AO)")
    model.add_argument("--methods", type=_methods, default=DEFAULT_METHODS, metavar="M,...",
                       help=f"models compared (default {','.join(DEFAULT_METHODS)}; of {','.join(FIT_METHODS)})")
    model.add_argument("--criterion", choices=CRITERIA, default=DEFAULT_CRITERION, help="model choice (default bic)")
    model.add_argument("--holdout", type=float, default=HOLDOUT_FRACTION,
                       help=f"share of pockets held out (default {HOLDOUT_FRACTION})")
    model.add_argument("--rays", type=int, default=IRRADIANCE_RAYS, help=f"paths per floor point (default {IRRADIANCE_RAYS})")
    model.add_argument("--seed", type=int, default=0, help="seed of the hold-out and the rays (default 0)")
    photo = parser.add_argument_group("photos")
    photo.add_argument("--transfer", choices=TRANSFERS, default="auto",
                       help="JPEG/PNG/TIFF values: auto (8/16-bit sRGB, float linear), srgb, linear")
    photo.add_argument("--white-reference", type=float, default=None,
                       help="scale grays so the flat margin reads this (default: keep the photo's level)")
    parser.add_argument("--json", action="store_true", help="print a machine-readable summary")


def plot_fit(E: np.ndarray, gray: np.ndarray, calibration) -> bytes:
    """PNG bytes: measured points (held-out marked), the fitted curve and the residuals."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 6), dpi=100)
    ax, rax = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    held = np.zeros(len(E), dtype=bool)
    held[calibration.heldout] = True
    ax.plot(E[~held], gray[~held], "o", ms=4, label="fitted pockets")
    ax.plot(E[held], gray[held], "s", ms=5, mfc="none", label="held-out pockets")
    curve = calibration.fit.curve
    if curve is not None:
        grid = np.linspace(0.0, max(1.0, float(E.max())), 200)
        ax.plot(grid, curve.gray(grid), "-", label=f"{curve.method} ({calibration.criterion.upper()} choice)")
        rax.plot(E[~held], curve.gray(E[~held]) - gray[~held], "o", ms=3)
        rax.plot(E[held], curve.gray(E[held]) - gray[held], "s", ms=4, mfc="none")
    rax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("floor gray (linear)")
    ax.set_title(calibration.message, fontsize=8)
    ax.legend(fontsize=8)
    rax.set_xlabel("simulated floor irradiance E (relative to open sky)")
    rax.set_ylabel("model - measured")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() != ".toml":
        raise InputError(f"--out {out} must end in .toml (a profile file)")
    plot = Path(args.plot) if args.plot else out.with_suffix(".png")
    inputs = [*args.photos, args.plate]
    check_not_input(out, inputs)
    check_not_input(plot, inputs)
    if not (0 < args.albedo <= 1):
        raise InputError(f"--albedo must lie in (0, 1], got {args.albedo}")
    plate = read_plate(args.plate)
    measurements = [
        measure_plate(load_photo(p, transfer=args.transfer), plate, white_reference=args.white_reference)
        for p in args.photos
    ]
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
    calibration = calibrate_response(E, gray, methods=args.methods, criterion=args.criterion,
                                     holdout_fraction=args.holdout, seed=args.seed, sigma=sigma)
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
    written = {}
    if calibration.fit.curve is not None:
        profile = calibration_profile(
            calibration, name=args.name or out.stem, albedo=args.albedo, bounces=args.bounces, irradiance=E,
            plate=plate, used=np.any([np.isfinite(m.floor_gray) for m in measurements], axis=0),
            measurements=measurements,
            printer=Printer(args.printer, args.nozzle, args.layer_height),
            material_name=args.material, colour=args.colour, lighting=args.lighting,
        )
        written["profile"] = str(write_profile(profile, out, inputs=inputs))
        summary["method"] = calibration.fit.method
        summary["params"] = calibration.fit.params
        summary["rms"] = calibration.fit.rms
    written["plot"] = str(atomic_write_bytes(plot, plot_fit(E, gray, calibration)))
    summary["files"] = written
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2, default=lambda v: None if v is None else float(v)) + "\n")
    else:
        sys.stdout.write(f"{'ok' if calibration.ok else 'NOT OK'}: {calibration.message}; "
                         f"wrote {', '.join(written.values())}\n")
    return 0 if calibration.ok else 1
