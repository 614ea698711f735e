"""The technician's calibration sheet: ``protocol.html`` and ``plate.png`` for one plate.

A sheet a technician follows alone, printed or on a tablet, offline: a rendered picture
of the plate with its marks labelled (:func:`plate_picture`, embedded in the page as a
data URI and written beside it), the print settings, numbered steps for the light and
the photos (how many, from how far, how square, how exposed), the complete
``shadowqr calibrate`` command for this plate (:func:`calibrate_command`), a check list
of what calibrate verifies and, for each way it refuses a photo, what to do
(:data:`REFUSALS`; tests hold it against the messages :mod:`calib.photo` raises).

The numbers come from the plate and the analysis: the pixels per mm the smallest pocket
needs (:func:`recommended_px_per_mm`), the camera angle at which the walls of the
narrowest deep pocket start to hide its measured floor (:func:`max_view_angle_deg`) and
the distance that keeps the plate's corners within that angle (:func:`min_distance_mm`).

Examples
--------
>>> from calib.plate import make_plate
>>> plate = make_plate(sizes=(1.0, 2.0), depths=(0.5, 1.0))
>>> round(max_view_angle_deg(plate), 1)
14.0
>>> calibrate_command(plate, PrintSettings(0.4, 0.2))[:4]
['shadowqr', 'calibrate', 'photo-1.jpg', 'photo-2.jpg']
"""

from __future__ import annotations

import base64
import html
import io
import math
import shlex
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.fit import POOR_FIT_RMS
from calib.photo import (
    CLIP_FRACTION,
    GRADIENT_WARNING,
    MIN_FLOOR_SIDE_PX,
    MIN_POCKETS,
    MIN_PX_PER_MM,
    ORIENT_CONTRAST,
)
from calib.plate import (
    DEFAULT_NOZZLE_MM,
    FLOOR_INNER_FRACTION,
    MIN_POCKET_NOZZLES,
    Plate,
    plate_mesh,
)
from sim.camera import Camera
from sim.color import srgb_encode
from sim.errors import InputError
from sim.files import atomic_write_bytes, atomic_write_text
from sim.render import render

__all__ = [
    "PROTOCOL_PX_PER_MM",
    "PROTOCOL_PHOTOS",
    "DEFAULT_LAYER_HEIGHT_MM",
    "PICTURE_PX_PER_MM",
    "PICTURE_RAYS",
    "COMMAND_PLACEHOLDERS",
    "PAGE_STYLE",
    "PrintSettings",
    "Refusal",
    "REFUSALS",
    "SheetFiles",
    "refusal_for",
    "recommended_px_per_mm",
    "max_view_angle_deg",
    "min_distance_mm",
    "calibrate_command",
    "png_data_uri",
    "plate_picture",
    "protocol_html",
    "write_sheet",
]

#: Fewest pixels per mm the sheet asks for (more where the smallest pockets need it,
#: see :func:`recommended_px_per_mm`).
PROTOCOL_PX_PER_MM = 8
#: Photos the sheet asks for: the fit uses all of them, and a pocket held out is held out
#: of each (calib.fit.holdout_split), so more photos average the sensor noise down.
PROTOCOL_PHOTOS = 3
#: The layer height the sheet names unless told (mm).
DEFAULT_LAYER_HEIGHT_MM = 0.2
#: Resolution (px per mm) and AO rays per pixel of the plate's picture.
PICTURE_PX_PER_MM = 6.0
PICTURE_RAYS = 32
#: Words of the sheet's calibrate command the technician replaces (option -> placeholder).
COMMAND_PLACEHOLDERS = {
    "--out": "my-printer-material.toml",
    "--printer": "PRINTER",
    "--material": "PLA",
    "--colour": "white",
    "--lighting": "LIGHTING",
}


