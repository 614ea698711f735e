"""Production batches: one carve per payload (a serial number, an ownership token), resumable.

:func:`run_batch` carves every row of a payload list into the same mesh at the same
placement (:func:`carve.carving.carve`), renders each carve along the placement's view
direction and validates the render with :func:`protocols.validate.validate` (retries,
grades) on a worker (:func:`compute_row`, which writes nothing), then writes in the
process that runs the batch (:func:`write_row`; Dask workers need no access to the output
folder), per row, ``DIR/ROW_ID/carved.stl``, ``render.png``, ``validation.json`` and
``report.json`` (written last: a row whose report.json exists is done, and re-running
skips it; a folder holding the carve of another payload, or one made with other
settings, is an error rather than a silent mix), then ``DIR/summary.csv`` and
``DIR/summary.json`` with which rows met the target and decoded. Rows run on the runner
of studies (:func:`protocols.runner.run_tasks`): a local process pool, or a Dask cluster.

A payload that cannot be carved (too long for the version, say) is a row with
``status = "error"`` and its message, not the end of the batch.

The payload file is CSV with a ``payload`` column and an optional ``id`` column (a plain
file name: letters, digits, ``.``, ``_``, ``-``, starting with a letter or digit, so never
``.`` or ``..``, and not one of the batch's own files; default the row number,
zero-padded), read as UTF-8 (a byte-order mark, as Excel writes, is allowed).
"""

from __future__ import annotations

import csv
import io
import json
import re
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from sim.files import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    check_not_input,
    png_bytes,
)
from carve.settings import (
    DEFAULT_DEPTH,
    DEFAULT_ECC,
    DEFAULT_SEED,
    MAX_SEED,
    RENDER_PX_PER_MODULE,
    RENDER_SPP,
    CarveSettings,
    RenderSettings,
    SymbolSettings,
    TargetSettings,
)
from carve.targets import DEFAULT_TARGET
from sim.errors import InputError, ShadowQRError
from sim.checks import check_positive_int, validate_method
from sim.material import DEFAULT_MATERIAL
from sim.versions import stamp

__all__ = [
    "BatchSettings",
    "BatchTask",
    "BatchResult",
    "SUMMARY_COLUMNS",
    "BATCH_FILES",
    "MIN_PX_PER_MODULE",
    "MAX_SEED",
    "RENDER_ENGINES",
    "RowOutput",
    "check_row_id",
    "read_payloads",
    "compute_row",
    "write_row",
    "carve_row",
    "run_batch",
]

#: Columns of summary.csv, one row per payload.
SUMMARY_COLUMNS = ("id", "payload", "status", "meets_target", "decoded", "read_by", "grade", "version", "ecc",
                   "mean_depth_mm", "sc_simulated", "seconds", "message")
#: Engines for the per-row render (path: what the carve command renders; ao: faster).
RENDER_ENGINES = ("path", "ao")
#: Row ids: plain file names, safe as folder names (no '.', '..' or hidden folders).
_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,79}$")
#: Files a batch writes in its output folder, beside the row folders.
BATCH_FILES = ("summary.csv", "summary.json")
#: Fewest pixels a module of the check render (what ``shadowqr carve`` asks of its render).
MIN_PX_PER_MODULE = RENDER_PX_PER_MODULE


