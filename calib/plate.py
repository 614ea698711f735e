"""The reference plate: a grid of square pockets graded in size and depth.

The plate is itself a carving (:func:`carve.pockets.pocketed_plate`). Plate frame, mm:
``x`` to the right, ``y`` up, the top face at ``z = thickness``; seen from above with
``+y`` at the top of the image.

- Pockets: column ``c`` has size ``sizes[c]`` (growing along ``x``), row ``r`` depth
  ``depths[r]`` (growing along ``y``); pocket index ``r * len(sizes) + c``; all centred
  in cells of pitch ``max(sizes) + WALL_MM``.
- Registration marks, found without printed ink: a deep square ring (a slot of
  ``MARK_SLOT_MM`` round a ``MARK_OUTER_MM`` square) in each corner, the largest dark
  features on the plate; an orientation bar beside the bottom-left ring, along the
  bottom edge (the four places it could be under a rotation are all flat margin, so the
  darkest of them tells the orientation).
- The plate id, carved in: ``ID_BITS`` small square pockets along the bottom margin,
  one per bit of :attr:`Plate.id_number` (least significant first, left to right), a
  pocket for 1. The id is a hash of the layout, so a photo of another plate is caught.
- Flat margins round the grid: the white reference and the illumination gradient.

:func:`write_plate` writes ``plate.stl``, ``plate.3mf``, ``plate.json`` (the exact
geometry the analysis reads back with :func:`read_plate`) and ``protocol.html``.

Examples
--------
>>> plate = make_plate(sizes=(1.0, 2.0), depths=(0.5, 1.0))
>>> len(plate.pockets), plate.pockets[1].size_mm, plate.pockets[2].depth_mm
(4, 2.0, 1.0)
"""

from __future__ import annotations

import hashlib
import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from carve.export import export_mesh
from carve.files import atomic_write_json, atomic_write_text
from carve.pockets import Pocket, pocketed_plate
from sim.errors import InputError
from sim.versions import stamp

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = [
    "DEFAULT_SIZES",
    "DEFAULT_DEPTHS",
    "WALL_MM",
    "MARGIN_MM",
    "MIN_PLATE_MM",
    "FLOOR_MM",
    "MIN_THICKNESS_MM",
    "MARK_OUTER_MM",
    "MARK_SLOT_MM",
    "MARK_INSET_MM",
    "MARK_FLOOR_MM",
    "ORIENT_SIZE_MM",
    "ORIENT_GAP_MM",
    "ID_BITS",
    "ID_CELL_MM",
    "ID_PITCH_MM",
    "ID_DEPTH_MM",
    "ID_START_MM",
    "FLOOR_INNER_FRACTION",
    "PLATE_FORMAT",
    "PLATE_VERSION",
    "PROTOCOL_PX_PER_MM",
    "PlatePocket",
    "Rect",
    "Plate",
    "PlateFiles",
    "make_plate",
    "plate_mesh",
    "plate_to_dict",
    "plate_from_dict",
    "read_plate",
    "write_plate",
    "recommended_px_per_mm",
    "protocol_html",
]

#: Pocket sizes (mm), one column each: what carving uses, 0.6 to 3 mm modules.
DEFAULT_SIZES = (0.6, 0.9, 1.2, 1.6, 2.0, 2.5, 3.0)
#: Pocket depths (mm), one row each.
DEFAULT_DEPTHS = (0.2, 0.4, 0.7, 1.0, 1.5, 2.0, 3.0, 4.0)
#: Wall between neighbouring pockets of the largest size (mm).
WALL_MM = 2.0
#: Flat margin from the pocket grid to the plate edge (mm): marks, id, white reference.
MARGIN_MM = 12.0
#: Smallest plate side (mm): room for the marks, the id and the orientation bar.
MIN_PLATE_MM = 56.0
#: Material left under the deepest pocket (mm); the default thickness is max depth + this.
FLOOR_MM = 1.5
#: Thinnest plate (mm): room under the id pockets and depth for the marks.
MIN_THICKNESS_MM = 4.0
#: Outer side of a corner ring (mm).
MARK_OUTER_MM = 7.0
#: Slot width of a corner ring (mm).
MARK_SLOT_MM = 1.5
#: Plate edge to a ring's outer edge (mm).
MARK_INSET_MM = 2.5
#: Material left under the rings and the orientation bar (mm).
MARK_FLOOR_MM = 1.0
#: Orientation bar (along x, along y), mm.
ORIENT_SIZE_MM = (6.0, 1.5)
#: Gap from the bottom-left ring to the orientation bar (mm).
ORIENT_GAP_MM = 2.0
#: Bits of the carved plate id.
ID_BITS = 10
#: Side of an id pocket (mm), their pitch and depth.
ID_CELL_MM = 1.5
ID_PITCH_MM = 2.5
ID_DEPTH_MM = 3.0
#: x of the first id cell's centre from the plate's left edge (mm).
ID_START_MM = 21.0
#: Side of a pocket floor's measured region, as a fraction of the pocket side: its inner
#: part, away from the walls (photo analysis and simulated irradiance use the same one).
FLOOR_INNER_FRACTION = 0.5
#: Fewest pixels per mm the lab protocol asks for (more where the smallest pockets need it,
#: see :func:`recommended_px_per_mm`).
PROTOCOL_PX_PER_MM = 8
#: ``format`` and ``version`` of plate.json.
PLATE_FORMAT = "shadowqr-plate"
PLATE_VERSION = 1
#: Positions are rounded to this (mm) so that the boolean sees clean numbers.
_GRID_MM = 1e-3


