"""Material profiles: one TOML file per printer + material, read with validation.

A profile says how gray follows from geometry for one printer and material, as
:class:`sim.material.Material` does, plus where that knowledge came from: the printer,
the lighting, the photos (their hashes), the plate, the fit quality and the range of
pocket sizes and depths it is valid for. :func:`read_profile` checks every field and
names the one that is wrong; a file of a newer ``schema_version`` than
:data:`SCHEMA_VERSION` is refused.

The file (schema 1; ``[printer]``, ``[covariance]``, ``[fit]``, ``[validity]``,
``[[photos]]`` and ``[plate]`` are optional)::

    schema_version = 1
    name = "my-printer-white-pla"
    description = "..."
    created = "2026-12-13T12:00:00Z"
    provenance = "..."

    [printer]            # name, nozzle_mm, layer_height_mm
    [material]           # name, colour, albedo (0, 1], bounces (int >= 0 or "converged")
    [response]           # method (sim.material.RESPONSE_METHODS), description
    [response.params]    # the method's parameters (sim.material.response_curve)
    [response.covariance]  # names = [...], matrix = [[...]]
    [lighting]           # description
    [[photos]]           # file, sha256, transfer
    [plate]              # id
    [fit]                # method, criterion, rms, heldout_rms, n_points, n_heldout, aic, bic, message
    [validity]           # sizes_mm = [lo, hi], depths_mm = [lo, hi], irradiance = [lo, hi]

Built-in profiles (:data:`BUILTIN_PROFILES`): ``pla-white-measured`` and
``lambertian-0.87``, the two materials of :data:`sim.material.MATERIALS` (defined there
once, their numbers and description), each with what a profile adds here (provenance,
printer, lighting, validity). They are made from those definitions, not stored as files;
``shadowqr profile show NAME --json`` prints one (:func:`builtin_profile`).

Examples
--------
>>> m = resolve_profile("lambertian-0.87")
>>> m.name, m.albedo, m.bounces, float(m.gray(0.5))
('lambertian-0.87', 0.87, None, 0.435)
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: tomli is the same parser
    import tomli as tomllib

import numpy as np

from sim.files import atomic_write_text, check_not_input, read_user_text
from sim.errors import InputError, ProfileError
from sim.material import MATERIALS, RESPONSE_METHODS, Material, ResponseCurve, response_curve

__all__ = [
    "SCHEMA_VERSION",
    "BUILTIN_PROFILES",
    "CONVERGED",
    "MAX_WHITE_GRAY",
    "MAX_PRINTER_MM",
    "Printer",
    "PhotoRecord",
    "FitQuality",
    "Validity",
    "Covariance",
    "Profile",
    "profile_from_dict",
    "profile_to_dict",
    "parse_profile",
    "format_profile",
    "read_profile",
    "write_profile",
    "builtin_profile",
    "load_profile",
    "resolve_profile",
    "calibration_profile",
]

#: Schema of the profile files this version writes and the newest it reads.
SCHEMA_VERSION = 1
#: Built-in profiles, by name (:func:`builtin_profile`): the materials of
#: :data:`sim.material.MATERIALS`.
BUILTIN_PROFILES: tuple[str, ...] = tuple(MATERIALS)
#: How a profile file writes ``bounces=None`` (TOML has no null).
CONVERGED = "converged"
#: Largest linear gray a response curve may give an open surface (E = 1): gray is reflected
#: light relative to a perfect white.
MAX_WHITE_GRAY = 1.0
#: Largest nozzle and layer height (mm) a printer field may hold (pellet extruders reach 8).
MAX_PRINTER_MM = 10.0

_TOP_KEYS = {
    "schema_version", "name", "description", "created", "provenance", "printer", "material",
    "response", "lighting", "photos", "plate", "fit", "validity",
}


@dataclass(frozen=True)
class Printer:
    """The printer a profile was measured on (all optional).

    Attributes
    ----------
    name : str
    nozzle_mm : float > 0 or None
    layer_height_mm : float > 0 or None
    """

    name: str = ""
    nozzle_mm: float | None = None
    layer_height_mm: float | None = None


@dataclass(frozen=True)
class PhotoRecord:
    """One photo a calibration used: its file name, SHA-256 and decoding path."""

    file: str
    sha256: str
    transfer: str = ""


@dataclass(frozen=True)
class FitQuality:
    """How well the response curve fitted its plate photos (linear gray units)."""

    method: str
    criterion: str
    rms: float
    heldout_rms: float | None
    n_points: int
    n_heldout: int
    aic: float | None = None
    bic: float | None = None
    message: str = ""


@dataclass(frozen=True)
class Validity:
    """The range a profile was measured over: pocket sizes, depths (mm), irradiance."""

    sizes_mm: tuple[float, float] | None = None
    depths_mm: tuple[float, float] | None = None
    irradiance: tuple[float, float] | None = None


@dataclass(frozen=True)
class Covariance:
    """Covariance of the response parameters ``names`` (matrix (k, k), their units squared)."""

    names: tuple[str, ...]
    matrix: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class Profile:
    """A printer + material profile.

    Attributes
    ----------
    name : str
        The profile's (and its material's) name.
    material_name, colour : str
        What was printed (e.g. "PLA", "white").
    albedo : float in (0, 1]
    bounces : int >= 0 or None
        Irradiance model of the curve (None = converged).
    curve : ResponseCurve
        gray = f(E), linear gray.
    description, provenance, lighting, created : str
    printer : Printer
    covariance : Covariance or None
    photos : tuple of PhotoRecord
    plate_id : str or None
    fit : FitQuality or None
    validity : Validity
    schema_version : int
    """

    name: str
    albedo: float
    bounces: int | None
    curve: ResponseCurve
    material_name: str = ""
    colour: str = ""
    description: str = ""
    provenance: str = ""
    lighting: str = ""
    created: str = ""
    printer: Printer = field(default_factory=Printer)
    covariance: Covariance | None = None
    photos: tuple[PhotoRecord, ...] = ()
    plate_id: str | None = None
    fit: FitQuality | None = None
    validity: Validity = field(default_factory=Validity)
    schema_version: int = SCHEMA_VERSION

    @property
    def material(self) -> Material:
        """The :class:`sim.material.Material` this profile defines."""
        return Material(
            name=self.name, albedo=self.albedo, bounces=self.bounces, curve=self.curve,
            description=self.description,
        )


#: What a built-in profile says beside its material (:data:`sim.material.MATERIALS` holds the
#: name, albedo, bounces, curve and description): where it comes from, what was printed.
_BUILTIN_NOTES: Mapping[str, Mapping[str, Any]] = {
    "pla-white-measured": dict(
        material_name='PLA',
        colour='white',
        created='2026-12-13T00:00:00Z',
        provenance=(
            "Not measured by shadowqr. The curve g = 195.6 * AO**0.09219 (8-bit photo gray) comes from the "
            "published code of 'Fabricating QR codes on 3D objects using self-shadows', fitted by its authors on a "
            "photographed plate of square holes in white PLA. It is taken here as sRGB-encoded camera gray, so "
            "linear gray = srgb_decode(195.6 * E**0.09219 / 255) with E the ambient occlusion. Very flat: a 0.2 "
            "drop below white needs AO near 0.04 (translucent PLA, light bounced in pockets). The realistic "
            "default for white PLA until you calibrate; a calibration of your own printer and material beats it."
        ),
        lighting="indoor room light as in the paper's photographs (not specified further there)",
        printer=Printer(name="unknown (the paper's authors' FDM printer)", nozzle_mm=0.4),
        validity=Validity(irradiance=(0.0, 1.0)),
    ),
    "lambertian-0.87": dict(
        material_name='ideal matte',
        colour='white',
        created='2026-12-13T00:00:00Z',
        provenance=(
            "Analytic, not measured: an opaque Lambertian surface of albedo 0.87 (the paper's white PLA albedo) "
            "under a uniform sky, with light bounced inside pockets until converged. It is what the path engine "
            "renders, and calibrating on path renders of the reference plate recovers it "
            "(tests/test_calib_roundtrip.py). Pick it for opaque matte materials and for simulation studies; real "
            "white PLA is translucent and reads flatter (pla-white-measured), and a calibration of your own beats "
            "both."
        ),
        lighting='uniform white sky (ambient only), no direct light',
        validity=Validity(irradiance=(0.0, 1.0)),
    ),
}


# ---------------------------------------------------------------------------- reading


class _Fields:
    """Typed access to one table of a profile, naming ``source`` and the dotted field."""

    def __init__(self, table: Any, where: str, source: str, allowed: set[str]):
        if not isinstance(table, dict):
            raise ProfileError(f"{source}: [{where}] must be a table, got {type(table).__name__}")
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise ProfileError(
                f"{source}: unknown field(s) {', '.join(self._name(where, k) for k in unknown)}; "
                f"allowed: {', '.join(sorted(allowed))}"
            )
        self.table, self.where, self.source = table, where, source

    @staticmethod
    def _name(where: str, key: str) -> str:
        return f"{where}.{key}" if where else key

    def fail(self, key: str, what: str) -> ProfileError:
        got = self.table.get(key, "<missing>")
        return ProfileError(f"{self.source}: field '{self._name(self.where, key)}' {what}, got {got!r}")

    def text(self, key: str, default: str | None = None) -> str:
        if key not in self.table:
            if default is None:
                raise self.fail(key, "is required (a string)")
            return default
        value = self.table[key]
        if not isinstance(value, str):
            raise self.fail(key, "must be a string")
        return value

    def number(self, key: str, *, positive: bool = False, minimum: float | None = None,
               maximum: float | None = None, optional: bool = False) -> float | None:
        if key not in self.table:
            if optional:
                return None
            raise self.fail(key, "is required (a number)")
        value = self.table[key]
        if not _is_number(value):
            raise self.fail(key, "must be a finite number")
        if positive and value <= 0:
            raise self.fail(key, "must be > 0")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum:g}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum:g}")
        return float(value)

    def integer(self, key: str, *, minimum: int = 0, optional: bool = False) -> int | None:
        if key not in self.table:
            if optional:
                return None
            raise self.fail(key, "is required (an integer)")
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(key, f"must be an integer >= {minimum}")
        return int(value)

    def interval(self, key: str) -> tuple[float, float] | None:
        if key not in self.table:
            return None
        value = self.table[key]
        ok = isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value) \
            and 0 <= value[0] <= value[1]
        if not ok:
            raise self.fail(key, "must be [low, high] with 0 <= low <= high")
        return float(value[0]), float(value[1])


def _is_number(value: Any) -> bool:
    """A finite TOML number (int or float; a bool or a string "0.5" is not one)."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def _check_params(f: _Fields, params: dict) -> None:
    """Every response parameter a finite number, or a list of them (a spline's knots)."""
    for key, value in params.items():
        if isinstance(value, list):
            if not all(_is_number(v) for v in value):
                raise ProfileError(f"{f.source}: field 'response.params.{key}' must be a list of finite numbers, "
                                   f"got {value!r}")
        elif not _is_number(value):
            raise ProfileError(f"{f.source}: field 'response.params.{key}' must be a finite number, got {value!r}")


