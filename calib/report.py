"""The calibration report: one self-contained HTML page filed with a profile.

What ``shadowqr calibrate`` writes beside the profile (:func:`write_report`): the verdict;
each photo with the plate and pockets as the analysis found them drawn on it
(:func:`plot_photo`); the measured points with the fitted curve and its 95% band and the
residuals (:func:`plot_fit`); the held-out error; the models compared and why one was
chosen (its information criterion, :func:`criterion_rows`); the range the profile is
valid over; what was printed and how it was lit. Figures are PNGs embedded as data URIs,
so the page works offline and travels as one file.
"""

from __future__ import annotations

import html
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from calib.fit import Calibration, curve_sigma
from calib.photo import Photo, PlateMeasurement
from calib.plate import FLOOR_INNER_FRACTION, Plate
from calib.profile import Profile
from calib.sheet import PAGE_STYLE, png_data_uri
from sim.color import srgb_encode
from sim.errors import InputError
from sim.files import atomic_write_text

__all__ = [
    "BAND_SIGMAS",
    "PHOTO_MAX_SIDE",
    "PHOTO_COLUMNS",
    "CriterionRow",
    "criterion_rows",
    "plot_residuals",
    "plot_fit",
    "plot_photos",
    "report_html",
    "write_report",
]

#: Half-width of the curve's band in standard errors (about 95%).
BAND_SIGMAS = 1.96
#: Longest side (px) of a photo, cropped to the plate, as drawn in the report.
PHOTO_MAX_SIDE = 700
#: Photos side by side in the report's figure.
PHOTO_COLUMNS = 3


@dataclass(frozen=True)
class CriterionRow:
    """One model of the comparison, as the report's table shows it.

    Attributes
    ----------
    method : str
    n_params, n_points : int
    rms : float
        Residual RMS on the training pockets (linear gray).
    aic, bic : float
    delta : float
        This model's criterion minus the chosen one's (0 for the chosen; nan if none).
    ok : bool
    chosen : bool
    message : str
    """

    method: str
    n_params: int
    n_points: int
    rms: float
    aic: float
    bic: float
    delta: float
    ok: bool
    chosen: bool
    message: str


def criterion_rows(calibration: Calibration) -> list[CriterionRow]:
    """The candidates of ``calibration`` with their criterion relative to the chosen one."""
    chosen = calibration.fit.method
    best = next((getattr(c, calibration.criterion) for c in calibration.candidates if c.method == chosen), math.nan)
    return [
        CriterionRow(c.method, c.n_params, c.n_points, c.rms, c.aic, c.bic,
                     getattr(c, calibration.criterion) - best, c.ok, c.method == chosen, c.message)
        for c in calibration.candidates
    ]