@dataclass(frozen=True)
class PlatePocket:
    """One calibration pocket: index, centre (mm, plate frame), square size and depth (mm)."""

    index: int
    center_mm: tuple[float, float]
    size_mm: float
    depth_mm: float


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle of the plate frame, mm: centre and size (along x, along y)."""

    center_mm: tuple[float, float]
    size_mm: tuple[float, float]

    @property
    def low(self) -> tuple[float, float]:
        return (self.center_mm[0] - self.size_mm[0] / 2, self.center_mm[1] - self.size_mm[1] / 2)


@dataclass(frozen=True)
class Plate:
    """The reference plate's exact geometry (mm, plate frame; see the module docstring).

    Attributes
    ----------
    width_mm, height_mm, thickness_mm : float
    sizes_mm, depths_mm : tuple of float
        Pocket sizes (columns) and depths (rows).
    pitch_mm : float
        Pocket cell pitch.
    grid_origin_mm : (2,) float
        Lower-left corner of the pocket grid.
    pockets : tuple of PlatePocket
        Index ``r * len(sizes) + c``.
    mark_centers_mm : tuple of 4 (x, y)
        Ring centres, counter-clockwise from the bottom-left one.
    mark_depth_mm : float
    orientation : Rect
        The orientation bar (depth ``mark_depth_mm``).
    id_number : int
        The carved id, ``0 <= id < 2**ID_BITS``.
    id_cells : tuple of Rect
        Where each bit is carved (a pocket of depth ``ID_DEPTH_MM`` for a 1).
    """

    width_mm: float
    height_mm: float
    thickness_mm: float
    sizes_mm: tuple[float, ...]
    depths_mm: tuple[float, ...]
    pitch_mm: float
    grid_origin_mm: tuple[float, float]
    pockets: tuple[PlatePocket, ...]
    mark_centers_mm: tuple[tuple[float, float], ...]
    mark_depth_mm: float
    orientation: Rect
    id_number: int
    id_cells: tuple[Rect, ...]

    @property
    def id(self) -> str:
        """The plate id as written on files and profiles: ``"SQP-<number>"``."""
        return f"SQP-{self.id_number:04d}"

    @property
    def id_bits(self) -> tuple[int, ...]:
        """Bits of :attr:`id_number`, least significant first (left to right on the plate)."""
        return tuple((self.id_number >> i) & 1 for i in range(ID_BITS))

    @property
    def size_of(self) -> np.ndarray:
        """(n,) float, mm: size of each pocket."""
        return np.array([p.size_mm for p in self.pockets])

    @property
    def depth_of(self) -> np.ndarray:
        """(n,) float, mm: depth of each pocket."""
        return np.array([p.depth_mm for p in self.pockets])

    def feature_rects(self) -> list[tuple[Rect, float]]:
        """Every carved rectangle with its depth: pockets, ring sides, bar, id bits set."""
        rects = [(Rect(p.center_mm, (p.size_mm, p.size_mm)), p.depth_mm) for p in self.pockets]
        o, s = MARK_OUTER_MM, MARK_SLOT_MM
        for cx, cy in self.mark_centers_mm:
            for dx, dy, w, h in ((0, -(o - s) / 2, o, s), (0, (o - s) / 2, o, s),
                                 (-(o - s) / 2, 0, s, o), ((o - s) / 2, 0, s, o)):
                rects.append((Rect((cx + dx, cy + dy), (w, h)), self.mark_depth_mm))
        rects.append((self.orientation, self.mark_depth_mm))
        rects += [(cell, ID_DEPTH_MM) for cell, bit in zip(self.id_cells, self.id_bits) if bit]
        return rects


@dataclass(frozen=True)
class PlateFiles:
    """Paths written by :func:`write_plate`."""

    stl: Path
    three_mf: Path
    json: Path
    protocol: Path


def _round(v: float) -> float:
    return float(round(v / _GRID_MM) * _GRID_MM)


def _as_lengths(values, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a list of numbers (mm)") from None
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError(f"{name} must be a non-empty list of finite numbers > 0 mm, got {values!r}")
    if len(set(arr.tolist())) != arr.size:
        raise InputError(f"{name} must not repeat a value, got {values!r}")
    return tuple(float(v) for v in np.sort(arr))


def _layout_id(sizes, depths, thickness) -> int:
    text = json.dumps({"sizes": sizes, "depths": depths, "thickness": thickness,
                       "version": PLATE_VERSION}, sort_keys=True)
    return int(hashlib.sha256(text.encode()).hexdigest(), 16) % (1 << ID_BITS)


def make_plate(
    sizes=DEFAULT_SIZES, depths=DEFAULT_DEPTHS, thickness: float | None = None
) -> Plate:
    """Lay out a reference plate.

    Parameters
    ----------
    sizes : sequence of float > 0, mm
        Pocket sizes, one column each (sorted here).
    depths : sequence of float > 0, mm
        Pocket depths, one row each (sorted here).
    thickness : float, mm, optional
        Plate thickness; default ``max(max(depths) + FLOOR_MM, MIN_THICKNESS_MM)``. Leaves ``MARK_FLOOR_MM``
        under the marks, which are ``thickness - MARK_FLOOR_MM`` deep; at least
        ``max(max(depths) + 0.5, MIN_THICKNESS_MM)``.

    Returns
    -------
    Plate

    Raises
    ------
    InputError
        Empty, repeated, non-positive values; a thickness that leaves no floor.
    """
    sizes = _as_lengths(sizes, "sizes")
    depths = _as_lengths(depths, "depths")
    if thickness is None:
        thickness = max(max(depths) + FLOOR_MM, MIN_THICKNESS_MM)
    try:
        thickness = float(thickness)
    except (TypeError, ValueError):
        raise InputError(f"thickness must be a number (mm), got {thickness!r}") from None
    least = max(max(depths) + 0.5, MIN_THICKNESS_MM)
    if not np.isfinite(thickness) or thickness < least:
        raise InputError(
            f"thickness {thickness!r} mm leaves too little floor under the {max(depths)} mm pockets "
            f"or the marks; use at least {least:g} mm (default max(max depth + {FLOOR_MM}, {MIN_THICKNESS_MM}))"
        )
    pitch = max(sizes) + WALL_MM
    grid_w, grid_h = pitch * len(sizes), pitch * len(depths)
    width = max(MIN_PLATE_MM, grid_w + 2 * MARGIN_MM)
    height = max(MIN_PLATE_MM, grid_h + 2 * MARGIN_MM)
    x0, y0 = _round((width - grid_w) / 2), _round((height - grid_h) / 2)
    pockets = tuple(
        PlatePocket(r * len(sizes) + c, (_round(x0 + (c + 0.5) * pitch), _round(y0 + (r + 0.5) * pitch)), s, d)
        for r, d in enumerate(depths)
        for c, s in enumerate(sizes)
    )
    m = MARK_INSET_MM + MARK_OUTER_MM / 2
    marks = ((m, m), (width - m, m), (width - m, height - m), (m, height - m))
    orient = Rect((MARK_INSET_MM + MARK_OUTER_MM + ORIENT_GAP_MM + ORIENT_SIZE_MM[0] / 2, m), ORIENT_SIZE_MM)
    cells = tuple(Rect((ID_START_MM + i * ID_PITCH_MM, m), (ID_CELL_MM, ID_CELL_MM)) for i in range(ID_BITS))
    return Plate(
        width_mm=width, height_mm=height, thickness_mm=thickness, sizes_mm=sizes, depths_mm=depths,
        pitch_mm=pitch, grid_origin_mm=(x0, y0), pockets=pockets,
        mark_centers_mm=tuple((_round(x), _round(y)) for x, y in marks),
        mark_depth_mm=_round(thickness - MARK_FLOOR_MM), orientation=orient,
        id_number=_layout_id(sizes, depths, thickness), id_cells=cells,
    )


def plate_mesh(plate: Plate) -> "trimesh.Trimesh":
    """The plate as a watertight mesh (mm), pockets cut from its top face ``z = thickness``."""
    pockets = []
    for rect, depth in plate.feature_rects():
        lx, ly = rect.low
        pockets.append(Pocket(_round(lx), _round(ly), _round(rect.size_mm[0]), _round(rect.size_mm[1]), depth))
    return pocketed_plate(plate.width_mm, plate.height_mm, plate.thickness_mm, pockets)


def plate_to_dict(plate: Plate) -> dict:
    """plate.json's content: the layout parameters and every feature's geometry (mm)."""
    return {
        "format": PLATE_FORMAT,
        "version": PLATE_VERSION,
        "id": plate.id,
        "id_number": plate.id_number,
        "id_bits": list(plate.id_bits),
        "units": "mm",
        "frame": "x right, y up, top face at z = thickness_mm; seen from above",
        "width_mm": plate.width_mm,
        "height_mm": plate.height_mm,
        "thickness_mm": plate.thickness_mm,
        "sizes_mm": list(plate.sizes_mm),
        "depths_mm": list(plate.depths_mm),
        "pitch_mm": plate.pitch_mm,
        "pockets": [
            {"index": p.index, "center_mm": list(p.center_mm), "size_mm": p.size_mm, "depth_mm": p.depth_mm}
            for p in plate.pockets
        ],
        "marks": {
            "kind": "square ring",
            "centers_mm": [list(c) for c in plate.mark_centers_mm],
            "corners": ["bottom-left", "bottom-right", "top-right", "top-left"],
            "outer_mm": MARK_OUTER_MM,
            "slot_mm": MARK_SLOT_MM,
            "depth_mm": plate.mark_depth_mm,
        },
        "orientation_mark": {
            "center_mm": list(plate.orientation.center_mm),
            "size_mm": list(plate.orientation.size_mm),
            "depth_mm": plate.mark_depth_mm,
        },
        "id_cells": [
            {"bit": i, "center_mm": list(c.center_mm), "size_mm": ID_CELL_MM, "carved": bool(b)}
            for i, (c, b) in enumerate(zip(plate.id_cells, plate.id_bits))
        ],
    }


def plate_from_dict(data: dict, source: str = "plate.json") -> Plate:
    """Rebuild a :class:`Plate` from plate.json content and check it is consistent.

    Raises
    ------
    InputError
        Not a shadowqr plate file, a newer version, or geometry that does not match its
        own layout parameters (an edited file).
    """
    if not isinstance(data, dict) or data.get("format") != PLATE_FORMAT:
        raise InputError(f"{source} is not a shadowqr plate file (format {PLATE_FORMAT!r}); "
                         "pass the plate.json written by `shadowqr plate`")
    version = data.get("version")
    if not isinstance(version, int) or version > PLATE_VERSION:
        raise InputError(f"{source}: plate file version {version!r} is not one this shadowqr reads "
                         f"(up to {PLATE_VERSION}); update shadowqr")
    try:
        plate = make_plate(data["sizes_mm"], data["depths_mm"], data["thickness_mm"])
    except KeyError as exc:
        raise InputError(f"{source}: field {exc.args[0]!r} is missing") from None
    if data.get("id") != plate.id or plate_to_dict(plate)["pockets"] != data.get("pockets"):
        raise InputError(f"{source}: its pockets or id do not match its layout parameters (edited?); "
                         "write the plate again with `shadowqr plate`")
    return plate


def read_plate(path: str | Path) -> Plate:
    """Read plate.json at ``path`` (see :func:`plate_from_dict`)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"plate file {path} does not exist; write one with `shadowqr plate --out DIR`") from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InputError(f"{path} is not a JSON plate file; pass the plate.json written by `shadowqr plate`") from None
    except OSError as exc:
        raise InputError(f"cannot read plate file {path}: {exc}") from None
    return plate_from_dict(data, str(path))