def _parse_bounces(f: _Fields) -> int | None:
    if "bounces" not in f.table:
        raise f.fail("bounces", f"is required (an integer >= 0 or {CONVERGED!r})")
    value = f.table["bounces"]
    if value == CONVERGED:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise f.fail("bounces", f"must be an integer >= 0 or {CONVERGED!r}")
    return int(value)


def _parse_curve(table: Any, source: str) -> tuple[ResponseCurve, Covariance | None]:
    f = _Fields(table, "response", source, {"method", "description", "params", "covariance"})
    method = f.text("method")
    if method not in RESPONSE_METHODS:
        raise f.fail("method", f"must be one of {', '.join(RESPONSE_METHODS)}")
    params = f.table.get("params")
    if not isinstance(params, dict):
        raise f.fail("params", "is required (a table of the method's parameters)")
    _check_params(f, params)
    try:
        curve = response_curve(method, **params)
    except (InputError, TypeError) as exc:
        raise ProfileError(f"{source}: field 'response.params' is not valid for {method!r}: {exc}") from None
    white = float(curve.gray(1.0))
    if not 0.0 < white <= MAX_WHITE_GRAY:
        raise ProfileError(
            f"{source}: field 'response.params' gives an open surface (E = 1) a linear gray of {white:.6g}; "
            f"it must lie in (0, {MAX_WHITE_GRAY:g}] (reflected light relative to a perfect white)"
        )
    cov = None
    if "covariance" in f.table:
        c = _Fields(f.table["covariance"], "response.covariance", source, {"names", "matrix"})
        names = c.table.get("names")
        matrix = c.table.get("matrix")
        if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
            raise c.fail("names", "must be a non-empty list of parameter names")
        try:
            arr = np.asarray(matrix, dtype=np.float64)
        except (TypeError, ValueError):
            raise c.fail("matrix", "must be a square list of lists of numbers") from None
        if arr.shape != (len(names), len(names)) or not np.all(np.isfinite(arr)):
            raise c.fail("matrix", f"must be a finite {len(names)} x {len(names)} matrix (one row per name)")
        if np.any(np.diag(arr) < 0) or not np.allclose(arr, arr.T, rtol=1e-6, atol=1e-12 * np.abs(arr).max()):
            raise c.fail("matrix", "must be a covariance: symmetric, with variances >= 0 on its diagonal")
        cov = Covariance(tuple(names), tuple(tuple(float(v) for v in row) for row in arr))
    return curve, cov


