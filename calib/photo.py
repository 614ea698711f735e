"""Photographs of the reference plate: loading, finding the plate, measuring its pockets.

Loading (:func:`load_photo`) takes one of two paths, recorded in :attr:`Photo.source`:

- camera RAW (:data:`RAW_SUFFIXES`) through rawpy as linear data: gamma 1, no
  auto-brightening, the camera's fixed (as-shot) white balance, 16 bit, sRGB primaries
  (``"raw-linear"``);
- JPEG/PNG/TIFF with the sRGB transfer decoded by :func:`sim.color.srgb_decode`, the
  project's one sRGB definition (checked against colour-science's) (``"srgb-decoded"``),
  or taken as linear when asked (``transfer="linear"``, ``"linear"``: a 16-bit linear
  TIFF) or when the file holds floats.

Either way the image becomes linear luminance (Rec. 709 weights, :func:`sim.color.luminance`;
channels in R, G, B order) with a mask of saturated pixels.

Analysis (:func:`measure_plate`): the plate is the large bright region; its four corner
rings are the dark components with a hole of about the expected area; the orientation
bar is the darkest of the four places it could be; a homography from the plate frame
(mm) to the photo, fitted on the ring centres, rectifies the plate. The flat margins of
the rectified plate give the white reference and a smooth (quadratic) illumination field
that is divided out; each pocket floor's gray is the mean, outliers left out, of the
photo's own pixels (not resampled) whose centres map into its inner region
(:data:`calib.plate.FLOOR_INNER_FRACTION`); the carved id is read and compared with the
plate's. Photos that cannot be analysed raise :class:`~sim.errors.PhotoError` saying
why: plate not found, orientation not found, clipped, too few pixels per mm, another
plate.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from calib.plate import FLOOR_INNER_FRACTION, MARK_OUTER_MM, Plate
from sim.color import luminance, srgb_decode
from sim.errors import InputError, PhotoError
from sim.files import IMAGE_SUFFIXES, RAW_SUFFIXES  # RAW_SUFFIXES: read as camera RAW through rawpy
from sim.checks import validate_method
from sim.warp import apply_homography, homography_from_points, sample_bilinear

__all__ = [
    "RAW_SUFFIXES",
    "TRANSFERS",
    "PHOTO_SOURCES",
    "MARK_THRESHOLD",
    "MARK_AREA_RANGE",
    "LOCAL_WHITE_MM",
    "DETECT_MAX_SIDE",
    "MIN_PX_PER_MM",
    "MAX_RECT_PX_PER_MM",
    "CLIP_FRACTION",
    "MIN_FLOOR_SIDE_PX",
    "MIN_FLOOR_PIXELS",
    "MIN_POCKETS",
    "OUTLIER_SIGMAS",
    "MARGIN_CLEARANCE_MM",
    "WHITE_CELL_MM",
    "GRADIENT_DEGREE",
    "ORIENT_CONTRAST",
    "GRADIENT_WARNING",
    "ID_CLEAR",
    "Photo",
    "PlateLocation",
    "PlateMeasurement",
    "load_photo",
    "photo_from_array",
    "locate_plate",
    "measure_plate",
]

#: Transfer of an ordinary image: "auto" (integers sRGB, floats linear), "srgb", "linear".
TRANSFERS = ("auto", "srgb", "linear")
#: What :attr:`Photo.source` can be.
PHOTO_SOURCES = ("raw-linear", "srgb-decoded", "linear")
#: A pixel darker than this fraction of the plate's white is a mark candidate.
MARK_THRESHOLD = 0.8
#: Marks are looked for on a copy of the photo at most this many pixels on its long side.
DETECT_MAX_SIDE = 1600
#: Window of the local white against which marks are found (mm).
LOCAL_WHITE_MM = 12.0
#: A ring's filled area relative to the expected ``MARK_OUTER_MM**2`` (low, high).
MARK_AREA_RANGE = (0.35, 2.5)
#: Fewest pixels per mm on the plate that the analysis accepts.
MIN_PX_PER_MM = 4.0
#: Resolution of the rectified plate (at most; less when the photo has less), px per mm.
MAX_RECT_PX_PER_MM = 12.0
#: Largest share of the flat margin at full scale before the photo counts as clipped.
CLIP_FRACTION = 0.01
#: A pocket floor's inner region must span this many photo pixels a side, and hold at
#: least MIN_FLOOR_PIXELS of them; smaller floors are too noisy and too close to walls.
MIN_FLOOR_SIDE_PX = 3.0
MIN_FLOOR_PIXELS = 4
#: Fewest measured pockets for a usable photo.
MIN_POCKETS = 6
#: A floor pixel further than this many robust sigmas (1.4826 MAD) from the floor's median
#: is left out of its mean (a speck, a hot pixel). Not a trimmed mean: render noise in a
#: dark pocket is skewed, and trimming both tails would bias the floor darker.
OUTLIER_SIGMAS = 4.0
#: Margin pixels closer than this to a carved feature or the plate edge are not white reference (mm).
MARGIN_CLEARANCE_MM = 1.5
#: Cell size of the block medians the white field is fitted to (mm).
WHITE_CELL_MM = 4.0
#: Degree of the polynomial white field (illumination gradient) in x and y.
GRADIENT_DEGREE = 2
#: The orientation bar must be darker than the next darkest candidate by this share of white.
ORIENT_CONTRAST = 0.05
#: A light gradient across the plate ((max - min) / mean of the white field) over this warns.
GRADIENT_WARNING = 0.3
#: An id cell within this share of (white - bar) of the threshold is unreadable.
ID_CLEAR = 0.1


@dataclass(frozen=True, eq=False)
class Photo:
    """A photo as linear luminance.

    Attributes
    ----------
    luminance : (H, W) float64, linear, about [0, 1] (1 = full scale)
    saturated : (H, W) bool
        Pixels at full scale in any channel.
    source : str
        "raw-linear", "srgb-decoded" or "linear".
    path : str or None
    sha256 : str or None
        Of the file's bytes.
    info : dict
        Loader details (bit depth; RAW black/white levels and white balance).
    """

    luminance: np.ndarray
    saturated: np.ndarray
    source: str
    path: str | None = None
    sha256: str | None = None
    info: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class PlateLocation:
    """Where the plate lies in a photo.

    Attributes
    ----------
    homography : (3, 3) float
        Plate frame (x, y mm) to photo pixel coordinates (col, row; pixel centres at integers).
    corners_px : (4, 2) float
        Ring centres in the photo (col, row): bottom-left, bottom-right, top-right, top-left.
    px_per_mm : float
        Mean scale on the plate.
    orientation_contrast : float
        How much darker the orientation bar read than the next candidate (share of white).
    """

    homography: np.ndarray
    corners_px: np.ndarray
    px_per_mm: float
    orientation_contrast: float


@dataclass(frozen=True, eq=False)
class PlateMeasurement:
    """The measured plate: floor grays, white reference, how they were obtained.

    Attributes
    ----------
    floor_gray : (n,) float, linear
        Mean gray of each pocket's inner floor after the gradient correction, outliers
        left out (:data:`OUTLIER_SIGMAS`); nan where too few pixels.
    floor_spread : (n,) float
        Standard deviation of those pixels, outliers left out as for the mean (nan where
        unmeasured): spread / sqrt(pixels) is the standard error of the floor gray.
    floor_pixels : (n,) int
        Photo pixels (not resampled) whose centres fall in each floor's inner region.
    white : float
        Gray of the flat margin (the white reference) after correction.
    gradient : float
        (max - min) / mean of the fitted white field over the plate: the light gradient.
    clipped_fraction : float
        Share of the margin at full scale.
    id_read : int or None
        The carved id as read (None where a bit was unclear).
    location : PlateLocation
    rect_px_per_mm : float
    rectified : (h, w) float
        The corrected, rectified plate (row 0 at the plate's top edge).
    source, path, sha256 : as :class:`Photo`
    warnings : tuple of str
    """

    floor_gray: np.ndarray
    floor_spread: np.ndarray
    floor_pixels: np.ndarray
    white: float
    gradient: float
    clipped_fraction: float
    id_read: int | None
    location: PlateLocation
    rect_px_per_mm: float
    rectified: np.ndarray
    source: str
    path: str | None
    sha256: str | None
    warnings: tuple[str, ...] = ()


# ------------------------------------------------------------------------ loading


def _to_luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb if rgb.ndim == 2 else luminance(rgb)


def photo_from_array(image, *, transfer: str = "auto", path=None, sha256=None) -> Photo:
    """A :class:`Photo` from an image array.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) array, channels R, G, B
        uint8 or uint16 (full scale = dtype max) or float (full scale 1).
    transfer : {"auto", "srgb", "linear"}
        sRGB-encoded values (decoded here) or linear ones; "auto" (the default, as
        :func:`load_photo`) is sRGB for integer arrays and linear for floats.
    """
    validate_method(transfer, TRANSFERS, "transfer")
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3) or arr.size == 0:
        raise PhotoError(f"a photo must be (H, W) gray or (H, W, 3) RGB, got shape {arr.shape}")
    if np.issubdtype(arr.dtype, np.integer):
        full = float(np.iinfo(arr.dtype).max)
        values = arr.astype(np.float64) / full
        bits = int(np.iinfo(arr.dtype).bits)
    else:
        values = arr.astype(np.float64)
        bits = int(arr.dtype.itemsize * 8)
        if not np.all(np.isfinite(values)):
            raise PhotoError("the photo holds nan or inf values")
    saturated = values >= 1.0 - 0.5 / 65535.0 if bits > 8 else values >= 1.0
    if saturated.ndim == 3:
        saturated = saturated.any(axis=2)
    if transfer == "auto":
        transfer = "srgb" if np.issubdtype(arr.dtype, np.integer) else "linear"
    if transfer == "srgb":
        linear, source = srgb_decode(np.clip(values, 0.0, 1.0)), "srgb-decoded"
    else:
        linear, source = values, "linear"
    return Photo(_to_luminance(linear), saturated, source, None if path is None else str(path), sha256,
                 {"bits": bits})


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _load_raw(path: Path, digest: str) -> Photo:
    import rawpy

    try:
        with rawpy.imread(str(path)) as raw:
            rgb = raw.postprocess(
                gamma=(1, 1), no_auto_bright=True, output_bps=16, use_camera_wb=True,
                output_color=rawpy.ColorSpace.sRGB,
            )
            info = {
                "bits": 16,
                "black_level": [int(v) for v in raw.black_level_per_channel],
                "white_level": int(raw.white_level),
                "camera_whitebalance": [float(v) for v in raw.camera_whitebalance],
                "raw_clipped_fraction": float(np.mean(raw.raw_image_visible >= raw.white_level)),
            }
    except (rawpy.LibRawError, OSError) as exc:
        raise PhotoError(f"{path}: cannot read it as camera RAW ({exc}); export a TIFF or PNG instead") from None
    values = rgb.astype(np.float64) / 65535.0
    saturated = (rgb >= 65535).any(axis=2)
    return Photo(luminance(values), saturated, "raw-linear", str(path), digest, info)


def load_photo(path: str | Path, *, transfer: str = "auto") -> Photo:
    """Load a photo as linear luminance.

    Parameters
    ----------
    path : path
        Camera RAW (:data:`RAW_SUFFIXES`) or an ordinary image (:data:`sim.files.IMAGE_SUFFIXES`).
    transfer : {"auto", "srgb", "linear"}
        For JPEG/PNG/TIFF: "auto" decodes sRGB for 8- and 16-bit files and takes float
        files as linear; "linear" takes the values as they are (a linear 16-bit TIFF).
        Ignored for RAW, which is always read linear.

    Returns
    -------
    Photo
        ``source`` says which path was taken.

    Raises
    ------
    PhotoError
        Missing or unreadable file, unknown suffix.
    """
    validate_method(transfer, TRANSFERS, "transfer")
    path = Path(path)
    if not path.is_file():
        raise PhotoError(f"photo {path} does not exist")
    suffix = path.suffix.lower()
    digest = _sha256(path)
    if suffix in RAW_SUFFIXES:
        return _load_raw(path, digest)
    if suffix not in IMAGE_SUFFIXES:
        raise PhotoError(f"{path.name}: unknown photo type {suffix!r}; use RAW "
                         f"({', '.join(sorted(RAW_SUFFIXES))}) or {', '.join(sorted(IMAGE_SUFFIXES))}")
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise PhotoError(f"{path}: cannot decode the image; is it a valid {suffix} file?")
    if image.ndim == 3:
        image = image[:, :, :3][:, :, ::-1]  # OpenCV's BGR(A) to RGB
        if image.shape[2] == 1:
            image = image[:, :, 0]
    return photo_from_array(np.ascontiguousarray(image), transfer=transfer, path=path, sha256=digest)


# ------------------------------------------------------------------------ finding


def _plate_corners_mm(plate: Plate) -> np.ndarray:
    return np.asarray(plate.mark_centers_mm, dtype=np.float64)


def _rect_points(center, size, n: int = 5) -> np.ndarray:
    t = (np.arange(n) + 0.5) / n - 0.5
    ux, uy = np.meshgrid(t * size[0] * FLOOR_INNER_FRACTION, t * size[1] * FLOOR_INNER_FRACTION)
    return np.column_stack([center[0] + ux.ravel(), center[1] + uy.ravel()])


def locate_plate(photo: Photo, plate: Plate) -> PlateLocation:
    """Find ``plate`` in ``photo``: its corner rings, orientation and homography.

    Raises
    ------
    PhotoError
        No bright plate region, not four corner rings, no clear orientation bar, or too
        few pixels per mm; each message says what to change.
    """
    full = photo.luminance
    if full.ndim != 2 or min(full.shape) < 16:
        raise PhotoError(f"the photo is too small to analyse ({full.shape[1]} x {full.shape[0]} px)")
    lum, to_full = _detection_copy(full)
    region, scale = _bright_region(lum, plate)
    smooth, rings = _corner_rings(lum, region, scale)
    white = float(np.percentile(smooth[region], 90.0))
    h, cand, contrast = _oriented(plate, smooth, rings, white)
    h = to_full @ h
    cand = apply_homography(to_full, cand)
    corners_mm = _plate_corners_mm(plate)
    px_per_mm = float(np.mean([
        np.linalg.norm(cand[i] - cand[(i + 1) % 4]) / np.linalg.norm(corners_mm[i] - corners_mm[(i + 1) % 4])
        for i in range(4)
    ]))
    if px_per_mm < MIN_PX_PER_MM:
        raise PhotoError(
            f"the plate is too small in the photo: {px_per_mm:.1f} px per mm, at least {MIN_PX_PER_MM:g} "
            "needed; move closer or use a higher resolution"
        )
    return PlateLocation(h, cand, px_per_mm, float(contrast))


def _detection_copy(full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A reduced copy of a large photo to find the marks on (at most :data:`DETECT_MAX_SIDE`
    px a side), and the (3, 3) homography from its pixels back to the photo's."""
    import cv2

    factor = max(1.0, max(full.shape) / DETECT_MAX_SIDE)
    if factor > 1.0:
        size = (max(16, round(full.shape[1] / factor)), max(16, round(full.shape[0] / factor)))
        lum = cv2.resize(full.astype(np.float32), size, interpolation=cv2.INTER_AREA).astype(np.float64)
    else:
        lum = full
    fx, fy = full.shape[1] / lum.shape[1], full.shape[0] / lum.shape[0]
    return lum, np.array([[fx, 0.0, (fx - 1) / 2], [0.0, fy, (fy - 1) / 2], [0.0, 0.0, 1.0]])