def plot_residuals(E: np.ndarray, gray: np.ndarray, calibration: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Model - measured gray (linear) of the fitted and of the held-out pockets, as plotted.

    The fitted ones against the final curve; the held-out ones against the chosen model
    fitted without them (their prediction error, whose RMS is ``calibration.heldout_rms``),
    not against the final curve, which was refitted on them too. Empty where no curve.
    """
    held = np.zeros(len(E), dtype=bool)
    held[calibration.heldout] = True
    curve = calibration.fit.curve
    if curve is None:
        return np.zeros(0), np.zeros(0)
    chosen = next((c.curve for c in calibration.candidates
                   if c.method == calibration.fit.method and c.curve is not None), curve)
    return curve.gray(E[~held]) - gray[~held], chosen.gray(E[held]) - gray[held]


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _figure(size):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=100, layout="constrained")


def plot_fit(E: np.ndarray, gray: np.ndarray, calibration: Calibration) -> bytes:
    """PNG bytes: measured points (held-out marked), the fitted curve with its band, residuals.

    The band is :data:`BAND_SIGMAS` standard errors of the curve (:func:`calib.fit.curve_sigma`).
    """
    fig = _figure((7, 6))
    ax, rax = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    held = np.zeros(len(E), dtype=bool)
    held[calibration.heldout] = True
    curve = calibration.fit.curve
    if len(E):
        for a in (ax, rax):  # the curve is extrapolated there
            a.axvspan(0.0, float(E.min()), color="0.85", lw=0, label="outside the fitted range" if a is ax else None)
    if curve is not None:
        grid = np.linspace(0.0, max(1.0, float(E.max())), 200)
        sigma = curve_sigma(calibration.fit, grid)
        if np.all(np.isfinite(sigma)):
            ax.fill_between(grid, curve.gray(grid) - BAND_SIGMAS * sigma, curve.gray(grid) + BAND_SIGMAS * sigma,
                            color="C2", alpha=0.3, lw=0, label="95% band of the curve")
            rax.fill_between(grid, -BAND_SIGMAS * sigma, BAND_SIGMAS * sigma, color="C2", alpha=0.3, lw=0)
        ax.plot(grid, curve.gray(grid), "-", color="C2", label=f"{curve.method} ({calibration.criterion.upper()} choice)")
        fitted, predicted = plot_residuals(E, gray, calibration)
        rax.plot(E[~held], fitted, "o", ms=3, color="C0")
        rax.plot(E[held], predicted, "s", ms=4, mfc="none", color="C1")
    ax.plot(E[~held], gray[~held], "o", ms=4, color="C0", label="fitted pockets")
    ax.plot(E[held], gray[held], "s", ms=5, mfc="none", color="C1", label="held-out pockets (predicted without them)")
    rax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("floor gray (linear)")
    ax.set_title(calibration.message, fontsize=8, wrap=True)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    rax.grid(alpha=0.3)
    rax.set_xlabel("simulated floor irradiance E (relative to open sky)")
    rax.set_ylabel("model - measured")
    return _png(fig)


def _square(center, side: float) -> np.ndarray:
    cx, cy = center
    h = side / 2
    return np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h], [cx - h, cy - h]])


def _to_photo(homography: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.column_stack([pts, np.ones(len(pts))]) @ homography.T
    return p[:, :2] / p[:, 2:3]


def _draw_photo(ax, photo: Photo, measurement: PlateMeasurement, plate: Plate, heldout: set[int]) -> None:
    """One photo (sRGB, cropped to the plate as found) with the plate and pockets drawn on it."""
    import cv2

    hom = measurement.location.homography
    outline = _to_photo(hom, np.array([[0, 0], [plate.width_mm, 0], [plate.width_mm, plate.height_mm],
                                       [0, plate.height_mm], [0, 0]], dtype=np.float64))
    lum = photo.luminance
    pad = 0.08 * np.ptp(outline, axis=0).max()
    c0, r0 = np.maximum(np.floor(outline.min(axis=0) - pad).astype(int), 0)
    c1, r1 = np.minimum(np.ceil(outline.max(axis=0) + pad).astype(int), [lum.shape[1], lum.shape[0]])
    crop = lum[r0:r1, c0:c1]
    factor = max(1.0, max(crop.shape) / PHOTO_MAX_SIDE)
    if factor > 1.0:
        size = (max(1, round(crop.shape[1] / factor)), max(1, round(crop.shape[0] / factor)))
        crop = cv2.resize(crop.astype(np.float32), size, interpolation=cv2.INTER_AREA).astype(np.float64)
    # photo pixel centres (col, row) in the crop's drawn extent: the image spans [c0 - 0.5, c1 - 0.5]
    ax.imshow(srgb_encode(np.clip(crop, 0.0, 1.0)), cmap="gray", vmin=0, vmax=1,
              extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5))
    ax.set_axis_off()
    ax.plot(outline[:, 0], outline[:, 1], "-", color="#1f77ff", lw=1.0, label="plate as found")
    rings = measurement.location.corners_px
    ax.plot(rings[:, 0], rings[:, 1], "+", color="#1f77ff", ms=12, mew=1.5, label="corner rings")
    bar = _to_photo(hom, np.array([plate.orientation.center_mm], dtype=np.float64))
    ax.plot(bar[:, 0], bar[:, 1], "D", color="#1f77ff", ms=4, label="orientation bar")
    kinds = {"fitted": ("#00a040", []), "held out": ("#ff7f00", []), "left out": ("#e00000", [])}
    for p in plate.pockets:
        kind = "left out" if not np.isfinite(measurement.floor_gray[p.index]) else (
            "held out" if p.index in heldout else "fitted")
        kinds[kind][1].append(_to_photo(hom, _square(p.center_mm, p.size_mm * FLOOR_INNER_FRACTION)))
    for name, (colour, squares) in kinds.items():
        for i, sq in enumerate(squares):
            ax.plot(sq[:, 0], sq[:, 1], "-", color=colour, lw=0.9, label=f"{name} pockets" if i == 0 else None)
    ax.set_title(Path(measurement.path).name if measurement.path else "photo", fontsize=9)


def plot_photos(photos: Sequence[Photo], measurements: Sequence[PlateMeasurement], plate: Plate, heldout=()) -> bytes:
    """PNG bytes: every photo (sRGB, cropped to the plate) with the plate as the analysis found it.

    The plate's outline through the fitted homography, the ring centres, the orientation
    bar, and each pocket's measured floor region: fitted, held out (plate pocket indices
    ``heldout``) or left out (too few pixels).
    """
    n = len(photos)
    if n == 0 or n != len(measurements):
        raise InputError(f"give one measurement per photo, got {n} photos and {len(measurements)} measurements")
    cols = min(n, PHOTO_COLUMNS)
    rows = math.ceil(n / cols)
    fig = _figure((9.0, 9.0 / cols * rows * 1.15 + 0.4))
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    held = {int(i) for i in heldout}
    for ax, photo, m in zip(axes, photos, measurements):
        _draw_photo(ax, photo, m, plate, held)
    for ax in axes[n:]:
        ax.set_axis_off()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    return _png(fig)


def _num(value, fmt: str = ".4f") -> str:
    return "&ndash;" if value is None or not math.isfinite(value) else format(value, fmt)


def _criterion_table(calibration: Calibration) -> str:
    crit = calibration.criterion.upper()
    rows = []
    for r in criterion_rows(calibration):
        style = ' style="font-weight:bold;background:#e9f7ec"' if r.chosen else ""
        rows.append(f"<tr{style}><td>{html.escape(r.method)}{' (chosen)' if r.chosen else ''}</td><td>{r.n_params}</td>"
                    f"<td>{r.n_points}</td><td>{_num(r.rms)}</td><td>{_num(r.aic, '.1f')}</td><td>{_num(r.bic, '.1f')}</td>"
                    f"<td>{_num(r.delta, '+.1f')}</td><td>{'yes' if r.ok else 'no'}</td><td>{html.escape(r.message)}</td></tr>")
    return (f'<table id="criterion-table"><tr><th>model</th><th>parameters</th><th>points</th><th>RMS</th>'
            f"<th>AIC</th><th>BIC</th><th>&Delta;{crit}</th><th>fits well</th><th>message</th></tr>\n"
            + "\n".join(rows) + "\n</table>")


def _why(calibration: Calibration) -> str:
    crit = calibration.criterion.upper()
    rows = criterion_rows(calibration)
    others = sorted((r for r in rows if not r.chosen and r.ok and math.isfinite(r.delta)), key=lambda r: r.delta)
    text = (f"Each model was fitted on the training pockets (held-out ones left out). {crit} weighs the fit "
            f"(weighted chi-square) against the number of parameters, "
            + ("BIC = n ln(&chi;&sup2;/n) + k ln n" if crit == "BIC" else "AIC = n ln(&chi;&sup2;/n) + 2k")
            + f"; the lowest {crit} among the models that fit well wins.")
    if others:
        d = others[0].delta
        strength = ("very strong" if d > 10 else "strong" if d > 6 else "positive" if d > 2 else "weak")
        text += (f" The next best, {html.escape(others[0].method)}, is {d:.1f} higher: {strength} evidence for "
                 f"{html.escape(calibration.fit.method)}" + (" (Kass and Raftery's scale)." if crit == "BIC" else "."))
    return f"<p>{text}</p>"


def _validity(profile: Profile | None) -> str:
    if profile is None:
        return "<p>No profile was written: no model gave a curve.</p>"
    v = profile.validity

    def span(pair, unit):
        return "&ndash;" if pair is None else f"{pair[0]:g} to {pair[1]:g}{unit}"

    irr = "&ndash;" if v.irradiance is None else f"{v.irradiance[0]:.3f} to {v.irradiance[1]:.3f}"
    gray = "&ndash;" if v.irradiance is None else (
        f"{float(profile.curve.gray(v.irradiance[0])):.3f} to {float(profile.curve.gray(v.irradiance[1])):.3f}")
    return (f'<table id="validity"><tr><th>pocket sizes</th><td>{span(v.sizes_mm, " mm")}</td></tr>'
            f"<tr><th>pocket depths</th><td>{span(v.depths_mm, ' mm')}</td></tr>"
            f"<tr><th>floor irradiance E</th><td>{irr}</td></tr>"
            f"<tr><th>floor gray (linear)</th><td>{gray}</td></tr></table>"
            "<p>Carve modules and depths inside these ranges; outside them the curve is extrapolated.</p>")


def report_html(
    *,
    plate: Plate,
    photos: Sequence[Photo],
    measurements: Sequence[PlateMeasurement],
    irradiance: np.ndarray,
    gray: np.ndarray,
    pockets: np.ndarray,
    calibration: Calibration,
    profile: Profile | None,
    files: dict[str, str],
    settings: dict[str, str],
) -> str:
    """The calibration report (HTML text, self-contained).

    Parameters
    ----------
    plate : Plate
    photos, measurements : sequences of Photo and PlateMeasurement, one per photo
    irradiance, gray : (n,) float
        The pairs fitted (every measured pocket of every photo).
    pockets : (n,) int
        The plate pocket of each pair.
    calibration : Calibration
    profile : Profile or None
        The profile written (None when no curve was fitted).
    files : dict of str to str
        What was written (name -> path), listed.
    settings : dict of str to str
        The model settings used (albedo, bounces, rays, seed ...), listed.
    """
    e = html.escape
    ok = calibration.ok
    held_pockets = np.unique(pockets[calibration.heldout]) if len(calibration.heldout) else np.zeros(0, int)
    verdict = (f'<div id="verdict" class="{"ok" if ok else "bad"}"><b>{"OK" if ok else "NOT OK"}</b>: '
               f"{e(calibration.message)}. "
               + ("The profile can be used." if ok else
                  "The profile is written marked poor (calibrate exits 1): check the light, the focus and the "
                  "plate outline on the photos below, then photograph again.") + "</div>")
    warnings = [f"{Path(m.path).name if m.path else 'photo'}: {w}" for m in measurements for w in m.warnings]
    warn = "" if not warnings else "<ul>" + "".join(f"<li>{e(w)}</li>" for w in warnings) + "</ul>"
    about = {}
    if profile is not None:
        pr = profile.printer
        about = {"profile": profile.name, "created": profile.created, "printer": pr.name,
                 "nozzle": "" if pr.nozzle_mm is None else f"{pr.nozzle_mm:g} mm",
                 "layer height": "" if pr.layer_height_mm is None else f"{pr.layer_height_mm:g} mm",
                 "material": profile.material_name, "colour": profile.colour, "lighting": profile.lighting}
    about["plate"] = plate.id
    about.update(settings)
    about_rows = "".join(f"<tr><th>{e(k)}</th><td>{e(v) if v else '&ndash; (not given)'}</td></tr>"
                         for k, v in about.items())
    photo_rows = []
    for i, (ph, m) in enumerate(zip(photos, measurements), start=1):
        name = Path(m.path).name if m.path else f"photo {i}"
        photo_rows.append(
            f"<tr><td>{e(name)}</td><td><code>{e((m.sha256 or '')[:12])}</code></td><td>{e(m.source)}</td>"
            f"<td>{m.location.px_per_mm:.1f}</td><td>{m.white:.3f}</td><td>{100 * m.gradient:.0f}%</td>"
            f"<td>{100 * m.clipped_fraction:.2f}%</td><td>{int(np.isfinite(m.floor_gray).sum())} of {len(plate.pockets)}</td>"
            f"<td>{'unclear' if m.id_read is None else f'SQP-{m.id_read:04d}'}</td></tr>")
    fit = calibration.fit
    params = "".join(
        f"<tr><td>{e(k)}</td><td>{v:.6g}</td><td>{_num(fit.stderr.get(k), '.3g')}</td></tr>"
        for k, v in fit.params.items())
    fitted, predicted = plot_residuals(irradiance, gray, calibration)
    file_rows = "".join(f"<tr><th>{e(k)}</th><td><code>{e(v)}</code></td></tr>" for k, v in files.items())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>shadowqr calibration report: {e(profile.name if profile else 'no profile')}</title>
<style>{PAGE_STYLE}
#verdict{{padding:0.6em 0.9em;margin:0.8em 0;font-size:1.1em}}#verdict.ok{{background:#e3f6e6;border-left:6px solid #1a9c3a}}
#verdict.bad{{background:#fde6e4;border-left:6px solid #d0301f}}img.fig{{width:100%;max-width:46em;display:block}}
figure{{margin:0.8em 0}}figcaption{{font-size:0.9em;color:#444}}
</style></head><body>
<h1>Calibration report{': ' + e(profile.name) if profile else ''}</h1>
{verdict}
{warn}
<h2>What was calibrated</h2>
<table id="about">{about_rows}</table>

<h2>Photos</h2>
<table id="photos"><tr><th>photo</th><th>SHA-256</th><th>decoded</th><th>px per mm</th><th>white</th>
<th>gradient</th><th>clipped</th><th>pockets measured</th><th>id read</th></tr>
{''.join(photo_rows)}
</table>
<figure><img class="fig" id="photo-plot" src="{png_data_uri(plot_photos(photos, measurements, plate, held_pockets))}"
alt="the photos with the plate as the analysis found it"><figcaption>The plate as the analysis found it in each
photo; squares are the measured floor regions (the inner {FLOOR_INNER_FRACTION:g} of each pocket's side).</figcaption></figure>

<h2>Fit</h2>
<figure><img class="fig" id="fit-plot" src="{png_data_uri(plot_fit(irradiance, gray, calibration))}"
alt="measured floor gray against simulated irradiance, the fitted curve, its band and the residuals">
<figcaption>{len(irradiance)} pocket floors (all photos). Band: {BAND_SIGMAS:g} standard errors of the curve
from its parameter covariance. Residuals below: fitted pockets against the final curve, held-out pockets
against the model fitted without them.</figcaption></figure>
<table id="params"><tr><th>parameter of {e(fit.method)}</th><th>value</th><th>standard error</th></tr>{params}</table>

<h2>Held-out error</h2>
<table id="heldout"><tr><th>pockets held out</th><td>{len(held_pockets)} ({len(calibration.heldout)} points)</td></tr>
<tr><th>RMS of their prediction</th><td>{_num(calibration.heldout_rms)}</td></tr>
<tr><th>largest</th><td>{_num(calibration.heldout_max)}</td></tr>
<tr><th>fit RMS (all points, final curve)</th><td>{_num(fit.rms)}</td></tr>
<tr><th>largest fit residual</th><td>{_num(float(np.max(np.abs(fitted))) if len(fitted) else math.nan)}</td></tr></table>
<p>Held-out pockets are left out of every photo's fit; their error is the profile's prediction error on
pockets it has not seen.{'' if len(predicted) else ' None were held out (--holdout 0).'}</p>

<h2>Model chosen</h2>
{_criterion_table(calibration)}
{_why(calibration)}

<h2>Valid range</h2>
{_validity(profile)}

<h2>Files</h2>
<table id="files">{file_rows}</table>
</body></html>
"""


def write_report(path: str | Path, text: str) -> Path:
    """Write the report ``text`` to ``path`` atomically.

    Raises
    ------
    InputError
        ``path`` cannot be written.
    """
    try:
        return atomic_write_text(path, text)
    except OSError as exc:
        raise InputError(f"cannot write the report {path}: {exc.strerror or exc}; "
                         "give --report a path you can write to") from None