def profile_from_dict(data: Mapping[str, Any], source: str = "profile") -> Profile:
    """Build a :class:`Profile` from the parsed TOML table ``data``, validating every field.

    Raises
    ------
    ProfileError
        Naming ``source`` and the dotted field that is wrong, or a newer schema.
    """
    if not isinstance(data, dict):
        raise ProfileError(f"{source}: a profile must be a TOML table")
    version = data.get("schema_version")
    if version is None and "schema_version" not in data:  # another TOML file (a conditions panel, a study)
        raise ProfileError(f"{source}: not a shadowqr profile (it has no schema_version); give a profile file "
                           f"that 'shadowqr calibrate' wrote, or a built-in name ({', '.join(BUILTIN_PROFILES)})")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ProfileError(f"{source}: field 'schema_version' must be an integer >= 1, got {version!r}")
    if version > SCHEMA_VERSION:
        raise ProfileError(
            f"{source}: schema_version {version} is newer than this shadowqr reads "
            f"({SCHEMA_VERSION}); update shadowqr to use this profile"
        )
    top = _Fields(dict(data), "", source, _TOP_KEYS)
    name = top.text("name")
    if not name.strip():
        raise top.fail("name", "must not be empty")
    mat = _Fields(data.get("material"), "material", source, {"name", "colour", "albedo", "bounces"})
    albedo = mat.number("albedo", positive=True)
    if albedo > 1:
        raise mat.fail("albedo", "must lie in (0, 1]")
    bounces = _parse_bounces(mat)
    curve, cov = _parse_curve(data.get("response"), source)
    printer = Printer()
    if "printer" in data:
        p = _Fields(data["printer"], "printer", source, {"name", "nozzle_mm", "layer_height_mm"})
        printer = Printer(p.text("name", ""),
                          p.number("nozzle_mm", positive=True, maximum=MAX_PRINTER_MM, optional=True),
                          p.number("layer_height_mm", positive=True, maximum=MAX_PRINTER_MM, optional=True))
    lighting = ""
    if "lighting" in data:
        lighting = _Fields(data["lighting"], "lighting", source, {"description"}).text("description", "")
    photos = []
    raw_photos = data.get("photos", [])
    if not isinstance(raw_photos, list):
        raise top.fail("photos", "must be an array of tables ([[photos]])")
    for i, item in enumerate(raw_photos):
        ph = _Fields(item, f"photos[{i}]", source, {"file", "sha256", "transfer"})
        digest = ph.text("sha256")
        if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise ph.fail("sha256", "must be 64 lowercase hex digits")
        photos.append(PhotoRecord(ph.text("file"), digest, ph.text("transfer", "")))
    plate_id = None
    if "plate" in data:
        plate_id = _Fields(data["plate"], "plate", source, {"id"}).text("id")
    fit = None
    if "fit" in data:
        fq = _Fields(data["fit"], "fit", source, {
            "method", "criterion", "rms", "heldout_rms", "n_points", "n_heldout", "aic", "bic", "message"})
        fit = FitQuality(
            method=fq.text("method"), criterion=fq.text("criterion", ""), rms=fq.number("rms", minimum=0.0),
            heldout_rms=fq.number("heldout_rms", minimum=0.0, optional=True),
            n_points=fq.integer("n_points"), n_heldout=fq.integer("n_heldout", optional=True) or 0,
            aic=fq.number("aic", optional=True), bic=fq.number("bic", optional=True),
            message=fq.text("message", ""),
        )
    validity = Validity()
    if "validity" in data:
        v = _Fields(data["validity"], "validity", source, {"sizes_mm", "depths_mm", "irradiance"})
        validity = Validity(v.interval("sizes_mm"), v.interval("depths_mm"), v.interval("irradiance"))
    created = top.text("created", "")
    return Profile(
        name=name, albedo=albedo, bounces=bounces, curve=curve,
        material_name=mat.text("name", ""), colour=mat.text("colour", ""),
        description=top.text("description", ""), provenance=top.text("provenance", ""),
        lighting=lighting, created=created, printer=printer, covariance=cov,
        photos=tuple(photos), plate_id=plate_id, fit=fit, validity=validity, schema_version=version,
    )


