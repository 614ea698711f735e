"""Writing outputs safely, for every package (the physics itself reads and writes no
files): atomically (temp file + rename), never over an input file, and the files of one run
as a set (:class:`OutputSet`): a reader never sees a new file beside an old one. Also the
one reader of a text file a user names (:func:`read_user_text`)."""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable

from sim.errors import InputError
from sim.interrupts import deferred_signals

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "check_not_input",
    "check_writable_folder",
    "read_user_text",
    "png_bytes",
    "strict_json",
    "OutputSet",
    "STAGING_PREFIX",
    "IMAGE_SUFFIXES",
    "RAW_SUFFIXES",
]

def read_user_text(path: str | Path, what: str, error: type[Exception] = InputError) -> str:
    """The UTF-8 text of a file the user named; ``error`` with one line naming ``what`` otherwise.

    >>> read_user_text("/no/such.toml", "profile file")
    Traceback (most recent call last):
    ...
    sim.errors.InputError: profile file /no/such.toml not found; give the path to an existing file
    """
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} {path} not found; give the path to an existing file") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a folder; give the path to a file") from None
    except UnicodeDecodeError as exc:  # a binary file (a mesh, a photo) given for a text file
        raise error(f"{what} {path} is not UTF-8 text (byte {exc.start}: {exc.reason}); give the right file, "
                    "or save it as UTF-8") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None


#: File suffixes of ordinary (not camera RAW) images, read through OpenCV or Pillow: the
#: validator's inputs, a study's photos, the calibration's JPEG/PNG/TIFF photos.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
#: File suffixes of camera RAW photos (read by the calibration, through rawpy).
RAW_SUFFIXES = frozenset({".dng", ".cr2", ".cr3", ".nef", ".nrw", ".arw", ".orf", ".rw2", ".raf", ".pef", ".srw"})

#: Name prefix of the hidden folder an :class:`OutputSet` stages its files in.
STAGING_PREFIX = ".shadowqr-staging-"


def check_not_input(out: Path, inputs: Iterable[str | Path]) -> None:
    """Refuse to write ``out`` when it is one of the input files."""
    out = Path(out)
    for p in inputs:
        p = Path(p)
        if p.exists() and out.exists() and os.path.samefile(p, out):
            raise InputError(f"output {out} is an input file; choose another output path")


