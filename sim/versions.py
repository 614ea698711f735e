"""Versions, and which software and machine made a result: what every JSON file stamps.

Every JSON file shadowqr writes (``report.json``, ``placement.json``, ``plate.json``,
``validate --json``, ``study.json``, ...) carries ``schema_version`` (the layout of the
file, :data:`SCHEMA_VERSION`, unless the file keeps its own) and ``shadowqr_version`` (the
tool that wrote it); :func:`stamp` adds both. :func:`software_versions` names the
libraries a result depends on (ray engine, booleans, path renderer, decoders, numerics),
:func:`machine` the machine and :func:`utc_now` the time, for the records a study or a
report keeps.

Versions are read from the installed distributions' metadata (``importlib.metadata``), so
asking costs no import of a heavy package. A distribution that is not installed here is
``None``. Neutral on purpose: it knows nothing of QR codes or files, so every layer can use it.

Examples
--------
>>> versions = software_versions(["numpy", "not-a-distribution"])
>>> sorted(versions), versions["not-a-distribution"]
(['not-a-distribution', 'numpy', 'python'], None)
>>> stamp({"a": 1})["schema_version"] == SCHEMA_VERSION
True
"""

from __future__ import annotations

import ctypes
import os
import platform
import socket
from datetime import datetime, timezone
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Iterable

__all__ = [
    "SCHEMA_VERSION",
    "DISTRIBUTION",
    "DISTRIBUTIONS",
    "tool_version",
    "zbar_version",
    "software_versions",
    "machine",
    "utc_now",
    "stamp",
]

#: Layout version of the JSON files shadowqr writes; raise it when a field changes meaning.
SCHEMA_VERSION = 1
#: The distribution name of shadowqr (pyproject.toml ``[project] name``).
DISTRIBUTION = "shadowqr"
#: Distributions whose versions a record names: shadowqr and what its results depend on
#: (ray engine, booleans, path renderer, decoders, numerics).
DISTRIBUTIONS = (
    "shadowqr",
    "numpy",
    "scipy",
    "trimesh",
    "embreex",
    "manifold3d",
    "mitsuba",
    "drjit",
    "segno",
    "zxing-cpp",
    "pyzbar",
    "opencv-contrib-python-headless",
    "opencv-contrib-python",
    "opencv-python-headless",
    "opencv-python",
    "scikit-image",
    "distributed",
)

_PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def _pyproject_version() -> str | None:
    # A source checkout run without installing: the version in its pyproject.toml.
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
    """The shadowqr version (``"0.1.0"``): the source checkout's pyproject.toml, else the installed one's.

    >>> isinstance(tool_version(), str) and tool_version() != ""
    True
    """
    if (version := _pyproject_version()) is not None:
        return version
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown"


@lru_cache(maxsize=1)
def zbar_version() -> str | None:
    """The version of the zbar C library pyzbar loads (``"0.23.92"``); None without it."""
    try:
        from pyzbar import zbar_library

        lib, _ = zbar_library.load()
        major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
        # zbar_version(&major, &minor, &patch) since 0.10; pyzbar does not expose it
        lib.zbar_version(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
        return f"{major.value}.{minor.value}.{patch.value}"
    except Exception:  # noqa: BLE001 - no pyzbar, no libzbar0, or an old library: say so with None
        return None


def software_versions(distributions: Iterable[str] = DISTRIBUTIONS) -> dict[str, str | None]:
    """Installed version of each distribution (None: not installed here).

    Parameters
    ----------
    distributions : iterable of str
        Distribution names as pip knows them (default :data:`DISTRIBUTIONS`).

    Returns
    -------
    dict of str to str or None
        ``python`` and each distribution; ``shadowqr`` is :func:`tool_version`; with the
        default list also ``zbar`` (:func:`zbar_version`, the C library pyzbar reads with).
    """
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in distributions:
        if name == DISTRIBUTION:
            out[name] = tool_version()
            continue
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    if distributions is DISTRIBUTIONS:
        out["zbar"] = zbar_version()
    return out


def machine() -> dict[str, str | int | None]:
    """The machine: host name, operating system, architecture, processor and CPU count."""
    return {
        "hostname": socket.gethostname(),
        "system": platform.platform(),
        "architecture": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
    }


def utc_now() -> str:
    """The time now, ISO 8601 in UTC to the second (``2026-01-31T12:00:00Z``)."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def stamp(obj: dict) -> dict:
    """``obj`` with ``schema_version`` and ``shadowqr_version`` first (a new dict; ``obj`` is kept).

    A ``schema_version`` already in ``obj`` (a file with its own layout version, such as
    ``placement.json`` or ``study.json``) is kept.

    >>> list(stamp({"a": 1, "schema_version": 3}))
    ['schema_version', 'shadowqr_version', 'a']
    """
    if not isinstance(obj, dict):
        raise TypeError(f"stamp takes a dict, got {type(obj).__name__}")
    head = {"schema_version": obj.get("schema_version", SCHEMA_VERSION), "shadowqr_version": tool_version()}
    return {**head, **{k: v for k, v in obj.items() if k not in head}}