def parse_profile(text: str, source: str = "profile") -> Profile:
    """Parse and validate profile TOML ``text`` (``source`` names it in messages)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{source}: not valid TOML ({exc}); fix the file or write a new one") from None
    return profile_from_dict(data, source)


def read_profile(path: str | Path) -> Profile:
    """Read and validate the profile file ``path``.

    Raises
    ------
    ProfileError
        The file is missing, unreadable, not TOML, has a wrong field or a newer schema.
    """
    return parse_profile(read_user_text(path, "profile file", ProfileError), str(path))


# ---------------------------------------------------------------------------- writing


def _plain(value: Any) -> Any:
    """numpy scalars and tuples to TOML-writable Python values."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def profile_to_dict(profile: Profile) -> dict[str, Any]:
    """The TOML table of ``profile`` (None fields left out; ``bounces=None`` as "converged")."""
    spec = RESPONSE_METHODS[profile.curve.method]
    out: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "name": profile.name,
        "description": profile.description,
        "created": profile.created,
        "provenance": profile.provenance,
    }
    printer = {k: v for k, v in (("name", profile.printer.name), ("nozzle_mm", profile.printer.nozzle_mm),
                                 ("layer_height_mm", profile.printer.layer_height_mm)) if v not in (None, "")}
    if printer:
        out["printer"] = printer
    out["material"] = {
        "name": profile.material_name, "colour": profile.colour, "albedo": profile.albedo,
        "bounces": CONVERGED if profile.bounces is None else profile.bounces,
    }
    response: dict[str, Any] = {
        "method": profile.curve.method, "description": spec.description, "params": profile.curve.params,
    }
    if profile.covariance is not None:
        response["covariance"] = {"names": list(profile.covariance.names),
                                  "matrix": [list(r) for r in profile.covariance.matrix]}
    out["response"] = response
    out["lighting"] = {"description": profile.lighting}
    if profile.photos:
        out["photos"] = [{"file": p.file, "sha256": p.sha256, "transfer": p.transfer} for p in profile.photos]
    if profile.plate_id is not None:
        out["plate"] = {"id": profile.plate_id}
    if profile.fit is not None:
        f = profile.fit
        out["fit"] = {k: v for k, v in (
            ("method", f.method), ("criterion", f.criterion), ("rms", f.rms), ("heldout_rms", f.heldout_rms),
            ("n_points", f.n_points), ("n_heldout", f.n_heldout), ("aic", f.aic), ("bic", f.bic),
            ("message", f.message)) if v is not None}
    validity = {k: list(v) for k, v in (("sizes_mm", profile.validity.sizes_mm),
                                        ("depths_mm", profile.validity.depths_mm),
                                        ("irradiance", profile.validity.irradiance)) if v is not None}
    if validity:
        out["validity"] = validity
    return _plain(out)


