"""Versions: of the tool, of the JSON files it writes, and of the software a result came from.

Every JSON file shadowqr writes (``report.json``, ``placement.json``, ``plate.json``,
``validate --json``, ``study.json``, ...) carries ``schema_version`` (the layout of the
file, :data:`SCHEMA_VERSION`) and ``shadowqr_version`` (the tool that wrote it); add both
with :func:`stamp`. :func:`software_versions` names the libraries whose behaviour a
result depends on (ray engine, booleans, path renderer, decoders), for the records a
study or a report keeps.

Neutral on purpose: it knows nothing of QR codes or files, so every layer can use it.
"""

from __future__ import annotations

import ctypes
import importlib.metadata as _metadata
from functools import lru_cache
from pathlib import Path

__all__ = ["SCHEMA_VERSION", "DISTRIBUTION", "SOFTWARE", "tool_version", "software_versions", "stamp"]

#: Layout version of the JSON files shadowqr writes; raise it when a field changes meaning.
SCHEMA_VERSION = 1
#: The distribution name of shadowqr (pyproject.toml ``[project] name``).
DISTRIBUTION = "shadowqr"
#: The libraries a result depends on: key in :func:`software_versions` -> distribution name(s).
SOFTWARE = {
    "numpy": ("numpy",),
    "embreex": ("embreex",),
    "manifold3d": ("manifold3d",),
    "mitsuba": ("mitsuba",),
    "zxing-cpp": ("zxing-cpp",),
    "pyzbar": ("pyzbar",),
    "opencv": ("opencv-contrib-python-headless", "opencv-contrib-python", "opencv-python-headless", "opencv-python"),
}

_PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def _distribution_version(*names: str) -> str | None:
    for name in names:
        try:
            return _metadata.version(name)
        except _metadata.PackageNotFoundError:
            continue
    return None


def _pyproject_version() -> str | None:
    # A source checkout run without installing: read the version from pyproject.toml.
    try:
        text = _PYPROJECT.read_text(encoding="utf-8")
    except OSError:
        return None
    fields, in_project = {}, False
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            in_project = stripped == "[project]"
        elif in_project and "=" in stripped:
            key, value = (part.strip() for part in stripped.split("=", 1))
            fields[key] = value.strip("\"'")
    return fields.get("version") if fields.get("name") == DISTRIBUTION else None


@lru_cache(maxsize=1)
def tool_version() -> str:
    """The shadowqr version (``"0.1.0"``): the installed distribution's, else pyproject.toml's.

    >>> isinstance(tool_version(), str) and tool_version() != ""
    True
    """
    return _pyproject_version() or _distribution_version(DISTRIBUTION) or "unknown"


def _zbar_library_version() -> str | None:
    # libzbar exports zbar_version(&major, &minor, &patch) since 0.10; pyzbar does not expose it.
    try:
        from pyzbar import zbar_library

        lib, _ = zbar_library.load()
        major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
        try:
            lib.zbar_version(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
            return f"{major.value}.{minor.value}.{patch.value}"
        except (AttributeError, TypeError):
            lib.zbar_version(ctypes.byref(major), ctypes.byref(minor))
            return f"{major.value}.{minor.value}"
    except Exception:  # no pyzbar, no libzbar0, or an old library: say so with None
        return None


@lru_cache(maxsize=1)
def _software_versions() -> tuple[tuple[str, str | None], ...]:
    found = [(DISTRIBUTION, tool_version())]
    found += [(key, _distribution_version(*names)) for key, names in SOFTWARE.items()]
    found.append(("zbar", _zbar_library_version()))
    return tuple(found)


def software_versions() -> dict[str, str | None]:
    """Versions of shadowqr and the libraries a result depends on; None where one is missing.

    Keys: ``shadowqr``, ``numpy``, ``embreex``, ``manifold3d``, ``mitsuba``, ``zxing-cpp``,
    ``pyzbar``, ``opencv`` and ``zbar`` (the C library pyzbar loads).
    A fresh dict each call; the look-ups are made once a process.

    >>> sorted(software_versions())[:3]
    ['embreex', 'manifold3d', 'mitsuba']
    """
    return dict(_software_versions())


def stamp(obj: dict) -> dict:
    """``obj`` with ``schema_version`` and ``shadowqr_version`` first (a new dict; ``obj`` is kept).

    A ``schema_version`` already in ``obj`` (a file with its own layout version, such as
    ``placement.json``) is kept.

    >>> stamp({"a": 1})["schema_version"] == SCHEMA_VERSION
    True
    """
    if not isinstance(obj, dict):
        raise TypeError(f"stamp takes a dict, got {type(obj).__name__}")
    head = {"schema_version": obj.get("schema_version", SCHEMA_VERSION), "shadowqr_version": tool_version()}
    return {**head, **{k: v for k, v in obj.items() if k not in head}}
