"""Which software and which machine made a result, and when: what records and reports stamp.

Versions are read from the installed distributions' metadata (``importlib.metadata``), so
asking costs no import of a heavy package. A distribution that is not installed here is
``None``.

Examples
--------
>>> versions = software_versions(["numpy", "not-a-distribution"])
>>> sorted(versions), versions["not-a-distribution"]
(['not-a-distribution', 'numpy', 'python'], None)
"""

from __future__ import annotations

import os
import platform
import socket
from datetime import datetime, timezone
from importlib import metadata
from typing import Iterable

__all__ = ["DISTRIBUTIONS", "software_versions", "machine", "utc_now"]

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


def software_versions(distributions: Iterable[str] = DISTRIBUTIONS) -> dict[str, str | None]:
    """Installed version of each distribution (None: not installed here).

    Parameters
    ----------
    distributions : iterable of str
        Distribution names as pip knows them (default :data:`DISTRIBUTIONS`).

    Returns
    -------
    dict of str to str or None
    """
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in distributions:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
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

