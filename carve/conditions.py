"""Panels of viewing conditions: the lights, cameras and views a carve must read under.

A :class:`Conditions` panel is data: lightings (:class:`sim.conditions.Lighting`: the sky
plus lamps), cameras (:class:`sim.conditions.CameraModel`), views
(:class:`sim.conditions.View`) and the decoders that must read
(:class:`DecoderRequirement`). Every combination of a lighting, a camera and a view is
one case (:meth:`Conditions.cases`); a carve for the panel must read in every case, so
its target holds under the worst of them.

The built-in panel ``room`` (:data:`ROOM`), every number:

- lightings: the uniform sky alone, and the sky plus one lamp of a third of the sky's
  irradiance (:data:`ROOM_LAMP_IRRADIANCE`) at each of :data:`ROOM_LAMPS` (elevation
  above the code's plane, azimuth in it): 30, 45, 60 and 75 degrees from azimuths spread
  around the code (0, 135, 240, 300), and 60 degrees again from 90. Lamps at 60-75
  degrees light pocket floors, lamps at 30-45 cast long shadows across white modules.
- cameras: ``raw``, a raw sensor at 9 px a module, lens blur 0.5 px, sensor noise 0.012
  of full scale, stored losslessly; ``phone``, a phone-like camera at 7 px a module,
  blur 0.8 px, noise 0.006, JPEG quality 85 (:data:`ROOM_CAMERAS`).
- views: straight on, and 10 degrees off axis towards azimuth 45 (:data:`ROOM_VIEWS`).
- decoders: at least 3 of the 5, zxing-cpp among them (:data:`DEFAULT_DECODERS`).

Users write their own panels in TOML (:func:`conditions_to_toml` writes the format,
``shadowqr conditions show room`` prints it)::

    [conditions]
    name = "light-box"
    description = "the lab's light box"
    [decoders]
    required = ["zxing-cpp"]
    min_count = 3
    [[lighting]]
    name = "box"
    ambient = 1.0
    [[lighting.lamp]]
    elevation_deg = 60
    azimuth_deg = 90
    irradiance = 0.5
    [[camera]]
    name = "phone"
    px_per_module = 7
    blur_sigma_px = 0.8
    noise_sigma = 0.006
    jpeg_quality = 85
    [[view]]
    tilt_deg = 0

An unknown key, a lamp at or below the horizon, a negative irradiance: :class:`ConditionsError`
naming the field and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: tomli is the same parser
    import tomli as tomllib

from carve.decoders import DECODERS
from sim.files import read_user_text
from sim.conditions import CameraModel, Lamp, Lighting, View
from sim.errors import InputError

__all__ = [
    "ConditionsError",
    "DecoderRequirement",
    "ViewCase",
    "Conditions",
    "DEFAULT_DECODERS",
    "ROOM_LAMP_IRRADIANCE",
    "ROOM_LAMPS",
    "ROOM_CAMERAS",
    "ROOM_VIEWS",
    "ROOM",
    "BUILTIN_CONDITIONS",
    "DEFAULT_CONDITIONS",
    "get_conditions",
    "conditions_from_dict",
    "conditions_to_dict",
    "conditions_to_toml",
    "parse_conditions",
    "read_conditions",
    "load_conditions",
]


class ConditionsError(InputError):
    """A conditions panel or file is malformed or unknown."""


class _Located(ConditionsError):
    """A ConditionsError whose message already names the file."""


@dataclass(frozen=True)
class DecoderRequirement:
    """Which decoders must read a view, and how many.

    Parameters
    ----------
    decoders : tuple of str
        The decoders tried (names of :data:`carve.decoders.DECODERS`).
    required : tuple of str
        Those that must be among the readers (a subset of ``decoders``).
    min_count : int >= 1
        Least number of ``decoders`` that read the payload.
    """

    decoders: tuple[str, ...] = tuple(DECODERS)
    required: tuple[str, ...] = ("zxing-cpp",)
    min_count: int = 3

    def __post_init__(self):
        for field_name in ("decoders", "required"):
            names = getattr(self, field_name)
            if isinstance(names, str) or not all(isinstance(x, str) for x in names):
                raise ConditionsError(f"decoders {field_name} must be a list of decoder names")
            unknown = [x for x in names if x not in DECODERS]
            if unknown:
                raise ConditionsError(
                    f"unknown decoder(s) {', '.join(map(repr, unknown))} in decoders {field_name}; known: {', '.join(DECODERS)}"
                )
            object.__setattr__(self, field_name, tuple(x for x in DECODERS if x in names))
        if not self.decoders:
            raise ConditionsError("decoders names must name at least one decoder")
        if not set(self.required) <= set(self.decoders):
            raise ConditionsError("every decoder in decoders required must also be in decoders names")
        k = self.min_count
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= len(self.decoders):
            raise ConditionsError(f"decoders min_count must be an integer 1-{len(self.decoders)}, got {k!r}")

    def met_by(self, readers) -> bool:
        """True when ``readers`` (names that read the payload) satisfy the requirement."""
        got = set(readers) & set(self.decoders)
        return len(got) >= self.min_count and set(self.required) <= got

    def describe(self) -> str:
        req = f", {' and '.join(self.required)} among them" if self.required else ""
        return f"at least {self.min_count} of {len(self.decoders)} decoders{req}"


@dataclass(frozen=True)
class ViewCase:
    """One case of a panel: a lighting, a camera and a view."""

    lighting: Lighting
    camera: CameraModel
    view: View

    @property
    def label(self) -> str:
        tilt = "" if self.view.tilt_deg == 0 else f" tilt {self.view.tilt_deg:g}/{self.view.azimuth_deg:g}"
        return f"{self.lighting.name} / {self.camera.name}{tilt}"


def _unique(items, what: str):
    names = [x.name for x in items]
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise ConditionsError(f"{what} names must be unique, {', '.join(map(repr, dup))} repeats")


@dataclass(frozen=True)
class Conditions:
    """A panel of viewing conditions (see the module docstring).

    Parameters
    ----------
    name : str
    lightings : tuple of Lighting, at least one
    cameras : tuple of CameraModel, at least one
    views : tuple of View, at least one
    decoders : DecoderRequirement
    description : str
    """

    name: str
    lightings: tuple[Lighting, ...]
    cameras: tuple[CameraModel, ...]
    views: tuple[View, ...] = (View(),)
    decoders: DecoderRequirement = DecoderRequirement()
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ConditionsError(f"conditions name must be a non-empty text, got {self.name!r}")
        for field_name, kind in (("lightings", Lighting), ("cameras", CameraModel), ("views", View)):
            items = tuple(getattr(self, field_name))
            if not items:
                raise ConditionsError(f"conditions {self.name!r} need at least one {field_name[:-1]}")
            if not all(isinstance(x, kind) for x in items):
                raise ConditionsError(f"conditions {field_name} must be {kind.__name__} records")
            object.__setattr__(self, field_name, items)
        _unique(self.lightings, "lighting")
        _unique(self.cameras, "camera")
        if not isinstance(self.decoders, DecoderRequirement):
            raise ConditionsError("conditions decoders must be a DecoderRequirement")

    def cases(self) -> tuple[ViewCase, ...]:
        """Every (lighting, camera, view), lightings outermost."""
        return tuple(ViewCase(L, c, v) for L in self.lightings for v in self.views for c in self.cameras)

    @property
    def max_tilt_deg(self) -> float:
        return max(v.tilt_deg for v in self.views)

    @property
    def max_px_per_module(self) -> float:
        return max(c.px_per_module for c in self.cameras)

    def describe(self) -> str:
        """Lines for people: every lighting, camera, view and the decoders."""
        lines = [f"conditions {self.name}: {len(self.cases())} views "
                 f"({len(self.lightings)} lightings x {len(self.cameras)} cameras x {len(self.views)} views)"]
        if self.description:
            lines.append(f"  {self.description}")
        lines += [f"  lighting  {L.name}: {L.describe()}" for L in self.lightings]
        lines += [f"  camera    {c.describe()}" for c in self.cameras]
        lines += [f"  view      {v.describe()}" for v in self.views]
        lines.append(f"  decoders  {self.decoders.describe()}")
        return "\n".join(lines) + "\n"


#: Default decoder requirement: at least 3 of the 5, zxing-cpp (inside most phone apps) among them.
DEFAULT_DECODERS = DecoderRequirement()
#: Irradiance of every lamp of ``room`` on a surface facing it: a third of the sky's.
ROOM_LAMP_IRRADIANCE = 1.0 / 3.0
#: (elevation_deg, azimuth_deg) of the lamps of ``room``, one lamp a lighting.
ROOM_LAMPS = ((30.0, 0.0), (45.0, 135.0), (60.0, 240.0), (75.0, 300.0), (60.0, 90.0))
#: The cameras of ``room``.
ROOM_CAMERAS = (
    CameraModel("raw", px_per_module=9.0, blur_sigma_px=0.5, noise_sigma=0.012, jpeg_quality=None),
    CameraModel("phone", px_per_module=7.0, blur_sigma_px=0.8, noise_sigma=0.006, jpeg_quality=85),
)
#: The views of ``room``: straight on, and 10 degrees off axis.
ROOM_VIEWS = (View(0.0, 0.0), View(10.0, 45.0))

ROOM = Conditions(
    name="room",
    description=(
        "a room: the sky alone or with one lamp of a third of its irradiance at 30-75 degrees "
        "from several azimuths; a raw sensor and a phone at 7-9 px a module; straight on and 10 degrees off axis"
    ),
    lightings=(Lighting("sky"),) + tuple(
        Lighting(f"lamp-{el:g}-{az:g}", lamps=(Lamp(el, az, ROOM_LAMP_IRRADIANCE),)) for el, az in ROOM_LAMPS
    ),
    cameras=ROOM_CAMERAS,
    views=ROOM_VIEWS,
    decoders=DEFAULT_DECODERS,
)

#: Built-in panels by name.
BUILTIN_CONDITIONS: Mapping[str, Conditions] = {"room": ROOM}
#: Panel a ``room`` carve uses when none is given.
DEFAULT_CONDITIONS = "room"


# ----------------------------------------------------------------------------- files
_TOP_KEYS = ("conditions", "decoders", "lighting", "camera", "view")
_KEYS = {
    "conditions": ("name", "description"),
    "decoders": ("names", "required", "min_count"),
    "lighting": ("name", "ambient", "lamp"),
    "lamp": ("elevation_deg", "azimuth_deg", "irradiance"),
    "camera": ("name", "px_per_module", "blur_sigma_px", "noise_sigma", "response", "jpeg_quality"),
    "view": ("tilt_deg", "azimuth_deg"),
}


def _table(value, where: str, source: str) -> dict:
    if not isinstance(value, Mapping):
        raise _Located(f"{source}: [{where}] must be a table")
    unknown = sorted(set(value) - set(_KEYS[where.split(".")[-1].split("[")[0]]))
    if unknown:
        allowed = ", ".join(_KEYS[where.split(".")[-1].split("[")[0]])
        raise _Located(f"{source}: unknown field(s) {', '.join(map(repr, unknown))} in [{where}]; allowed: {allowed}")
    return dict(value)


def _array(data: Mapping, key: str, source: str) -> list:
    value = data.get(key, [])
    if not isinstance(value, list):
        raise _Located(f"{source}: {key} must be an array of tables ([[{key}]])")
    return value


def conditions_from_dict(data: Mapping[str, Any], source: str = "conditions") -> Conditions:
    """A :class:`Conditions` from the parsed TOML table (see the module docstring).

    Raises
    ------
    ConditionsError
        An unknown field, a missing table, a value out of range (the message names it).
    """
    if not isinstance(data, Mapping):
        raise ConditionsError(f"{source}: expected a table")
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ConditionsError(
            f"{source}: unknown table(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(_TOP_KEYS)}"
        )
    try:
        top = _table(data.get("conditions", {}), "conditions", source)
        dec = _table(data.get("decoders", {}), "decoders", source)
        decoders = DecoderRequirement(
            decoders=tuple(dec.get("names", DEFAULT_DECODERS.decoders)),
            required=tuple(dec.get("required", DEFAULT_DECODERS.required)),
            min_count=dec.get("min_count", DEFAULT_DECODERS.min_count),
        )
        lightings = []
        for i, raw in enumerate(_array(data, "lighting", source)):
            t = _table(raw, f"lighting[{i}]", source)
            lamps = tuple(
                Lamp(**_table(x, f"lighting[{i}].lamp[{j}]", source)) for j, x in enumerate(_array(t, "lamp", source))
            )
            lightings.append(Lighting(t.get("name", f"lighting-{i + 1}"), t.get("ambient", 1.0), lamps))
        cameras = []
        for i, raw in enumerate(_array(data, "camera", source)):
            t = _table(raw, f"camera[{i}]", source)
            cameras.append(CameraModel(**{"name": f"camera-{i + 1}", **t}))
        views = tuple(View(**_table(raw, f"view[{i}]", source)) for i, raw in enumerate(_array(data, "view", source)))
        return Conditions(
            name=top.get("name", Path(source).stem if source != "conditions" else "conditions"),
            description=str(top.get("description", "")),
            lightings=tuple(lightings),
            cameras=tuple(cameras),
            views=views or (View(),),
            decoders=decoders,
        )
    except _Located:
        raise
    except (InputError, TypeError) as exc:
        raise _Located(f"{source}: {exc}") from None


def conditions_to_dict(conditions: Conditions) -> dict:
    """The TOML table of ``conditions`` (:func:`conditions_from_dict` reads it back equal)."""
    def camera(c: CameraModel) -> dict:
        out = {"name": c.name, "px_per_module": c.px_per_module, "blur_sigma_px": c.blur_sigma_px,
               "noise_sigma": c.noise_sigma, "response": c.response}
        if c.jpeg_quality is not None:
            out["jpeg_quality"] = c.jpeg_quality
        return out

    def lighting(L: Lighting) -> dict:
        out = {"name": L.name, "ambient": L.ambient}
        if L.lamps:
            out["lamp"] = [{"elevation_deg": x.elevation_deg, "azimuth_deg": x.azimuth_deg, "irradiance": x.irradiance}
                           for x in L.lamps]
        return out

    return {
        "conditions": {"name": conditions.name, "description": conditions.description},
        "decoders": {"names": list(conditions.decoders.decoders), "required": list(conditions.decoders.required),
                     "min_count": conditions.decoders.min_count},
        "lighting": [lighting(L) for L in conditions.lightings],
        "camera": [camera(c) for c in conditions.cameras],
        "view": [{"tilt_deg": v.tilt_deg, "azimuth_deg": v.azimuth_deg} for v in conditions.views],
    }


def conditions_to_toml(conditions: Conditions) -> str:
    """``conditions`` as the TOML text users edit."""
    import tomli_w

    return tomli_w.dumps(conditions_to_dict(conditions))


def parse_conditions(text: str, source: str = "conditions") -> Conditions:
    """Parse and validate conditions TOML ``text`` (``source`` names it in messages)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConditionsError(f"{source}: not valid TOML ({exc}); fix the file") from None
    return conditions_from_dict(data, source)


def read_conditions(path: str | Path) -> Conditions:
    """Read and validate the conditions file ``path``."""
    return parse_conditions(read_user_text(path, "conditions file", ConditionsError), str(path))


def get_conditions(name: str | Conditions) -> Conditions:
    """A built-in panel by name (a :class:`Conditions` is returned as it is)."""
    if isinstance(name, Conditions):
        return name
    if name not in BUILTIN_CONDITIONS:
        raise ConditionsError(f"no built-in conditions {name!r}; built-in: {', '.join(BUILTIN_CONDITIONS)}")
    return BUILTIN_CONDITIONS[name]


def load_conditions(name_or_path: str | Path) -> Conditions:
    """A built-in panel by name, or the conditions file at a path (as ``--profile`` takes either).

    Raises
    ------
    ConditionsError
        Neither a built-in name nor an existing file, or the file is malformed.
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_CONDITIONS:
        return BUILTIN_CONDITIONS[name_or_path]
    path = Path(name_or_path)
    if not path.is_file():
        raise ConditionsError(
            f"{str(name_or_path)!r} is neither built-in conditions ({', '.join(BUILTIN_CONDITIONS)}) "
            "nor an existing conditions file; give one of those names or the path of a .toml file"
        )
    return read_conditions(path)