@dataclass(frozen=True)
class PrintSettings:
    """How the plate is to be printed: what the sheet says and its calibrate command records.

    Attributes
    ----------
    nozzle_mm : float > 0
    layer_height_mm : float > 0
    left_out_mm : tuple of float
        Pocket sizes left out of the plate as too narrow for the nozzle
        (:func:`calib.plate.narrow_sizes`); said on the sheet.
    """

    nozzle_mm: float = DEFAULT_NOZZLE_MM
    layer_height_mm: float = DEFAULT_LAYER_HEIGHT_MM
    left_out_mm: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name in ("nozzle_mm", "layer_height_mm"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a length in mm > 0, got {value!r}")


@dataclass(frozen=True)
class Refusal:
    """One way ``shadowqr calibrate`` refuses a photo.

    Attributes
    ----------
    key : str
        Words every such message holds (a fixed part of the :class:`sim.errors.PhotoError`
        raised in :mod:`calib.photo`).
    cause : str
        What it means, for the technician.
    remedy : str
        What to do.
    """

    key: str
    cause: str
    remedy: str


#: Every refusal of a photo, in the order the analysis meets them (tests check each
#: PhotoError message of calib.photo holds one key, and each key is in a message).
REFUSALS: tuple[Refusal, ...] = (
    Refusal("does not exist", "The photo's path is wrong.", "Check the file name in the command."),
    Refusal("unknown photo type", "The file is not a RAW, JPEG, PNG or TIFF file.",
            "Give the camera's own RAW or JPEG file, or export PNG/TIFF."),
    Refusal("cannot decode the image", "The file is damaged or not what its suffix says.",
            "Copy the photo from the camera again."),
    Refusal("cannot read it as camera RAW", "This RAW format is not one LibRaw reads.",
            "Export a 16-bit TIFF (linear, with --transfer linear) or the camera's JPEG."),
    Refusal("must be (H, W) gray or (H, W, 3) RGB", "The image has an unusual channel layout.",
            "Export an ordinary RGB or gray image."),
    Refusal("holds nan or inf values", "A float image with undefined pixels.",
            "Export the photo again as 16-bit TIFF or JPEG."),
    Refusal("too small to analyse", "The image is a thumbnail.", "Use the full-size photo."),
    Refusal("the photo is black", "Nothing was exposed.", "Check the lens cap, the light and the exposure."),
    Refusal("plate not found", "The plate or its four corner rings were not found.",
            "Whole plate in the frame, filling most of it, square on, on a dark matte background, "
            "in even diffuse light (steps 2 and 3)."),
    Refusal("orientation not found", "The bar beside the bottom-left ring does not stand out.",
            "Photograph the top face (not the bottom, not a mirror image); check it is this plate."),
    Refusal("px per mm", "The plate is too small in the photo.",
            "Move closer or zoom in optically until the plate fills most of the frame."),
    Refusal("pockets have a floor", "Too few pocket floors are large enough in the photo.",
            "Move closer or zoom in optically."),
    Refusal("outside the photo", "Part of the plate is cut off.", "Keep the whole plate, with its margin, in the frame."),
    Refusal("the photo is clipped", "The flat margin is at full scale: the white reference is lost.",
            "Lower the exposure (step 3.5) until nothing on the plate touches the right end of the histogram."),
    Refusal("no flat margin visible", "The flat margin round the pockets cannot be seen.",
            "Photograph the whole plate, margin included."),
    Refusal("margin reads black", "The plate's margin is dark: wrong exposure or light.",
            "Check the exposure and the light, then photograph again."),
    Refusal("the photo shows plate", "The carved id is another plate's.",
            "Pass the plate.json written with the photographed plate (its id is on the sheet)."),
)


def refusal_for(message: str) -> Refusal | None:
    """The :data:`REFUSALS` entry a refusal ``message`` belongs to (None if none)."""
    return next((r for r in REFUSALS if r.key in message), None)


@dataclass(frozen=True)
class SheetFiles:
    """Paths written by :func:`write_sheet`."""

    protocol: Path
    picture: Path


def recommended_px_per_mm(plate: Plate) -> int:
    """Pixels per mm on the plate at which a photo measures every pocket, the smallest too.

    The analysis (:mod:`calib.photo`) leaves out a pocket whose inner floor spans fewer
    than ``MIN_FLOOR_SIDE_PX`` photo pixels a side; this is one pixel per mm more than
    the smallest pocket needs, and at least :data:`PROTOCOL_PX_PER_MM`.
    """
    need = MIN_FLOOR_SIDE_PX / (min(plate.sizes_mm) * FLOOR_INNER_FRACTION)
    return max(PROTOCOL_PX_PER_MM, math.ceil(need) + 1)


def max_view_angle_deg(plate: Plate) -> float:
    """Largest angle (degrees) between the camera's line of sight and the plate's normal
    at which every pocket's measured floor is still seen whole.

    Seen at an angle ``theta`` the wall of a pocket of depth ``t`` hides a strip
    ``t tan(theta)`` of its floor; the measured region (its inner
    :data:`calib.plate.FLOOR_INNER_FRACTION`) stays clear of it while
    ``t tan(theta) <= w (1 - FLOOR_INNER_FRACTION) / 2``. The narrowest deep pocket sets it.
    """
    ratio = min(p.size_mm * (1.0 - FLOOR_INNER_FRACTION) / 2.0 / p.depth_mm for p in plate.pockets)
    return math.degrees(math.atan(ratio))


def min_distance_mm(plate: Plate) -> float:
    """Closest camera distance (mm) at which, square on over the plate's centre, its
    corners are seen within :func:`max_view_angle_deg` (a shorter lens sees them more
    obliquely)."""
    half_diagonal = 0.5 * math.hypot(plate.width_mm, plate.height_mm)
    return half_diagonal / math.tan(math.radians(max_view_angle_deg(plate)))


def calibrate_command(plate: Plate, settings: PrintSettings, photos: int = PROTOCOL_PHOTOS) -> list[str]:
    """The ``shadowqr calibrate`` command line for ``plate``, as argv words.

    Photos are ``photo-1.jpg`` ... (renamed by the technician, or replaced by the camera's
    names); the words of :data:`COMMAND_PLACEHOLDERS` are to be replaced. Every option the
    profile records is named: the printer, nozzle, layer height, material, colour, light.
    """
    p = COMMAND_PLACEHOLDERS
    return [
        "shadowqr", "calibrate", *(f"photo-{i}.jpg" for i in range(1, photos + 1)),
        "--plate", "plate.json", "--out", p["--out"],
        "--printer", p["--printer"], "--nozzle", f"{settings.nozzle_mm:g}",
        "--layer-height", f"{settings.layer_height_mm:g}",
        "--material", p["--material"], "--colour", p["--colour"], "--lighting", p["--lighting"],
    ]


# ------------------------------------------------------------------------ the picture


def _render_top(plate: Plate) -> np.ndarray:
    """(H, W) linear gray: the plate seen from above, ambient occlusion of a matte white."""
    cx, cy, top = plate.width_mm / 2, plate.height_mm / 2, plate.thickness_mm
    size = (int(round(plate.width_mm * PICTURE_PX_PER_MM)), int(round(plate.height_mm * PICTURE_PX_PER_MM)))
    # a third of a pixel off the mm grid: no pixel centre sits exactly on a pocket wall
    dx = 1.0 / (3.0 * PICTURE_PX_PER_MM)
    cam = Camera.look_at((cx + dx, cy + dx, top + 100.0), (cx + dx, cy + dx, top), width_mm=plate.width_mm,
                         resolution=size)
    shot = render(plate_mesh(plate), cam, engine="ao", material="lambertian-0.87", bounces=0,
                  n_rays=PICTURE_RAYS, supersample=1, seed=0)
    return shot.gray


def plate_picture(plate: Plate) -> bytes:
    """PNG bytes: the plate from above (an AO render, sRGB) with its marks and pockets labelled.

    The corner rings, the orientation bar (which goes bottom-left), the carved id, the
    flat margin (the white reference) and each column's pocket size and row's depth.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    image = srgb_encode(np.clip(_render_top(plate), 0.0, 1.0))
    w, h = plate.width_mm, plate.height_mm
    xlim, ylim = (-40.0, w + 22.0), (-19.0, h + 12.0)
    fig = Figure(figsize=(6.5, 6.5 * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])), dpi=130)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(image, cmap="gray", vmin=0, vmax=1, extent=(0, w, 0, h), interpolation="antialiased")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_axis_off()
    ax.plot([0, w, w, 0, 0], [0, 0, h, h, 0], color="0.3", lw=0.8)
    style = dict(fontsize=9, color="#003d80", va="center",
                 arrowprops=dict(arrowstyle="->", color="#003d80", lw=0.8, shrinkB=4))
    tl = plate.mark_centers_mm[3]
    ax.annotate("corner ring\n(one in each corner)", tl, (-39, tl[1]), **style)
    ax.annotate("flat margin:\nthe white reference", (3.0, 0.5 * h), (-39, 0.5 * h), **style)
    ax.annotate("orientation bar:\nthis corner goes\nbottom-left", plate.orientation.center_mm,
                (-39, plate.orientation.center_mm[1]), **style)
    cells = [c.center_mm for c in plate.id_cells]
    mid = (0.5 * (cells[0][0] + cells[-1][0]), cells[0][1] - 1.0)
    ax.annotate(f"plate id {plate.id}: {len(cells)} places, a pocket for a 1 (bit 0 at left)", mid,
                (mid[0], -8), ha="center", **{k: v for k, v in style.items() if k != "va"}, va="center")
    gx, gy = plate.grid_origin_mm
    pitch = plate.pitch_mm
    for c, size in enumerate(plate.sizes_mm):
        ax.text(gx + (c + 0.5) * pitch, h + 1.5, f"{size:g}", ha="center", va="bottom", fontsize=8)
    ax.text(w / 2, h + 6.5, "pocket size, mm (columns)", ha="center", va="bottom", fontsize=9)
    for r, depth in enumerate(plate.depths_mm):
        ax.text(w + 1.5, gy + (r + 0.5) * pitch, f"{depth:g}", ha="left", va="center", fontsize=8)
    ax.text(w + 8, gy + 0.5 * len(plate.depths_mm) * pitch, "depth, mm\n(rows)", ha="left", va="center", fontsize=9)
    ax.text(w / 2, -15, f"{plate.id}: {w:g} x {h:g} x {plate.thickness_mm:g} mm, seen from above, top face up",
            ha="center", va="center", fontsize=9, color="0.25")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# ------------------------------------------------------------------------ the page


def png_data_uri(png: bytes) -> str:
    """A ``data:`` URI of PNG bytes: the image inside the page, which then works offline alone."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


#: The page style (CSS) of the sheet, and of the calibration report (calib.report).
PAGE_STYLE = """
body{font-family:sans-serif;max-width:48em;margin:1.5em auto;padding:0 1em;line-height:1.45;color:#111}
h1{font-size:1.6em;margin-bottom:0.2em}h2{margin-top:1.4em;border-bottom:1px solid #ccc}
img.plate{width:100%;display:block;margin:0.5em auto}
table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;vertical-align:top;text-align:left}
th{background:#eee}pre{background:#f4f4f4;padding:0.7em;white-space:pre-wrap;overflow-wrap:break-word;font-size:0.95em}
ol.steps>li{margin-bottom:0.45em}ul.checks{list-style:none;padding-left:0.3em}ul.checks li{margin:0.3em 0}ul.checks label{display:flex;gap:0.5em;align-items:baseline}
.note{background:#fff6d6;border-left:4px solid #e0b000;padding:0.4em 0.8em}
var{font-style:normal;background:#e6f0ff;padding:0 2px}.nowrap{white-space:nowrap}
@media print{body{max-width:none;margin:0}h2{break-after:avoid}table,pre,img,li{break-inside:avoid}}
"""


def _command_html(argv: list[str]) -> str:
    """The command as one shell line of HTML: each option with its value kept on one line
    where the page wraps it (the text, tags aside, is ``shlex.join(argv)``)."""
    groups: list[list[str]] = []
    for word in argv:
        if groups and len(groups[-1]) == 1 and groups[-1][0].startswith("--") and not word.startswith("--"):
            groups[-1].append(word)  # an option's value
        else:
            groups.append([word])
    return " ".join(f'<span class="nowrap">{html.escape(shlex.join(g))}</span>' for g in groups)


def _checks(plate: Plate) -> list[str]:
    px = recommended_px_per_mm(plate)
    return [
        "The plate is found: its four corner rings, on the largest bright region of the photo.",
        f"The orientation bar stands out (darker than the other corners' places by {100 * ORIENT_CONTRAST:g}% of white).",
        f"The carved id reads {plate.id} (a photo of another plate is refused).",
        f"At least {MIN_PX_PER_MM:g} px per mm on the plate (refused below); at {px} px per mm every pocket is measured.",
        "The whole plate lies inside the photo.",
        f"The flat margin is not clipped: at most {100 * CLIP_FRACTION:g}% of it at full scale.",
        f"At least {MIN_POCKETS} pocket floors are measured; smaller ones are left out, with a warning.",
        f"The light gradient across the plate is corrected; over {100 * GRADIENT_WARNING:g}% it warns.",
        f"The chosen model fits with a residual RMS of at most {POOR_FIT_RMS} (linear gray), and predicts the "
        f"held-out pockets as well; otherwise the profile is written marked poor and calibrate exits 1.",
    ]


def protocol_html(plate: Plate, settings: PrintSettings = PrintSettings(), picture: bytes | None = None) -> str:
    """The technician's sheet for ``plate`` (HTML text, self-contained).

    Parameters
    ----------
    plate : Plate
    settings : PrintSettings
        Nozzle and layer height the sheet names, sizes left out as too narrow.
    picture : bytes, optional
        PNG of :func:`plate_picture`, embedded as a data URI (none when omitted).
    """
    e = html.escape
    px = recommended_px_per_mm(plate)
    angle = max_view_angle_deg(plate)
    distance = min_distance_mm(plate)
    limiting = min(plate.pockets, key=lambda p: p.size_mm * (1.0 - FLOOR_INNER_FRACTION) / p.depth_mm)
    sizes = ", ".join(f"{s:g}" for s in plate.sizes_mm)
    depths = ", ".join(f"{d:g}" for d in plate.depths_mm)
    width_px = math.ceil(px * plate.width_mm)
    argv = calibrate_command(plate, settings)
    img = ""
    if picture is not None:
        img = f'<img class="plate" src="{png_data_uri(picture)}" alt="plate {e(plate.id)} seen from above, marks labelled">'
    narrow = ""
    if settings.left_out_mm:
        narrow = (f'<p class="note">Sizes {", ".join(f"{s:g}" for s in settings.left_out_mm)} mm are left out of this '
                  f"plate: narrower than {MIN_POCKET_NOZZLES:g} widths of the {settings.nozzle_mm:g} mm nozzle, they "
                  "close up in print and would spoil the fit (<code>shadowqr plate --keep-narrow</code> keeps them). "
                  "Carve modules of at least the smallest size on this plate.</p>")
    else:
        narrow = (f"<p>Every pocket is at least {MIN_POCKET_NOZZLES:g} widths of the {settings.nozzle_mm:g} mm nozzle "
                  f"({min(plate.sizes_mm):g} mm): each prints as a pocket. Print with this nozzle or a finer one.</p>")
    checks = "\n".join(f'<li><label><input type="checkbox"> {e(c)}</label></li>' for c in _checks(plate))
    refusals = "\n".join(f"<tr><td><code>{e(r.key)}</code></td><td>{e(r.cause)}</td><td>{e(r.remedy)}</td></tr>"
                         for r in REFUSALS)
    placeholders = ", ".join(f"<var>{e(v)}</var> ({e(k)})" for k, v in COMMAND_PLACEHOLDERS.items())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>shadowqr plate {e(plate.id)}: calibration sheet</title>
<style>{PAGE_STYLE}</style>
</head><body>
<h1>Calibration plate {e(plate.id)}</h1>
<p>Follow this sheet from top to bottom: print the plate, light it, photograph it {PROTOCOL_PHOTOS} times,
run one command, and file the report it writes with the profile.</p>
{img}
<p>{plate.width_mm:g} x {plate.height_mm:g} x {plate.thickness_mm:g} mm. {len(plate.pockets)} square pockets:
sizes {sizes} mm (columns, left to right), depths {depths} mm (rows, bottom to top). A deep square ring
marks each corner; the bar beside one ring marks the bottom-left corner; the row of small pockets along
the bottom edge is the plate id {e(plate.id)}, which the analysis reads; the flat margin is the white
reference.</p>

<h2>1. Print</h2>
<table>
<tr><th>file</th><td><code>plate.3mf</code> (or <code>plate.stl</code>), in mm, flat on the bed, top face up</td></tr>
<tr><th>nozzle</th><td>{settings.nozzle_mm:g} mm</td></tr>
<tr><th>layer height</th><td>{settings.layer_height_mm:g} mm (as for the parts this profile is for)</td></tr>
<tr><th>material</th><td>the material and colour to calibrate, one spool</td></tr>
<tr><th>top surface</th><td>solid top skin, no ironing, no fuzzy skin or texture</td></tr>
<tr><th>supports</th><td>no supports (the pockets need none)</td></tr>
</table>
{narrow}
<p>After printing: do not sand, paint or clean the pockets out with tools; blow out loose strings.
Write down the printer, nozzle, layer height, material and colour: they go into the command in step 4.</p>

<h2>2. Light</h2>
<ol class="steps">
<li>Diffuse light from all around, as an overcast sky: a room lit by ceiling lights and light walls, or a
window without direct sun. No direct sun, no spot lamp, no flash, no ring light.</li>
<li>Lay the plate flat on a dark matte background (black paper or cloth), away from walls.</li>
<li>Nothing casts a shadow on the plate (you, the camera, the tripod). The analysis corrects a slow
gradient across the plate; over {100 * GRADIENT_WARNING:g}% it warns.</li>
<li>Keep this light for every photo and write it down (<var>LIGHTING</var> in step 4).</li>
</ol>

<h2>3. Photograph</h2>
<ol class="steps">
<li>Take {PROTOCOL_PHOTOS} photos. Between photos turn the plate a quarter turn on the spot; the
analysis finds its orientation in each.</li>
<li>Camera square on: its axis within {angle:.1f}&deg; of the plate's normal (a level on the table and on the
camera back). Beyond that, the walls of the {limiting.size_mm:g} mm wide, {limiting.depth_mm:g} mm deep pocket
hide part of its measured floor.</li>
<li>Distance at least {distance / 1000:.2f} m, zoomed in optically (or a long lens) until the plate fills most of the
frame: closer, the corners are seen more than {angle:.1f}&deg; off axis. Crop afterwards rather than zoom digitally.</li>
<li>At least {px} pixels per mm on the plate: the {plate.width_mm:g} mm width over {width_px} pixels or more.
Fewer and the {min(plate.sizes_mm):g} mm pockets are left out; under {MIN_PX_PER_MM:g} px per mm the photo is refused.</li>
<li>Exposure: manual or locked, the same for every photo. Look at the histogram: the plate's peak (the margin)
must end clearly left of the right edge, and no highlight warning may blink on the plate. If unsure, start at
&minus;1 EV from the camera's automatic exposure. Over {100 * CLIP_FRACTION:g}% of the margin at full scale and the
photo is refused as clipped.</li>
<li>Fixed white balance (daylight or as shot), focus on the plate, ISO as low as the light allows
(a tripod and the self-timer avoid shake).</li>
<li>RAW (DNG, CR2, NEF, ARW ...) where the camera has it; else the camera's JPEG, not an edited copy.</li>
</ol>