@dataclass(frozen=True)
class BatchSettings:
    """What every row of a batch shares: the carve's settings (:meth:`carve_settings`, whose
    defaults and checks these are) as plain values, stored in every row's report.json and
    compared on resume, and the files.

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
    uniform : float (mm), 'shallowest' or None
        One depth for every black module instead of depth optimization (``'shallowest'``:
        the shallowest that meets the target, searched per payload).
    n_rays : int or None
        Rays a sample in the depth loop (None: :func:`carve.depth.default_rays`).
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
    profile: str = DEFAULT_MATERIAL
    target: str = DEFAULT_TARGET
    version: int | None = None
    ecc: str = DEFAULT_ECC
    uniform: float | str | None = None
    n_rays: int | None = None
    engine: str = "path"
    spp: int = RENDER_SPP
    px_per_module: int = RENDER_PX_PER_MODULE
    seed: int = DEFAULT_SEED

    def __post_init__(self):
        validate_method(self.engine, RENDER_ENGINES, "render engine")
        self.carve_settings()  # the carve's own checks (the profile is resolved where it is read)
        for what, path in (("mesh", self.mesh), ("placement", self.placement)):
            if Path(path).is_dir():
                raise InputError(f"--{what} {path} is a folder; give the path to a file")
        if not Path(self.mesh).is_file():
            raise InputError(f"mesh {self.mesh} does not exist")
        if not Path(self.placement).is_file():
            raise InputError(f"placement {self.placement} does not exist; write one with `shadowqr carve` "
                             "(its placement.json) or carve.placement.write_placement")

    def carve_settings(self, material=DEFAULT_MATERIAL) -> CarveSettings:
        """The rows' :class:`carve.settings.CarveSettings`, with ``material`` (the resolved ``profile``)."""
        return CarveSettings(
            symbol=SymbolSettings(version=self.version, ecc=self.ecc),
            target=TargetSettings(self.target),
            render=RenderSettings(px_per_module=self.px_per_module, spp=self.spp),
            material=material,
            depth=DEFAULT_DEPTH if self.uniform is None else self.uniform,
            n_rays=self.n_rays,
            seed=self.seed,
        )


@dataclass(frozen=True)
class BatchTask:
    """One row: its id, payload, output folder and the shared settings (picklable)."""

    row_id: str
    payload: str
    out: str
    settings: BatchSettings


def check_row_id(row_id: str, where: str = "") -> str:
    """Return ``row_id`` if it is a plain folder name inside the batch's output folder.

    Raises
    ------
    InputError
        ``.``, ``..``, a path, a hidden name, other characters, or one of :data:`BATCH_FILES`.
    """
    if not isinstance(row_id, str) or not _ID_PATTERN.match(row_id) or row_id in BATCH_FILES:
        raise InputError(f"{where}id {row_id!r} is not a plain folder name: it may hold only letters, digits, "
                         f"'.', '_' and '-', must start with a letter or digit, and not be {' or '.join(BATCH_FILES)}")
    return row_id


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
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
    except UnicodeDecodeError as exc:
        raise InputError(f"payload file {path} is not UTF-8 text (byte {exc.start}: {exc.reason}); "
                         "save it as CSV UTF-8") from None
    except csv.Error as exc:
        raise InputError(f"payload file {path} is not a CSV file ({exc}); write a header 'id,payload' "
                         "and one row per part") from None
    if not rows:
        raise InputError(f"payload file {path} has no rows; write a header 'id,payload' and one row per part")
    if "payload" not in rows[0]:
        raise InputError(f"payload file {path} needs a 'payload' column, got columns {list(rows[0])}")
    width = max(4, len(str(len(rows))))
    out, seen = [], set()
    for i, r in enumerate(rows, start=1):
        row_id = (r.get("id") or "").strip() or str(i).zfill(width)
        check_row_id(row_id, f"row {i} of {path}: ")
        if row_id.lower() in seen:  # case-blind: on macOS and Windows 'A' and 'a' are one folder
            raise InputError(f"row {i} of {path}: id {row_id!r} is repeated; ids name the output folders")
        if not r["payload"]:
            raise InputError(f"row {i} of {path} (id {row_id}) has an empty payload")
        seen.add(row_id.lower())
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


@dataclass(frozen=True, eq=False)
class RowOutput:
    """What one row's carve gives, before anything is written (picklable, sent back from a worker).

    Attributes
    ----------
    row : dict
        The :data:`SUMMARY_COLUMNS`; ``status`` is ``"done"`` or ``"error"``.
    out : str
        The row's output folder.
    report : dict
        The content of report.json.
    mesh : trimesh.Trimesh or None, mm
        The carved mesh (None for an error row).
    render_png : bytes or None
        The check render, PNG, sRGB 8-bit gray.
    validation : dict or None
        :meth:`protocols.validate.Validation.to_dict` of the render.
    """

    row: dict
    out: str
    report: dict
    mesh: Any = None
    render_png: bytes | None = None
    validation: dict | None = None


