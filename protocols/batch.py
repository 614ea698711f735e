"""Production batches: one carve per payload (a serial number, an ownership token), resumable.

:func:`run_batch` carves every row of a payload list into the same mesh at the same
placement (:func:`carve.carving.carve`), renders each carve along the placement's view
direction, validates the render with :func:`protocols.validate.validate` (retries,
grades), and writes, per row, ``DIR/ROW_ID/carved.stl``, ``render.png``,
``validation.json`` and ``report.json`` (written last: a row whose report.json exists is
done, and re-running skips it), then ``DIR/summary.csv`` and ``DIR/summary.json`` with
which rows met the target and decoded. Rows run on the runner of studies
(:func:`protocols.study.run_tasks`): a local process pool, or a Dask cluster.

A payload that cannot be carved (too long for the version, say) is a row with
``status = "error"`` and its message, not the end of the batch.

The payload file is CSV with a ``payload`` column and an optional ``id`` column (letters,
digits, ``.``, ``_``, ``-``; default the row number, zero-padded), read as UTF-8.
"""

from __future__ import annotations

import csv
import io
import json
import re
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from carve.files import atomic_write_bytes, atomic_write_json, atomic_write_text
from sim.errors import InputError, ShadowQRError
from sim.validation import check_positive_int, validate_method

__all__ = [
    "BatchSettings",
    "BatchTask",
    "BatchResult",
    "SUMMARY_COLUMNS",
    "RENDER_ENGINES",
    "read_payloads",
    "carve_row",
    "run_batch",
]

#: Columns of summary.csv, one row per payload.
SUMMARY_COLUMNS = ("id", "payload", "status", "meets_target", "decoded", "read_by", "grade", "version", "ecc",
                   "mean_depth_mm", "sc_simulated", "seconds", "message")
#: Engines for the per-row render (path: what the carve command renders; ao: faster).
RENDER_ENGINES = ("path", "ao")
#: Row ids: safe as folder names.
_ID_PATTERN = re.compile(r"^[A-Za-z0-9._-]{1,80}$")


@dataclass(frozen=True)
class BatchSettings:
    """What every row of a batch shares.

    Attributes
    ----------
    mesh : str
        Mesh file (mm after ``scale``).
    placement : str
        placement.json (:func:`carve.placement.read_placement`).
    scale : float
        File units to mm.
    profile : str
        Material: a built-in name or a profile file (calib).
    target : str
        ``paper`` or ``iso-c``.
    version : int or None
    ecc : str
    uniform : float or None, mm
        One depth for every black module instead of depth optimization.
    n_rays : int
        Rays a sample in the depth loop.
    engine : {'path', 'ao'}
        Engine of the per-row render.
    spp : int
        Samples per pixel (path) or hemisphere rays (ao) of the render.
    px_per_module : int
    seed : int
    """

    mesh: str
    placement: str
    scale: float = 1.0
    profile: str = "pla-white-measured"
    target: str = "paper"
    version: int | None = None
    ecc: str = "M"
    uniform: float | None = None
    n_rays: int = 64
    engine: str = "path"
    spp: int = 64
    px_per_module: int = 8
    seed: int = 0

    def __post_init__(self):
        validate_method(self.engine, RENDER_ENGINES, "render engine")
        check_positive_int(self.n_rays, "n_rays")
        check_positive_int(self.spp, "spp")
        check_positive_int(self.px_per_module, "px_per_module")
        if not Path(self.mesh).is_file():
            raise InputError(f"mesh {self.mesh} does not exist")
        if not Path(self.placement).is_file():
            raise InputError(f"placement {self.placement} does not exist; write one with `shadowqr carve` "
                             "(its placement.json) or carve.placement.write_placement")


@dataclass(frozen=True)
class BatchTask:
    """One row: its id, payload, output folder and the shared settings (picklable)."""

    row_id: str
    payload: str
    out: str
    settings: BatchSettings