<h2>4. Calibrate</h2>
<p>Copy the photos beside <code>plate.json</code>, name them <code>photo-1.jpg</code> ... (or put your file names in
the command), replace {placeholders} with what you wrote down, and run:</p>
<pre id="calibrate-command">{_command_html(argv)}</pre>
<p>It writes the profile (<code>.toml</code>), a plot of the fit (<code>.png</code>) and the calibration report
(<code>.html</code>) beside it. File the report with the profile. Carve with <code>--profile
my-printer-material.toml</code>.</p>

<h2>5. What calibrate checks</h2>
<ul class="checks">
{checks}
</ul>

<h2>6. If it refuses a photo</h2>
<p>It says why in one line and writes nothing. Find the words of the message in the left column:</p>
<table>
<tr><th>message holds</th><th>what it means</th><th>what to do</th></tr>
{refusals}
</table>
<p>A fit that is poor is not a refusal: the profile is written, marked poor, and calibrate exits 1. Read the
report: check the light (step 2), the focus and that the plate was found right (its outline is drawn on the photo).</p>
</body></html>
"""


def write_sheet(plate: Plate, out_dir: str | Path, settings: PrintSettings = PrintSettings()) -> SheetFiles:
    """Write ``protocol.html`` and ``plate.png`` (its picture, also embedded in it) into ``out_dir``.

    Raises
    ------
    InputError
        ``out_dir`` cannot be written.
    """
    out = Path(out_dir)
    files = SheetFiles(out / "protocol.html", out / "plate.png")
    picture = plate_picture(plate)
    try:
        atomic_write_bytes(files.picture, picture)
        atomic_write_text(files.protocol, protocol_html(plate, settings, picture))
    except OSError as exc:
        raise InputError(f"cannot write the sheet into {out}: {exc.strerror or exc}; "
                         "give --out a folder you can write to") from None
    return files