def compute_row(task: BatchTask) -> RowOutput:
    """Carve, render and validate one row, writing nothing (what a pool or Dask worker runs).

    The files are written by :func:`write_row` in the process that runs the batch, so a
    Dask cluster's workers need no access to the output folder.

    Returns
    -------
    RowOutput
    """
    from calib.profile import resolve_profile
    from carve.carving import carve
    from protocols.report import build_report, final_render
    from protocols.validate import validate

    start = time.perf_counter()
    s = task.settings
    row = {"id": task.row_id, "payload": task.payload, "status": "done", "meets_target": False, "decoded": False,
           "read_by": "", "grade": "", "version": "", "ecc": "", "mean_depth_mm": "", "sc_simulated": "",
           "seconds": 0.0, "message": ""}
    out = Path(task.out)
    try:
        mesh = _mesh(s.mesh, s.scale)
        result = carve(mesh, task.payload, _placement(s.placement), s.carve_settings(resolve_profile(s.profile)))
        t = time.perf_counter()
        image, sc_render, rms_render = final_render(result, px_per_module=s.px_per_module, spp=s.spp, seed=s.seed,
                                                    engine=s.engine)
        render_s = time.perf_counter() - t
        photo = image.to_uint8()
        v = validate(photo, expected=task.payload if isinstance(task.payload, str) else None,
                     source=str(out / "render.png"))
    except ShadowQRError as exc:
        row.update(status="error", message=str(exc), seconds=round(time.perf_counter() - start, 3))
        return RowOutput(row=row, out=task.out, report={"row": row, "settings": asdict(s)})
    row.update(meets_target=bool(result.meets_target), decoded=bool(v),
               read_by="" if v.read_by is None else f"{v.read_by.decoder}/{v.read_by.method}", grade=v.grade,
               version=result.symbol.version, ecc=result.symbol.ecc, mean_depth_mm=round(result.mean_depth_mm, 4),
               sc_simulated=round(float(result.sc_simulated), 4),
               message="; ".join(result.advice()), seconds=round(time.perf_counter() - start, 3))
    validation = v.to_dict()
    report = {
        "row": row,
        "carve": build_report(result, payload=task.payload, profile=str(s.profile), render=image, decoded=v.decodes,
                              sc_path=sc_render, rms_path=rms_render,
                              timings={**result.timings_s, "render": render_s}),
        "render": {"engine": s.engine, "samples": s.spp, "px_per_module": s.px_per_module, "encoding": "sRGB 8-bit gray"},
        "validation": validation,
        "settings": asdict(s),
    }
    return RowOutput(row=row, out=task.out, report=report, mesh=result.mesh, render_png=png_bytes(photo),
                     validation=validation)


def write_row(output: RowOutput, inputs: Sequence[str | Path] = ()) -> dict:
    """Write one row's files atomically, report.json last (it marks the row done); return its row.

    Parameters
    ----------
    output : RowOutput
    inputs : paths
        Files the batch read (mesh, placement): never written over.
    """
    from carve.export import export_mesh

    out = Path(output.out)
    out.mkdir(parents=True, exist_ok=True)
    if output.mesh is not None:
        export_mesh(output.mesh, out / "carved.stl", inputs=inputs)
    if output.render_png is not None:
        atomic_write_bytes(out / "render.png", output.render_png)
    if output.validation is not None:
        atomic_write_json(out / "validation.json", stamp(output.validation))
    atomic_write_json(out / "report.json", output.report)  # last: marks the row done
    return output.row


def carve_row(task: BatchTask) -> dict:
    """Carve, render, validate and write one row here; return its summary row.

    Returns
    -------
    dict
        The :data:`SUMMARY_COLUMNS`; ``status`` is ``"done"`` or ``"error"``.
    """
    return write_row(compute_row(task), inputs=[task.settings.mesh, task.settings.placement])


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


def _settings_key(settings: dict) -> dict:
    """Settings as compared on resume: the file paths resolved."""
    key = dict(settings)
    for name in ("mesh", "placement"):
        if isinstance(key.get(name), str):
            key[name] = str(Path(key[name]).resolve())
    return key