def recommended_px_per_mm(plate: Plate) -> int:
    """Pixels per mm on the plate at which a photo measures every pocket, the smallest too.

    The analysis (:mod:`calib.photo`) leaves out a pocket whose inner floor spans fewer
    than ``MIN_FLOOR_SIDE_PX`` photo pixels a side; this is one pixel per mm more than
    the smallest pocket needs, and at least :data:`PROTOCOL_PX_PER_MM`.
    """
    from calib.photo import MIN_FLOOR_SIDE_PX  # calib.photo imports this module

    need = MIN_FLOOR_SIDE_PX / (min(plate.sizes_mm) * FLOOR_INNER_FRACTION)
    return max(PROTOCOL_PX_PER_MM, math.ceil(need) + 1)


def protocol_html(plate: Plate) -> str:
    """A one-page lab protocol for printing and photographing ``plate`` (HTML text)."""
    from calib.photo import CLIP_FRACTION, MIN_PX_PER_MM  # calib.photo imports this module

    e = html.escape
    px = recommended_px_per_mm(plate)
    sizes = ", ".join(f"{s:g}" for s in plate.sizes_mm)
    depths = ", ".join(f"{d:g}" for d in plate.depths_mm)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>shadowqr plate {e(plate.id)}: lab protocol</title>