def read_payloads(path: str | Path) -> list[tuple[str, str]]:
    """(id, payload) of every row of a payload CSV.

    Raises
    ------
    InputError
        Missing file, no ``payload`` column, no rows, an empty payload, bad or repeated ids.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"payload file {path} does not exist")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise InputError(f"payload file {path} has no rows; write a header 'id,payload' and one row per part")
    if "payload" not in rows[0]:
        raise InputError(f"payload file {path} needs a 'payload' column, got columns {list(rows[0])}")
    width = max(4, len(str(len(rows))))
    out, seen = [], set()
    for i, r in enumerate(rows, start=1):
        row_id = (r.get("id") or "").strip() or str(i).zfill(width)
        if not _ID_PATTERN.match(row_id):
            raise InputError(f"row {i} of {path}: id {row_id!r} may hold only letters, digits, '.', '_' and '-'")
        if row_id in seen:
            raise InputError(f"row {i} of {path}: id {row_id!r} is repeated; ids name the output folders")
        if not r["payload"]:
            raise InputError(f"row {i} of {path} (id {row_id}) has an empty payload")
        seen.add(row_id)
        out.append((row_id, r["payload"]))
    return out


@lru_cache(maxsize=2)
def _mesh(path: str, scale: float):
    from carve.mesh import load_mesh

    return load_mesh(path, scale=scale)


@lru_cache(maxsize=2)
def _placement(path: str):
    from carve.placement import read_placement

    return read_placement(path)


def _material(profile: str):
    try:
        from calib.profile import resolve_profile
    except ImportError:  # calib absent: built-in materials only
        from sim.material import get_material

        return get_material(profile)
    return resolve_profile(profile)


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - cv2 encodes any uint8 gray image
        raise InputError("could not encode the render as PNG")
    return buf.tobytes()


def carve_row(task: BatchTask) -> dict:
    """Carve, render, validate and write one row; return its summary row.

    Returns
    -------
    dict
        The :data:`SUMMARY_COLUMNS`; ``status`` is ``"done"`` or ``"error"``.
    """
    from carve.carving import camera_along, carve
    from carve.export import export_mesh
    from protocols.validate import validate
    from sim.render import render

    start = time.perf_counter()
    s = task.settings
    row = {"id": task.row_id, "payload": task.payload, "status": "done", "meets_target": False, "decoded": False,
           "read_by": "", "grade": "", "version": "", "ecc": "", "mean_depth_mm": "", "sc_simulated": "",
           "seconds": 0.0, "message": ""}
    out = Path(task.out)
    try:
        mesh = _mesh(s.mesh, s.scale)
        result = carve(mesh, task.payload, _placement(s.placement), material=_material(s.profile), target=s.target,
                       version=s.version, ecc=s.ecc, uniform=s.uniform, n_rays=s.n_rays, seed=s.seed)
        camera, _origin = camera_along(result, px_per_module=s.px_per_module)
        image = render(result.mesh, camera, engine=s.engine, material=result.material, spp=s.spp, n_rays=s.spp,
                       seed=s.seed, background=0.0)
        photo = image.to_uint8()
        v = validate(photo, expected=task.payload if isinstance(task.payload, str) else None,
                     source=str(out / "render.png"))
    except ShadowQRError as exc:
        row.update(status="error", message=str(exc), seconds=round(time.perf_counter() - start, 3))
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "report.json", {"row": row})
        return row
    out.mkdir(parents=True, exist_ok=True)
    export_mesh(result.mesh, out / "carved.stl", inputs=[s.mesh, s.placement])
    atomic_write_bytes(out / "render.png", _png(photo))
    atomic_write_json(out / "validation.json", v.to_dict())
    row.update(meets_target=bool(result.meets_target), decoded=bool(v),
               read_by="" if v.read_by is None else f"{v.read_by.decoder}/{v.read_by.method}", grade=v.grade,
               version=result.symbol.version, ecc=result.symbol.ecc, mean_depth_mm=round(result.mean_depth_mm, 4),
               sc_simulated=round(float(result.sc_simulated), 4),
               message="; ".join(result.advice()), seconds=round(time.perf_counter() - start, 3))
    report = {
        "row": row,
        "carve": {"version": result.symbol.version, "ecc": result.symbol.ecc, "mask": result.symbol.mask,
                  "meets_target": bool(result.meets_target), "target": result.target.name,
                  "material": result.material.name, "mean_depth_mm": result.mean_depth_mm,
                  "mean_depth_code_mm": result.mean_depth_code_mm, "max_depth_mm": result.max_depth_mm,
                  "flipped_modules": result.flipped_modules, "sc_simulated": float(result.sc_simulated),
                  "removed_volume_mm3": float(result.removed_volume_mm3), "advice": list(result.advice()),
                  "timings_s": {k: round(float(t), 4) for k, t in result.timings_s.items()}},
        "render": {"engine": s.engine, "samples": s.spp, "px_per_module": s.px_per_module, "encoding": "sRGB 8-bit gray"},
        "validation": v.to_dict(),
        "settings": asdict(s),
    }
    atomic_write_json(out / "report.json", report)  # last: marks the row done
    return row


@dataclass(frozen=True)
class BatchResult:
    """What :func:`run_batch` did.

    Attributes
    ----------
    out : str
    summary_csv : str
    rows : tuple of dict
        Summary rows in payload-file order.
    n_run, n_skipped : int
        Rows carved now, rows found done (resume).
    seconds : float
    """

    out: str
    summary_csv: str
    rows: tuple = field(repr=False)
    n_run: int
    n_skipped: int
    seconds: float

    @property
    def all_met(self) -> bool:
        """Every row carved, met its target and decoded."""
        return all(r["status"] == "done" and _true(r["meets_target"]) and _true(r["decoded"]) for r in self.rows)


def _true(v: Any) -> bool:
    return v is True or str(v).lower() == "true"


def run_batch(
    payloads: list[tuple[str, str]],
    settings: BatchSettings,
    out: str | Path,
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
) -> BatchResult:
    """Carve every payload not yet done; write the per-row outputs and the summary.

    Parameters
    ----------
    payloads : list of (id, payload)
        From :func:`read_payloads`.
    settings : BatchSettings
    out : path
        Output folder; rows with a ``report.json`` already there are skipped.
    workers, dask_address, progress
        As :func:`protocols.study.run_tasks`.

    Returns
    -------
    BatchResult
    """
    from protocols.study import run_tasks

    start = time.perf_counter()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    done: dict[str, dict] = {}
    todo = []
    for row_id, payload in payloads:
        report = out / row_id / "report.json"
        if report.is_file():
            try:
                done[row_id] = json.loads(report.read_text(encoding="utf-8"))["row"]
                continue
            except (json.JSONDecodeError, KeyError):
                pass  # a damaged report: carve the row again
        todo.append(BatchTask(row_id, payload, str(out / row_id), settings))
    skipped = len(done)
    run_tasks(carve_row, todo, workers=workers, dask_address=dask_address, progress=progress, desc="batch",
              unit="part", on_result=lambda row: done.__setitem__(row["id"], row))
    rows = tuple(done[row_id] for row_id, _ in payloads)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    summary_csv = atomic_write_text(out / "summary.csv", buf.getvalue())
    met = sum(r["status"] == "done" and _true(r["meets_target"]) and _true(r["decoded"]) for r in rows)
    atomic_write_json(out / "summary.json", {"rows": len(rows), "met_and_decoded": met, "run": len(todo),
                                             "skipped": skipped, "seconds": round(time.perf_counter() - start, 3),
                                             "results": list(rows)})
    return BatchResult(out=str(out), summary_csv=str(summary_csv), rows=rows, n_run=len(todo), n_skipped=skipped,
                       seconds=time.perf_counter() - start)