def _done_row(report: Path, row_id: str, payload: str, settings: BatchSettings) -> dict | None:
    """The summary row of a row carved before, or None to carve it (no or damaged report).

    Raises
    ------
    InputError
        The folder holds the carve of another payload, or one made with other settings.
    """
    try:
        saved = json.loads(report.read_text(encoding="utf-8"))
        row, stored = saved["row"], saved["settings"]
        carved_payload = row["payload"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        return None  # a damaged report: carve the row again
    if carved_payload != payload:
        raise InputError(f"{report.parent} holds the carve of payload {carved_payload!r}, but row {row_id} now has "
                         f"{payload!r}; use another --out folder (give rows an id column so they keep their folder)")
    now, before = _settings_key(asdict(settings)), _settings_key(stored) if isinstance(stored, dict) else {}
    changed = sorted(k for k in now if now[k] != before.get(k))
    if changed:
        shown = ", ".join(f"{k} {before.get(k)!r} -> {now[k]!r}" for k in changed)
        raise InputError(f"{report.parent} was carved with other settings ({shown}); use another --out folder "
                         "or the settings it was carved with")
    return row


def _check_placement_on_mesh(mesh, placement, settings: BatchSettings) -> None:
    """The shared placement on the shared mesh, for the smallest code a row can have (its
    --qr-version, else Version 1): a region that leaves the mesh, is hidden, too steep or too
    thin for it is so for every row's code (a larger code covers it), so every row would fail.

    Raises
    ------
    PlacementError
        Naming both files (a placement written for another mesh, or another --scale).
    """
    from carve.surface import project_grid
    from sim.errors import PlacementError

    modules = 17 + 4 * (settings.version or 1)
    try:
        project_grid(mesh, placement, modules, min_wall=settings.carve_settings().min_wall)
    except PlacementError as exc:
        raise PlacementError(f"--placement {settings.placement} does not fit --mesh {settings.mesh}, so no row "
                             f"can be carved ({exc}); give the placement.json that 'shadowqr carve' wrote for this "
                             "mesh at this --scale") from None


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
        As :func:`protocols.runner.run_tasks`.

    Returns
    -------
    BatchResult
    """
    from calib.profile import resolve_profile
    from carve.carving import check_closed
    from carve.targets import get_target
    from protocols.runner import check_dask_scheduler, run_tasks

    start = time.perf_counter()
    # what every row shares is checked here, once: a bad mesh, placement or profile is the
    # user's input (exit 2), not a batch of failed rows
    if workers is not None:
        check_positive_int(workers, "workers")  # before the output folder is made
    mesh, placement = _mesh(settings.mesh, settings.scale), _placement(settings.placement)
    check_closed(mesh)
    resolve_profile(settings.profile)
    get_target(settings.target)
    _check_placement_on_mesh(mesh, placement, settings)
    for row_id, _ in payloads:
        check_row_id(row_id)  # a row folder never lands outside --out, nor on its root
    if dask_address is not None:
        check_dask_scheduler(dask_address)  # before anything is written
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    for name in BATCH_FILES:
        check_not_input(out / name, [settings.mesh, settings.placement])
    done: dict[str, dict] = {}
    todo = []
    for row_id, payload in payloads:
        report = out / row_id / "report.json"
        row = _done_row(report, row_id, payload, settings) if report.is_file() else None
        if row is not None:
            done[row_id] = row
        else:
            todo.append(BatchTask(row_id, payload, str(out / row_id), settings))
    skipped = len(done)
    def collect(output: RowOutput) -> None:  # files are written here, not on the workers
        row = write_row(output, inputs=[settings.mesh, settings.placement])
        done[row["id"]] = row

    run_tasks(compute_row, todo, workers=workers, dask_address=dask_address, progress=progress, desc="batch",
              unit="part", on_result=collect)
    rows = tuple(done[row_id] for row_id, _ in payloads)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    summary_csv = atomic_write_text(out / "summary.csv", buf.getvalue())
    met = sum(r["status"] == "done" and _true(r["meets_target"]) and _true(r["decoded"]) for r in rows)
    atomic_write_json(out / "summary.json", stamp({"rows": len(rows), "met_and_decoded": met, "run": len(todo),
                                             "skipped": skipped, "seconds": round(time.perf_counter() - start, 3),
                                             "results": list(rows)}))
    return BatchResult(out=str(out), summary_csv=str(summary_csv), rows=rows, n_run=len(todo), n_skipped=skipped,
                       seconds=time.perf_counter() - start)