def check_writable_folder(folder: str | Path) -> None:
    """Refuse, before any work, a folder that files cannot be written into (or made in).

    The nearest folder that exists on the way to ``folder`` (``folder`` itself when it
    exists) must be a folder this process may create files in; a write found impossible
    only after minutes of work loses that work.

    Raises
    ------
    NotADirectoryError
        That nearest existing path is a file (``filename`` names it).
    PermissionError
        No permission to create files there (``filename`` names it).
    """
    probe = Path(folder)
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "it is a file, not a folder", str(probe))
    if not os.access(probe, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, "no permission to write in this folder", str(probe))


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temp file in the same folder and a rename.

    An OSError names ``path`` (not the temp file): what the user gave.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "it is a folder, not a file", str(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _naming(exc, path) from None
    try:
        # mkstemp creates 0600; give the file the mode an ordinary open() would
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise _naming(exc, path) from None
        raise
    return path


def _naming(exc: OSError, path: Path) -> OSError:
    """``exc`` naming ``path`` (a temp file's name means nothing to the user)."""
    if exc.filename is not None and Path(exc.filename).parent == path.parent and Path(exc.filename) != path:
        return type(exc)(exc.errno, exc.strerror, str(path))
    return exc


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


class OutputSet:
    """The files one run writes into a folder, which a reader must only ever see together.

    Files are written into a hidden staging folder inside ``folder`` (same file system, so
    moving them is a rename); :meth:`commit` then removes the previous run's files (every
    name in ``names``, the ``marker`` first) and moves the new ones in, the ``marker`` last.
    A reader therefore sees the old set whole, a set without its marker (incomplete, being
    replaced), or the new set whole; never a new file beside an old one. SIGINT and SIGTERM
    wait while the commit runs (it is renames only). Leaving the ``with`` block by an
    exception (an error or an interruption) discards the staged files and keeps the old set.

    Parameters
    ----------
    folder : path
        Where the set goes (created when missing; a file there is refused).
    names : sequence of str
        The file names the set may hold, all of them (also those this run leaves out: a
        previous run's file of such a name is removed on commit).
    marker : str
        The name written last; its presence says the set is complete (e.g. ``report.json``).
    inputs : paths
        Files the run read: none of ``folder / name`` may be one of them.

    Examples
    --------
    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp())
    >>> with OutputSet(out, ["a.txt", "report.json"], marker="report.json") as files:
    ...     _ = atomic_write_text(files.path("a.txt"), "a")
    ...     _ = atomic_write_json(files.path("report.json"), {"ok": True})
    >>> sorted(p.name for p in out.iterdir())
    ['a.txt', 'report.json']
    """

    def __init__(self, folder: str | Path, names: Iterable[str], *, marker: str,
                 inputs: Iterable[str | Path] = ()):
        self.folder = Path(folder)
        self.names = tuple(dict.fromkeys(names))
        self.marker = marker
        if marker not in self.names:
            raise ValueError(f"marker {marker!r} must be one of the set's names {self.names}")
        for name in self.names:
            if Path(name).name != name or name.startswith(".") or not name:
                raise ValueError(f"set member {name!r} must be a plain file name")
        if self.folder.exists() and not self.folder.is_dir():
            raise InputError(f"--out {self.folder} is a file; give a folder")
        check_writable_folder(self.folder)  # now, not after the run's work
        inputs = list(inputs)
        for name in self.names:
            check_not_input(self.folder / name, inputs)
        self._staging: Path | None = None
        self._created_folder = False
        self.committed = False

    def __enter__(self) -> "OutputSet":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            if not self.committed:
                self.commit()
        else:
            self.discard()

    def path(self, name: str) -> Path:
        """Where to write set member ``name`` now (inside the staging folder)."""
        if name not in self.names:
            raise ValueError(f"{name!r} is not one of the set's names {self.names}")
        if self.committed:
            raise RuntimeError("this output set was committed already")
        if self._staging is None:
            with deferred_signals():  # an interruption must not come between making the folder and noting it
                try:
                    if not self.folder.exists():
                        self.folder.mkdir(parents=True, exist_ok=True)
                        self._created_folder = True
                    self._staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.folder))
                except OSError as exc:  # named by --out, not by the hidden staging folder
                    raise type(exc)(exc.errno, exc.strerror, str(self.folder)) from None
        return self._staging / name

    def staging_folder(self) -> Path:
        """The folder to hand a writer that writes several set members into a folder it is given
        (the files it writes there must be set members: others are not moved into place)."""
        self.path(self.marker)  # makes the staging folder
        return self._staging

    def staged(self) -> list[str]:
        """Names written so far."""
        if self._staging is None:
            return []
        return [n for n in self.names if (self._staging / n).exists()]

    def commit(self) -> list[Path]:
        """Replace the previous set by the staged files, the marker last; return the paths."""
        if self.committed:
            raise RuntimeError("this output set was committed already")
        written = self.staged()
        if self.marker not in written:
            self.discard()
            raise RuntimeError(f"the set was not written whole: {self.marker} is missing")
        with deferred_signals():
            for name in (self.marker, *self.names):  # the old marker first: the old set reads incomplete
                target = self.folder / name
                if target.is_file() or target.is_symlink():
                    target.unlink()
            for name in (*(n for n in written if n != self.marker), self.marker):
                os.replace(self._staging / name, self.folder / name)
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
            self.committed = True
        return [self.folder / n for n in written]

    def discard(self) -> None:
        """Drop the staged files; the previous set stays as it was."""
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
        if self._created_folder:
            try:
                self.folder.rmdir()  # only if empty: the run made it and wrote nothing there
            except OSError:
                pass
            self._created_folder = False
