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

:func:`write_plate` writes ``plate.stl``, ``plate.3mf`` and ``plate.json`` (the exact
geometry the analysis reads back with :func:`read_plate`); the technician's sheet
(``protocol.html`` and ``plate.png``) is :mod:`calib.sheet`'s. A pocket narrower than
:data:`MIN_POCKET_NOZZLES` nozzle widths does not print as a pocket
(:func:`narrow_sizes`); sizes, depths and the plate's side are bounded
(:data:`MAX_POCKET_MM`, :data:`MAX_DEPTH_MM`, :data:`MAX_PLATE_MM`).

Examples
--------
>>> plate = make_plate(sizes=(1.0, 2.0), depths=(0.5, 1.0))
>>> len(plate.pockets), plate.pockets[1].size_mm, plate.pockets[2].depth_mm
(4, 2.0, 1.0)
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from carve.export import export_mesh
from carve.pockets import Pocket, pocketed_plate
from sim.errors import InputError
from sim.files import atomic_write_json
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
    "MAX_POCKET_MM",
    "MAX_DEPTH_MM",
    "MAX_PLATE_MM",
    "MAX_THICKNESS_MM",
    "DEFAULT_NOZZLE_MM",
    "MIN_POCKET_NOZZLES",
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
    "narrow_sizes",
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
#: Largest pocket size (mm): well past the largest module carving uses (3 mm).
MAX_POCKET_MM = 10.0
#: Deepest pocket (mm): past the deepest a carve asks for; deeper floors see almost no sky.
MAX_DEPTH_MM = 10.0
#: Longest plate side (mm): the plate must fit a common print bed (and one photo).
MAX_PLATE_MM = 200.0
#: Thickest plate (mm).
MAX_THICKNESS_MM = 30.0
#: The nozzle a plate is laid out for unless told (mm): the common one, and the paper's.
DEFAULT_NOZZLE_MM = 0.4
#: A pocket narrower than this many nozzle widths does not print as a pocket: the slicer
#: lays a perimeter along each of its walls, and with a 0.4 mm nozzle the paper's 0.6 mm
#: modules failed while its 0.9 mm ones still read (noisily).
MIN_POCKET_NOZZLES = 2.0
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


def _round(v: float) -> float:
    return float(round(v / _GRID_MM) * _GRID_MM)


def _as_lengths(values, name: str, most: float) -> tuple[float, ...]:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a list of numbers (mm)") from None
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError(f"{name} must be a non-empty list of finite numbers > 0 mm, got {values!r}")
    if np.any(arr > most):
        raise InputError(f"{name} must be at most {most:g} mm each, got {float(arr.max()):g}; "
                         f"the defaults are {', '.join(f'{v:g}' for v in (DEFAULT_SIZES if name == 'sizes' else DEFAULT_DEPTHS))}")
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
        Empty, repeated, non-positive values; sizes over :data:`MAX_POCKET_MM`, depths
        over :data:`MAX_DEPTH_MM`, a thickness that leaves no floor or is over
        :data:`MAX_THICKNESS_MM`, a plate side over :data:`MAX_PLATE_MM`.
    """
    sizes = _as_lengths(sizes, "sizes", MAX_POCKET_MM)
    depths = _as_lengths(depths, "depths", MAX_DEPTH_MM)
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
    if thickness > MAX_THICKNESS_MM:
        raise InputError(f"thickness {thickness:g} mm is over {MAX_THICKNESS_MM:g} mm; leave it out "
                         "(the default is the deepest pocket + 1.5 mm)")
    pitch = max(sizes) + WALL_MM
    grid_w, grid_h = pitch * len(sizes), pitch * len(depths)
    width = max(MIN_PLATE_MM, grid_w + 2 * MARGIN_MM)
    height = max(MIN_PLATE_MM, grid_h + 2 * MARGIN_MM)
    if max(width, height) > MAX_PLATE_MM:
        raise InputError(f"{len(sizes)} sizes up to {max(sizes):g} mm and {len(depths)} depths make a "
                         f"{width:g} x {height:g} mm plate, over {MAX_PLATE_MM:g} mm a side; "
                         "give fewer or smaller sizes or fewer depths")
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


def narrow_sizes(sizes, nozzle_mm: float) -> tuple[float, ...]:
    """The pocket sizes (mm) too narrow to print with a ``nozzle_mm`` nozzle.

    A size is too narrow under :data:`MIN_POCKET_NOZZLES` nozzle widths.

    Examples
    --------
    >>> narrow_sizes(DEFAULT_SIZES, 0.4)
    (0.6,)
    """
    if not (isinstance(nozzle_mm, (int, float)) and math.isfinite(nozzle_mm) and nozzle_mm > 0):
        raise InputError(f"the nozzle must be a diameter in mm > 0, got {nozzle_mm!r}")
    return tuple(float(s) for s in sizes if s < MIN_POCKET_NOZZLES * nozzle_mm)


def write_plate(plate: Plate, out_dir: str | Path) -> PlateFiles:
    """Write ``plate.stl``, ``plate.3mf`` and ``plate.json`` into ``out_dir``.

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
        files = PlateFiles(out / "plate.stl", out / "plate.3mf", out / "plate.json")
        export_mesh(mesh, files.stl)
        export_mesh(mesh, files.three_mf)
        atomic_write_json(files.json, stamp(plate_to_dict(plate)))
    except OSError as exc:
        raise InputError(f"cannot write the plate files into {out}: {exc.strerror or exc}; "
                         "give --out a folder you can write to") from None
    return files
