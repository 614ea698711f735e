"""Writing outputs safely: atomically (temp file + rename), never over an input file."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Iterable

from sim.errors import InputError

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_write_json", "check_not_input", "png_bytes", "strict_json"]


def check_not_input(out: Path, inputs: Iterable[str | Path]) -> None:
    """Refuse to write ``out`` when it is one of the input files."""
    out = Path(out)
    for p in inputs:
        p = Path(p)
        if p.exists() and out.exists() and os.path.samefile(p, out):
            raise InputError(f"output {out} is an input file; choose another output path")


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temp file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates 0600; give the file the mode an ordinary open() would
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def strict_json(obj):
    """``obj`` with every nan or infinite float replaced by None (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def atomic_write_json(path: str | Path, obj) -> Path:
    """Write ``obj`` as strict JSON (nan and inf become null), atomically."""
    return atomic_write_text(path, json.dumps(strict_json(obj), indent=2, allow_nan=False) + "\n")


def png_bytes(image) -> bytes:
    """PNG file bytes of an 8-bit image: (H, W) gray or (H, W, 3) RGB (channel order RGB).

    The values are written as they are: an image meant for people or decoders should
    already be sRGB-encoded (``sim.color.to_uint8_srgb``).
    """
    import cv2
    import numpy as np

    arr = np.asarray(image)
    if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or arr.size == 0:
        raise InputError(f"a PNG needs an (H, W) or (H, W, 3) uint8 image, got {arr.dtype} {arr.shape}")
    if arr.ndim == 3:
        arr = arr[..., ::-1]  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr))
    if not ok:  # pragma: no cover - cv2 encodes any uint8 image
        raise InputError("could not encode the image as PNG")
    return buf.tobytes()