def _bright_region(lum: np.ndarray, plate: Plate) -> tuple[np.ndarray, float]:
    """The plate as the largest bright region, holes filled, and its rough scale (px per mm)."""
    from scipy import ndimage

    top = float(np.percentile(lum, 99.0))
    if not top > 0:
        raise PhotoError("the photo is black; check the exposure")
    bright = ndimage.gaussian_filter(lum, 1.0) > 0.5 * top
    labels, n = ndimage.label(bright)
    if n == 0:
        raise PhotoError("plate not found: no bright region; photograph the plate on a darker background")
    sizes = ndimage.sum_labels(bright, labels, index=np.arange(1, n + 1))
    region = ndimage.binary_fill_holes(labels == (1 + int(np.argmax(sizes))))
    area_px = float(region.sum())
    if area_px < 0.01 * lum.size:
        raise PhotoError("plate not found: the largest bright region covers under 1% of the photo; "
                         "fill most of the frame with the plate, on a darker background")
    return region, math.sqrt(area_px / (plate.width_mm * plate.height_mm))


def _corner_rings(lum: np.ndarray, region: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The photo smoothed at the plate's scale, and the centres (4, 2) px of the four largest
    ring-shaped dark marks inside the plate, in clockwise order as the image shows them."""
    from scipy import ndimage

    smooth = ndimage.gaussian_filter(lum, max(0.5, 0.25 * scale))
    # the local white (light falls off across a plate): a max over more than a ring, smoothed
    reach = max(3, int(round(LOCAL_WHITE_MM * scale)))
    local = ndimage.maximum_filter(np.where(region, smooth, 0.0), size=reach)
    local = ndimage.gaussian_filter(local, reach / 4)
    dark = region & (smooth < MARK_THRESHOLD * local)
    dark &= ~ndimage.binary_dilation(~region, iterations=2)  # not the plate's outline
    labels, n = ndimage.label(dark)
    expected = (MARK_OUTER_MM * scale) ** 2
    rings = []
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        comp = labels[sl] == i
        filled = ndimage.binary_fill_holes(comp)
        filled_area, area = float(filled.sum()), float(comp.sum())
        if filled_area > 1.3 * area and MARK_AREA_RANGE[0] <= filled_area / expected <= MARK_AREA_RANGE[1]:
            cy, cx = ndimage.center_of_mass(filled)
            rings.append((filled_area, cx + sl[1].start, cy + sl[0].start))
    if len(rings) < 4:
        raise PhotoError(
            f"plate not found: {len(rings)} of the 4 corner rings were found; photograph the whole plate "
            "square on, all four corners in the frame, in even diffuse light (see protocol.html)"
        )
    rings = sorted(rings, reverse=True)[:4]
    pts = np.array([[x, y] for _, x, y in rings])
    centre = pts.mean(axis=0)
    # image rows point down: bottom-left, bottom-right, top-right, top-left is clockwise there
    order = np.argsort(-np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    return smooth, pts[order]


def _oriented(plate: Plate, smooth: np.ndarray, rings: np.ndarray, white: float):
    """Which ring is the plate's bottom-left corner: the rotation whose orientation bar reads
    darkest. Returns (homography plate mm -> px, ring centres in the plate's corner order,
    contrast of the bar against the next rotation's, relative to ``white``)."""
    corners_mm = _plate_corners_mm(plate)
    bar = _rect_points(plate.orientation.center_mm, plate.orientation.size_mm)
    scores = []
    for shift in range(4):
        cand = np.roll(rings, -shift, axis=0)
        h = homography_from_points(corners_mm, cand)
        # ring centres are pixel-index coordinates (centres at integers): + 0.5 to pixel edges
        scores.append((float(np.mean(sample_bilinear(smooth, apply_homography(h, bar) + 0.5))), shift, h, cand))
    scores.sort(key=lambda s: s[0])
    contrast = (scores[1][0] - scores[0][0]) / white
    if contrast < ORIENT_CONTRAST:
        raise PhotoError(
            "orientation not found: the bar beside the bottom-left ring does not stand out "
            f"(contrast {contrast:.3f} < {ORIENT_CONTRAST}); is it the plate of this plate.json, "
            "seen from its top, not mirrored?"
        )
    _, _, h, cand = scores[0]
    return h, cand, contrast


# ------------------------------------------------------------------------ measuring


def _robust_mean(values: np.ndarray) -> tuple[float, float]:
    """Mean and standard deviation of ``values`` without those beyond OUTLIER_SIGMAS
    robust sigmas of the median (the spread of the same pixels the mean is of)."""
    med = np.median(values)
    mad = 1.4826 * np.median(np.abs(values - med))
    keep = np.abs(values - med) <= OUTLIER_SIGMAS * mad if mad > 0 else np.ones(len(values), dtype=bool)
    return float(np.mean(values[keep])), float(np.std(values[keep]))


def _margin_mask(plate: Plate, s: float, shape) -> np.ndarray:
    """Rectified pixels of flat margin: clear of features, the pocket grid and the edge."""
    rows, cols = shape
    x = (np.arange(cols) + 0.5) / s
    y = plate.height_mm - (np.arange(rows) + 0.5) / s
    c = MARGIN_CLEARANCE_MM
    ok = np.ones(shape, dtype=bool)
    ok &= ((x >= c) & (x <= plate.width_mm - c))[None, :]
    ok &= ((y >= c) & (y <= plate.height_mm - c))[:, None]
    gx, gy = plate.grid_origin_mm
    gw, gh = plate.pitch_mm * len(plate.sizes_mm), plate.pitch_mm * len(plate.depths_mm)
    boxes = [((gx + gw / 2, gy + gh / 2), (gw, gh))]
    boxes += [(r.center_mm, r.size_mm) for r, _ in plate.feature_rects()]
    boxes += [(cell.center_mm, cell.size_mm) for cell in plate.id_cells]  # uncarved cells too
    for (cx, cy), (w, h) in boxes:
        inx = np.abs(x - cx) <= w / 2 + c
        iny = np.abs(y - cy) <= h / 2 + c
        ok &= ~(iny[:, None] & inx[None, :])
    return ok


def _poly_terms(u: np.ndarray, v: np.ndarray, degree: int) -> np.ndarray:
    return np.column_stack([u**i * v**j for i in range(degree + 1) for j in range(degree + 1 - i)])


def _white_field(rect: np.ndarray, margin: np.ndarray, s: float, degree: int):
    """A smooth white field fitted to block medians of the margin: on the rectified grid,
    and as a function of normalised plate coordinates."""
    cell = max(2, int(round(WHITE_CELL_MM * s)))
    rows, cols = rect.shape
    us, vs, meds = [], [], []
    for r0 in range(0, rows - cell + 1, cell):
        for c0 in range(0, cols - cell + 1, cell):
            m = margin[r0:r0 + cell, c0:c0 + cell]
            if m.mean() >= 0.5:
                meds.append(np.median(rect[r0:r0 + cell, c0:c0 + cell][m]))
                us.append((c0 + cell / 2) / cols - 0.5)
                vs.append((r0 + cell / 2) / rows - 0.5)
    us, vs, meds = map(np.asarray, (us, vs, meds))
    terms = (degree + 1) * (degree + 2) // 2
    while degree > 0 and len(meds) < 3 * terms:
        degree -= 1
        terms = (degree + 1) * (degree + 2) // 2
    if len(meds) == 0:
        raise PhotoError("no flat margin visible on the plate; photograph the whole plate")
    keep = np.ones(len(meds), dtype=bool)
    for _ in range(2):  # fit, drop outlying blocks (a speck, a reflection), refit
        a = _poly_terms(us[keep], vs[keep], degree)
        coef, *_ = np.linalg.lstsq(a, meds[keep], rcond=None)
        res = meds - _poly_terms(us, vs, degree) @ coef
        mad = np.median(np.abs(res[keep])) + 1e-12
        keep = np.abs(res) <= 4.0 * 1.4826 * mad
    uu, vv = np.meshgrid((np.arange(cols) + 0.5) / cols - 0.5, (np.arange(rows) + 0.5) / rows - 0.5)
    field_ = (_poly_terms(uu.ravel(), vv.ravel(), degree) @ coef).reshape(rows, cols)

    def at(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The field at normalised plate coordinates (u right, v down, both in [-0.5, 0.5])."""
        return _poly_terms(u, v, degree) @ coef

    return field_, at


def measure_plate(
    photo: Photo,
    plate: Plate,
    *,
    location: PlateLocation | None = None,
    white_reference: float | None = None,
    check_id: bool = True,
) -> PlateMeasurement:
    """Measure every pocket floor of ``plate`` in ``photo``.

    Parameters
    ----------
    photo : Photo
    plate : Plate
        The plate.json of the photographed plate.
    location : PlateLocation, optional
        Where the plate is (default: :func:`locate_plate`).
    white_reference : float, optional
        Scale the grays so that the margin reads this (e.g. a known reflectance); by
        default they keep the photo's level.
    check_id : bool
        Refuse a photo whose carved id, read clearly, is not ``plate``'s.

    Returns
    -------
    PlateMeasurement

    Raises
    ------
    PhotoError
        Plate not found, clipped margin, too small, another plate's id.
    InputError
        ``white_reference`` outside (0, 1].
    """
    if white_reference is not None and not (0 < white_reference <= 1):
        raise InputError(f"white_reference must lie in (0, 1] (a reflectance), got {white_reference!r}")
    loc = locate_plate(photo, plate) if location is None else location
    s = float(min(MAX_RECT_PX_PER_MM, loc.px_per_mm))
    rect, sat = _rectified(photo, plate, loc, s)
    margin = _margin_mask(plate, s, rect.shape)
    clipped = float(sat[margin].mean()) if margin.any() else 0.0
    if clipped > CLIP_FRACTION:
        raise PhotoError(
            f"the photo is clipped: {100 * clipped:.1f}% of the plate's flat margin is at full scale "
            f"(at most {100 * CLIP_FRACTION:g}%); lower the exposure and photograph again"
        )
    field_, field_at = _white_field(rect, margin, s, GRADIENT_DEGREE)
    inside = field_[margin]
    if not np.all(inside > 0):
        raise PhotoError("the plate's margin reads black; check the exposure and the light")
    level = float(np.mean(inside))
    corrected = rect * level / np.maximum(field_, 1e-9)
    gradient = float((inside.max() - inside.min()) / level)
    raw_white = white = float(np.median(corrected[margin]))
    if white_reference is not None:
        corrected *= white_reference / white
        white = float(white_reference)
    scale = 1.0 if white_reference is None else white_reference / raw_white
    region = partial(_feature_values, photo.luminance, plate, loc, field_at, level, scale)

    gray, spread, count = _floor_grays(plate, region, loc.px_per_mm)
    warnings = []
    if np.isnan(gray).any():
        small = sorted({p.size_mm for p in plate.pockets if np.isnan(gray[p.index])})
        warnings.append(f"{int(np.isnan(gray).sum())} pockets (sizes {', '.join(f'{v:g}' for v in small)} mm) "
                        f"have floors under {MIN_FLOOR_SIDE_PX:g} px a side at {loc.px_per_mm:.1f} px per mm "
                        "and are left out")
    id_read = _read_id(plate, region, white)
    if id_read is None:
        warnings.append("the carved plate id could not be read clearly; not checked")
    elif check_id and id_read != plate.id_number:
        raise PhotoError(
            f"the photo shows plate SQP-{id_read:04d}, but the plate file describes {plate.id}; "
            "pass the plate.json of the photographed plate"
        )
    if gradient > GRADIENT_WARNING:
        warnings.append(f"strong light gradient across the plate ({100 * gradient:.0f}%); use more even light")
    return PlateMeasurement(
        floor_gray=gray, floor_spread=spread, floor_pixels=count, white=white, gradient=gradient,
        clipped_fraction=clipped, id_read=id_read, location=loc, rect_px_per_mm=s, rectified=corrected,
        source=photo.source, path=photo.path, sha256=photo.sha256, warnings=tuple(warnings),
    )


def _rectified(photo: Photo, plate: Plate, loc: PlateLocation, s: float) -> tuple[np.ndarray, np.ndarray]:
    """The plate frame at ``s`` px per mm (row 0 at its top edge): (luminance, saturated mask);
    PhotoError where part of the plate lies outside the photo."""
    import cv2
    from scipy import ndimage

    cols, rows = int(round(plate.width_mm * s)), int(round(plate.height_mm * s))
    # rectified pixel (col u, row v) centre -> plate (x, y) mm -> photo pixel
    to_plate = np.array([[1 / s, 0, 0.5 / s], [0, -1 / s, plate.height_mm - 0.5 / s], [0, 0, 1]])
    m = loc.homography @ to_plate
    lum = photo.luminance
    if loc.px_per_mm > 1.5 * s:  # downsampling: low-pass first so the warp does not alias
        lum = ndimage.gaussian_filter(lum, 0.5 * loc.px_per_mm / s)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    rect = cv2.warpPerspective(lum.astype(np.float32), m, (cols, rows), flags=flags,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan).astype(np.float64)
    sat = cv2.warpPerspective(photo.saturated.astype(np.uint8), m, (cols, rows),
                              flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
    if np.isnan(rect).mean() > 0.01:
        raise PhotoError("part of the plate lies outside the photo; keep the whole plate in the frame")
    return np.nan_to_num(rect, nan=0.0), sat


def _feature_values(photo_lum: np.ndarray, plate: Plate, loc: PlateLocation, field_at, level: float,
                    scale: float, center, size) -> np.ndarray:
    """Corrected gray of the photo's own pixels (not resampled) over a feature's inner part:
    a rectangle of ``size`` (mm) at ``center`` (mm), shrunk by :data:`FLOOR_INNER_FRACTION`."""
    half = np.array(size) * FLOOR_INNER_FRACTION / 2
    corners = np.array([[center[0] + sx * half[0], center[1] + sy * half[1]] for sx in (-1, 1) for sy in (-1, 1)])
    px = apply_homography(loc.homography, corners)
    c0, r0 = np.maximum(np.floor(px.min(axis=0)).astype(int), 0)
    c1, r1 = np.minimum(np.ceil(px.max(axis=0)).astype(int), [photo_lum.shape[1] - 1, photo_lum.shape[0] - 1])
    if c1 < c0 or r1 < r0:
        return np.zeros(0)
    cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
    xy = apply_homography(np.linalg.inv(loc.homography), np.column_stack([cc.ravel(), rr.ravel()]).astype(np.float64))
    within = (np.abs(xy[:, 0] - center[0]) <= half[0]) & (np.abs(xy[:, 1] - center[1]) <= half[1])
    xy = xy[within]
    u = xy[:, 0] / plate.width_mm - 0.5
    v = (plate.height_mm - xy[:, 1]) / plate.height_mm - 0.5
    values = photo_lum[rr.ravel()[within], cc.ravel()[within]]
    return values * level / np.maximum(field_at(u, v), 1e-9) * scale


def _floor_grays(plate: Plate, region, px_per_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gray, spread, pixels) of every pocket floor, nan where it is too small in the photo;
    PhotoError when fewer than :data:`MIN_POCKETS` floors can be measured."""
    n = len(plate.pockets)
    gray, spread, count = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, dtype=int)
    for p in plate.pockets:
        vals = region(p.center_mm, (p.size_mm, p.size_mm))
        count[p.index] = len(vals)
        side_px = p.size_mm * FLOOR_INNER_FRACTION * px_per_mm
        if len(vals) >= MIN_FLOOR_PIXELS and side_px >= MIN_FLOOR_SIDE_PX:
            gray[p.index], spread[p.index] = _robust_mean(vals)
    if np.isfinite(gray).sum() < MIN_POCKETS:
        raise PhotoError(
            f"the plate is too small in the photo: only {int(np.isfinite(gray).sum())} pockets have a floor "
            f"of {MIN_FLOOR_SIDE_PX:g} x {MIN_FLOOR_SIDE_PX:g} pixels or more (at least {MIN_POCKETS} needed); "
            "move closer"
        )
    return gray, spread, count


def _read_id(plate: Plate, region, white: float) -> int | None:
    """The plate id carved in the photographed plate, or None where a cell does not read clearly
    (thresholded halfway between the white margin and the orientation bar)."""
    bar = float(np.median(region(plate.orientation.center_mm, plate.orientation.size_mm)))
    threshold = 0.5 * (white + bar)
    bits = [float(np.median(region(c.center_mm, c.size_mm))) for c in plate.id_cells]
    clear = all(abs(b - threshold) >= ID_CLEAR * (white - bar) for b in bits)
    return sum(1 << i for i, b in enumerate(bits) if b < threshold) if clear else None