def format_profile(profile: Profile) -> str:
    """``profile`` as TOML text (what :func:`write_profile` writes)."""
    import tomli_w

    return tomli_w.dumps(profile_to_dict(profile))


def write_profile(profile: Profile, path: str | Path, *, inputs=()) -> Path:
    """Write ``profile`` to ``path`` as TOML, atomically, never over one of ``inputs``.

    ``created`` is set to now (UTC) when the profile has none. The text is validated as
    :func:`read_profile` would before anything is written, so no file is written that
    cannot be read back.

    Raises
    ------
    ProfileError
        A field :func:`read_profile` would refuse (a blank name, a nozzle <= 0, nan ...).
    InputError
        ``path`` is one of ``inputs``, or cannot be written.
    """
    path = Path(path)
    check_not_input(path, inputs)
    if not profile.created:
        from dataclasses import replace

        now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
        profile = replace(profile, created=now)
    text = format_profile(profile)
    parse_profile(text, f"profile {profile.name!r} (not written to {path})")
    try:
        return atomic_write_text(path, text)
    except OSError as exc:
        raise InputError(f"cannot write profile {path}: {exc.strerror or exc}; "
                         "choose a path you can write to") from None


# ---------------------------------------------------------------------------- resolving


def builtin_profile(name: str) -> Profile:
    """The built-in profile ``name``: its material from :data:`sim.material.MATERIALS`, with
    its provenance (made here, not read from a file: the material is defined once, in sim)."""
    if name not in BUILTIN_PROFILES:
        raise ProfileError(f"no built-in profile {name!r}; built-in: {', '.join(BUILTIN_PROFILES)}")
    m = MATERIALS[name]
    return Profile(name=m.name, albedo=m.albedo, bounces=m.bounces, curve=m.curve, description=m.description,
                   **_BUILTIN_NOTES[name])