<style>body{{font-family:sans-serif;max-width:46em;margin:2em auto;line-height:1.4}}h2{{margin-top:1.2em}}</style>
</head><body>
<h1>Calibration plate {e(plate.id)}</h1>
<p>{plate.width_mm:g} x {plate.height_mm:g} x {plate.thickness_mm:g} mm. {len(plate.pockets)} square pockets:
sizes {sizes} mm (left to right), depths {depths} mm (bottom to top). Deep square rings mark the
four corners; the bar beside the bottom-left ring gives the orientation; the row of small pockets
along the bottom edge is the plate id {e(plate.id)}.</p>
<h2>1. Print</h2>
<ul>
<li>Print <code>plate.3mf</code> (or <code>plate.stl</code>) flat, top face up, in the material and colour to calibrate.</li>
<li>Layer height as for your parts (0.1-0.2 mm); note it, the nozzle and the printer: they go into the profile.</li>
<li>No ironing, no supports (the pockets need none), no top-surface texture; 100% of the top skin solid.</li>
<li>Do not sand, paint or clean the pockets out with tools; blow out loose strings.</li>
</ul>
<h2>2. Light</h2>
<ul>
<li>Diffuse light from all around: room light or an overcast window. No direct sun, no spot, no flash.</li>
<li>Keep the same light for all photos; note it (it goes into the profile).</li>
</ul>
<h2>3. Photograph</h2>
<ul>
<li>Camera square to the plate (looking straight down), the whole plate in the frame and filling most of it,
all four corner rings visible, on a darker background.</li>
<li>RAW (DNG, CR2, NEF, ARW...) where the camera has it; else JPEG or PNG straight from the camera.</li>
<li>Fixed exposure (nothing clipped on the plate: the flat top must not be pure white) and fixed white balance;
focus on the plate; no digital zoom.</li>
<li>At least {px} pixels per mm on the plate (the {plate.width_mm:g} mm width over {math.ceil(px * plate.width_mm)} pixels
or more): fewer and the {min(plate.sizes_mm):g} mm pockets are left out; under {MIN_PX_PER_MM:g} the photo is refused.</li>
</ul>
<h2>4. Calibrate</h2>
<pre>shadowqr calibrate PHOTO... --plate plate.json --out my-printer-material.toml --printer "..." --material "..."</pre>
<p>The analysis finds the four rings and the orientation bar, reads the plate id (it must be {e(plate.id)}),
rectifies the plate, measures each pocket floor (its inner half: the mean of its pixels, specks left out) and the flat margins
(the white reference, and the slow light gradient across the plate, which it corrects).</p>
<p>It rejects, with a message saying which: a photo where the plate or its marks cannot be found; a photo
of another plate (id mismatch); a clipped photo (over {100 * CLIP_FRACTION:g}% of the margin at full scale); a photo with too few
pixels per mm; too few measurable pockets; and it reports a fit that is poor instead of writing a
profile that pretends to be good.</p>
</body></html>
"""


def write_plate(plate: Plate, out_dir: str | Path) -> PlateFiles:
    """Write ``plate.stl``, ``plate.3mf``, ``plate.json`` and ``protocol.html`` into ``out_dir``.

    Every file is written atomically; the folder is created when missing.

    Raises
    ------
    InputError
        ``out_dir`` is a file, or cannot be created or written.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder for the plate files")
    try:
        out.mkdir(parents=True, exist_ok=True)
        mesh = plate_mesh(plate)
        files = PlateFiles(out / "plate.stl", out / "plate.3mf", out / "plate.json", out / "protocol.html")
        export_mesh(mesh, files.stl)
        export_mesh(mesh, files.three_mf)
        atomic_write_json(files.json, stamp(plate_to_dict(plate)))
        atomic_write_text(files.protocol, protocol_html(plate))
    except OSError as exc:
        raise InputError(f"cannot write the plate files into {out}: {exc.strerror or exc}; "
                         "give --out a folder you can write to") from None
    return files