def load_profile(name_or_path: str | Path) -> Profile:
    """A built-in profile by name, or the profile file at a path.

    Raises
    ------
    ProfileError
        Neither a built-in name nor an existing file, or the file is malformed.
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_PROFILES:
        return builtin_profile(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise ProfileError(
            f"{str(name_or_path)!r} is neither a built-in profile ({', '.join(BUILTIN_PROFILES)}) "
            "nor an existing profile file; give one of those names or the path of a .toml profile"
        )
    return read_profile(path)


def resolve_profile(name_or_path: str | Path) -> Material:
    """The :class:`sim.material.Material` of a built-in profile name or a profile file."""
    return load_profile(name_or_path).material


def calibration_profile(
    calibration,
    *,
    name: str,
    albedo: float,
    bounces: int | None,
    irradiance,
    plate=None,
    used=None,
    measurements=(),
    printer: Printer = Printer(),
    material_name: str = "",
    colour: str = "",
    lighting: str = "",
    description: str = "",
) -> Profile:
    """The profile of a calibration (:class:`calib.fit.Calibration`) on plate photos.

    Parameters
    ----------
    calibration : calib.fit.Calibration
        Its ``fit`` must hold a curve (a failed fit has none).
    name : str
    albedo : float in (0, 1]
    bounces : int >= 0 or None
        The irradiance model the fit used.
    irradiance : (n,) float
        Irradiance of the pockets fitted (for the validity range).
    plate : calib.plate.Plate, optional
    used : (n,) bool, optional
        Which of the plate's pockets were measured and fitted (default all): the sizes
        and depths the profile is valid for.
    measurements : sequence of calib.photo.PlateMeasurement
        Their photos are recorded (file name, SHA-256, decoding path).
    printer, material_name, colour, lighting, description
        What the technician tells about the print and the light.

    Raises
    ------
    ProfileError
        The calibration has no curve to store.
    """
    fit = calibration.fit
    if fit.curve is None:
        raise ProfileError(f"the calibration has no curve to store: {calibration.message}")
    cov = None
    if fit.covariance is not None:
        cov = Covariance(tuple(fit.covariance_names), tuple(tuple(float(v) for v in r) for r in fit.covariance))
        if fit.curve.method != "spline" and tuple(fit.covariance_names) != tuple(fit.curve.params):
            cov = None  # a name the curve does not have would not validate
    E = np.asarray(irradiance, dtype=np.float64)
    sizes = depths = None
    if plate is not None:
        mask = np.ones(len(plate.pockets), dtype=bool) if used is None else np.asarray(used, dtype=bool)
        if mask.shape != (len(plate.pockets),) or not mask.any():
            raise ProfileError("used must mark, for every pocket of the plate, whether it was fitted")
        sizes = (float(plate.size_of[mask].min()), float(plate.size_of[mask].max()))
        depths = (float(plate.depth_of[mask].min()), float(plate.depth_of[mask].max()))
    validity = Validity(sizes_mm=sizes, depths_mm=depths,
                        irradiance=(float(E.min()), float(E.max())) if E.size else None)
    photos = tuple(
        PhotoRecord(Path(m.path).name if m.path else "<array>", m.sha256 or "0" * 64, m.source) for m in measurements
    )
    quality = FitQuality(
        method=fit.method, criterion=calibration.criterion, rms=float(fit.rms),
        heldout_rms=None if not math.isfinite(calibration.heldout_rms) else float(calibration.heldout_rms),
        n_points=int(fit.n_points), n_heldout=int(len(calibration.heldout)),
        aic=float(fit.aic) if math.isfinite(fit.aic) else None,
        bic=float(fit.bic) if math.isfinite(fit.bic) else None,
        message=calibration.message,
    )
    provenance = (
        f"Calibrated by shadowqr on {len(photos)} photo(s) of plate "
        f"{'?' if plate is None else plate.id}: floor irradiance simulated on the plate's mesh at albedo "
        f"{albedo:g}, bounces {CONVERGED if bounces is None else bounces}; {calibration.message}."
    )
    return Profile(
        name=name, albedo=float(albedo), bounces=bounces, curve=fit.curve, material_name=material_name,
        colour=colour, description=description or f"{material_name or 'material'} calibrated on plate photos",
        provenance=provenance, lighting=lighting, printer=printer, covariance=cov, photos=photos,
        plate_id=None if plate is None else plate.id, fit=quality, validity=validity,
    )
