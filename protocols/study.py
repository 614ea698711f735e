"""Decode-rate studies: a TOML protocol, a resumable runner, CSV, plots and an HTML report.

A study decodes many images of a code under controlled conditions and reports the
success rate of each decoder against each factor, as the paper's Fig. 11 does with
phones (50 scans per condition). A protocol file (TOML) names:

``[study]``
    ``name``; ``trials`` per cell; ``seed``; ``decoders`` (default every available one);
    ``validator`` (true: also count the validator with its retries, as a line of its
    own); ``design``: ``"grid"`` (every combination of the levels) or
    ``"one-at-a-time"`` (the first level of every factor is the baseline; each other
    level is varied alone, as Fig. 11 varies one condition at a time).
``[source]``
    ``kind = "render"``: a carved mesh rendered for every trial, either ``mesh = "FILE"``
    (relative to the protocol file; with ``expected``, ``module_mm``, ``size_modules``
    and ``center``, the code's centre on the mesh, default the top of the bounding box)
    or ``[source.plate]``: a flat plate generated here with uniform pockets
    (``payload``, ``version``, ``ecc``, ``depth_mm``, ``module_mm``); ``engine``
    (``"ao"`` or ``"path"``), ``material``, ``n_rays``, ``spp``, ``supersample``,
    ``background``.
    ``kind = "photos"``: ``folder`` and ``manifest`` (CSV, UTF-8 with or without a
    byte-order mark: a ``file`` column, an ``expected`` column unless ``expected`` is
    given here, and one column per condition, which become the factors; a condition may
    not take a name of :data:`RESERVED_COLUMNS`); every manifest row is one trial.
``[factors]``
    Levels of each factor (:data:`FACTORS`): ``ambient``, ``light_irradiance`` (0: no
    directional light), ``light_elevation_deg``, ``light_azimuth_deg``, ``tilt_deg``
    (0-60), ``px_per_module``, ``noise_sigma``, ``blur_sigma_px`` and, for generated
    plates, ``module_mm`` and ``depth_mm`` (within :data:`MODULE_MM_RANGE` and
    :data:`DEPTH_MM_RANGE`). An unknown factor is an error. The camera
    stays where it is when ``module_mm`` varies: ``px_per_module`` counts pixels a module
    at the plate's own ``module_mm``, and a smaller module gets proportionally fewer
    (0.6 mm modules at 6 px a 1.2 mm module: 3 px), as a phone at one distance sees it.
    A study holds at most :data:`MAX_TRIALS` trials, and images of at most
    :data:`MAX_IMAGE_PX` pixels a side with at least :data:`MIN_PX_PER_MODULE` a module.

A protocol is a file, or the name of one shipped in ``protocols/studies/``
(:func:`shipped_protocols`: ``quick.toml``, a first study in under a minute on two
cores, and ``paper_fig11.toml``), found through importlib.resources.

:func:`run_study` runs every trial not yet in ``trials.csv`` (re-running resumes), on a
local process pool (``workers``) or on a Dask cluster (``dask_address``, through
``distributed.Client``), with a progress bar (the runner, :func:`protocols.runner.run_tasks`,
is shared with production batches, :mod:`protocols.batch`), and writes ``trials.csv``
(one row per trial and decoder, with the decoder's error message when it raised),
``summary.csv`` (success rate with Wilson 95 % intervals per factor level and decoder),
one plot per factor with more than one level (``plots/FACTOR.png``: a line a decoder
with its interval, the decoders set side by side), ``study.json`` (the protocol as run:
its text and every setting, with content hashes of the mesh or photos; the software and
decoder versions, the machine, the times) and ``report.html`` (the same record below the
rates). Every output is written atomically, and none replaces an input (protocol,
manifest, mesh, photo). A folder resumes only the protocol its study.json records: all
but :data:`RESUMABLE_CHANGES` must be the same. Each trial's seed follows from the
study seed and the trial's conditions, so a trial gives the same image wherever and
whenever it runs.

Examples
--------
>>> round(wilson_interval(45, 50)[0], 3), round(wilson_interval(45, 50)[1], 3)
(0.786, 0.957)
"""

from __future__ import annotations

import csv
import html
import io
import itertools
import json
import math
import re
import time
import zlib
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: tomli is the same parser
    import tomli as tomllib

from carve.decoders import DECODERS, available_decoders, decode_all
from carve.mesh import load_mesh
from carve.pockets import module_pocket_plate
from carve.qr import encode
from protocols.runner import check_dask_scheduler, run_tasks
from protocols.validate import check_image_file, load_image, validate
from sim.camera import Camera
from sim.checks import as_vector, check_positive_int, validate_method
from sim.conditions import MAX_TILT_DEG
from sim.errors import InputError
from sim.files import IMAGE_SUFFIXES, atomic_write_bytes, atomic_write_json, atomic_write_text, check_not_input
from sim.material import MATERIALS
from sim.render import RENDER_ENGINES, DirectionalLight, render
from sim.versions import machine, software_versions, stamp, utc_now

__all__ = [
    "FACTORS",
    "RENDER_FACTORS",
    "PLATE_FACTORS",
    "DESIGNS",
    "SOURCE_KINDS",
    "VALIDATOR_LINE",
    "TRIAL_COLUMNS",
    "Protocol",
    "TrialSpec",
    "StudyResult",
    "RESERVED_COLUMNS",
    "RESUMABLE_CHANGES",
    "MAX_TRIALS",
    "MAX_IMAGE_PX",
    "load_protocol",
    "parse_protocol",
    "protocol_file",
    "protocol_record",
    "shipped_protocols",
    "with_trials",
    "trial_specs",
    "run_trial",
    "render_trial_image",
    "run_study",
    "run_tasks",
    "summarize",
    "wilson_interval",
]

#: Factors of rendered studies and their default level (the baseline of a render).
RENDER_FACTORS: dict[str, float] = {
    "ambient": 1.0,
    "light_irradiance": 0.0,
    "light_elevation_deg": 45.0,
    "light_azimuth_deg": 0.0,
    "tilt_deg": 0.0,
    "px_per_module": 6.0,
    "noise_sigma": 0.0,
    "blur_sigma_px": 0.0,
}
#: Factors only a generated plate has (they change the mesh).
PLATE_FACTORS: dict[str, float] = {"module_mm": 1.2, "depth_mm": 3.0}
#: Every factor name a protocol may list.
FACTORS = tuple(RENDER_FACTORS) + tuple(PLATE_FACTORS)
#: Ways of combining factor levels into cells.
DESIGNS = ("grid", "one-at-a-time")
SOURCE_KINDS = ("render", "photos")
#: Name of the validator's line (every decoder, then the retries) in tables and plots.
VALIDATOR_LINE = "validator"
#: Columns of trials.csv; the factor columns come after the first four. ``error`` is the
#: decoder's own message when it raised on the image (a plain miss leaves it empty).
TRIAL_COLUMNS = ("trial_id", "cell", "trial", "seed", "decoder", "read", "correct", "attempt", "seconds", "text",
                 "error")
#: Names a photo manifest's condition columns may not take: the columns of trials.csv, and
#: ``all``, the factor of the overall rates in summary.csv.
RESERVED_COLUMNS = (*TRIAL_COLUMNS, "all")
#: Confidence level of the Wilson intervals.
CONFIDENCE = 0.95
#: Module sizes and pocket depths a study may ask, mm (closed ranges).
MODULE_MM_RANGE = (0.1, 100.0)
DEPTH_MM_RANGE = (0.001, 1000.0)
#: Largest side of a trial's image, px (supersampling included), and fewest pixels a module.
MAX_IMAGE_PX = 4096
MIN_PX_PER_MODULE = 1.0
#: Most trials one study may hold (cells x trials, or manifest rows).
MAX_TRIALS = 100_000
#: Version of the layout of study.json.
STUDY_SCHEMA_VERSION = 2
#: Protocol entries that may change when a study folder is resumed: its name (a label), more trials per cell
#: run the new ones, another decoder or the validator runs the trials again with every line.
RESUMABLE_CHANGES = ("name", "trials", "decoders", "validator")
#: Defaults of a generated plate and of renders.
DEFAULT_PLATE = {"payload": "SHADOWQR", "version": 1, "ecc": "M", "quiet_zone": 4}
DEFAULT_RENDER = {"engine": "ao", "material": "lambertian-0.87", "n_rays": 32, "spp": 32, "supersample": 1,
                  "background": 0.5}
#: Quiet-zone modules around the symbol that the camera's view keeps in the image.
VIEW_MARGIN_MODULES = 5
#: Seconds between atomic rewrites of trials.csv while a study runs.
CHECKPOINT_SECONDS = 2.0


#: Significant digits of a float level in trial ids and tables (levels closer than this are one).
LEVEL_DIGITS = 12


def _level_text(v: Any) -> str:
    """A level as trial ids, trials.csv and summary.csv write it (30.0 -> '30')."""
    return f"{v:.{LEVEL_DIGITS}g}" if isinstance(v, float) else str(v)


# ----------------------------------------------------------------------------- protocol
@dataclass(frozen=True)
class Protocol:
    """A parsed study protocol (see the module docstring for the file format).

    Attributes
    ----------
    name : str
    trials : int >= 1
        Trials per cell (rendered studies).
    seed : int
    decoders : tuple of str
    validator : bool
    design : {'grid', 'one-at-a-time'}
    source : dict
        The checked ``[source]`` table, paths made absolute.
    factors : dict of str to tuple
        Factor -> levels, in file order.
    path : str or None
        The protocol file.
    text : str or None
        The protocol file's content as it was read (recorded with the results).
    """

    name: str
    trials: int
    seed: int
    decoders: tuple[str, ...]
    validator: bool
    design: str
    source: dict = field(repr=False)
    factors: dict = field(repr=False)
    path: str | None = None
    text: str | None = field(default=None, repr=False)


def shipped_protocols() -> tuple[str, ...]:
    """File names of the protocols shipped in the package (``protocols/studies/``)."""
    folder = resources.files("protocols").joinpath("studies")
    return tuple(sorted(p.name for p in folder.iterdir() if p.name.endswith(".toml")))


def protocol_file(name: str | Path) -> Path:
    """The protocol file ``name`` names: a path, else a protocol shipped with the package.

    A bare name (``quick.toml`` or ``quick``) that is no file here is looked up in the
    package's ``protocols/studies/`` (through importlib.resources, so an installed wheel
    finds it wherever it is run).

    Raises
    ------
    InputError
        Neither a file nor a shipped protocol.
    """
    path = Path(name)
    if path.is_file():
        return path
    if path.parent == Path(".") and path.name:
        shipped = resources.files("protocols").joinpath("studies", path.name if path.suffix else f"{path.name}.toml")
        if shipped.is_file():
            return Path(str(shipped))
    raise InputError(f"protocol {name} does not exist; pass a study protocol TOML file or the name of a shipped "
                     f"one: {', '.join(shipped_protocols())}")


def load_protocol(path: str | Path) -> Protocol:
    """Read and check a protocol TOML file (a path, or the name of a shipped protocol).

    Raises
    ------
    InputError
        Missing or malformed file, unknown keys, factors or levels out of range.
    """
    path = protocol_file(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"protocol {path} is not valid TOML: {exc}") from None
    return parse_protocol(data, base=path.parent, path=str(path), text=text)


def _check_keys(table: Mapping, allowed: Iterable[str], where: str) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise InputError(f"unknown key(s) {', '.join(map(repr, unknown))} in [{where}]; allowed: {', '.join(allowed)}")


def _levels(name: str, values: Any) -> tuple:
    if not isinstance(values, list) or not values:
        raise InputError(f"factor {name!r} needs a non-empty list of levels, e.g. {name} = [0, 30]")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"factor {name!r} has a level {v!r} that is not a finite number")
        out.append(float(v))
    factor = name.rsplit(".", 1)[-1]  # "source.plate.depth_mm" is checked as depth_mm
    if factor == "tilt_deg" and any(not 0 <= v <= MAX_TILT_DEG for v in out):
        raise InputError(f"tilt_deg levels must lie in [0, {MAX_TILT_DEG:g}] degrees, got {out}")
    if factor in ("px_per_module", "module_mm", "depth_mm") and any(v <= 0 for v in out):
        raise InputError(f"{name} levels must be > 0, got {out}")
    for what, (lo, hi) in (("module_mm", MODULE_MM_RANGE), ("depth_mm", DEPTH_MM_RANGE)):
        if factor == what and any(not lo <= v <= hi for v in out):
            raise InputError(f"{name} levels must lie in [{lo:g}, {hi:g}] mm, got {out}")
    if factor in ("ambient", "light_irradiance", "noise_sigma", "blur_sigma_px") and any(v < 0 for v in out):
        raise InputError(f"{name} levels must be >= 0, got {out}")
    return tuple(out)


def parse_protocol(data: Mapping, *, base: str | Path = ".", path: str | None = None,
                   text: str | None = None) -> Protocol:
    """Check a protocol given as a mapping (the parsed TOML).

    Parameters
    ----------
    data : mapping
        Tables ``study``, ``source`` and ``factors``.
    base : path
        Folder relative paths in ``source`` are resolved against.
    path : str, optional
        The file it came from, for reports.
    text : str, optional
        That file's content, recorded with the results.

    Returns
    -------
    Protocol

    Raises
    ------
    InputError
        Unknown tables, keys or factors, bad levels, missing mesh, folder or manifest,
        images too large (:data:`MAX_IMAGE_PX`) or too many trials (:data:`MAX_TRIALS`).
    """
    _check_keys(data, ("study", "source", "factors"), "top level")
    name, trials, seed, decoders, design, validator = _study_table(dict(data.get("study", {})), path)
    source = dict(data.get("source", {}))
    if "kind" not in source:
        raise InputError('[source] needs kind = "render" or kind = "photos"')
    kind = validate_method(source["kind"], SOURCE_KINDS, "source kind")
    base = Path(base)
    factors_in = dict(data.get("factors", {}))
    if kind == "render":
        src, factors = _render_source(source, base, factors_in)
    else:
        src, factors = _photo_source(source, base, factors_in)
    protocol = Protocol(name=name, trials=trials, seed=int(seed), decoders=tuple(decoders), validator=validator,
                        design=design, source=src, factors=factors, path=path, text=text)
    _check_size(protocol)
    return protocol


def _study_table(study: dict, path: str | None):
    """The ``[study]`` table checked: (name, trials, seed, decoders, design, validator)."""
    _check_keys(study, ("name", "trials", "seed", "decoders", "validator", "design"), "study")
    name = str(study.get("name", Path(path).stem if path else "study"))
    trials = check_positive_int(study.get("trials", 1), "study.trials")
    seed = study.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"study.seed must be an integer >= 0, got {seed!r}")
    decoders = study.get("decoders")
    if decoders is None:
        decoders = list(available_decoders())
    if isinstance(decoders, str) or not isinstance(decoders, list) or not decoders:
        raise InputError('study.decoders must be a non-empty list of names, e.g. ["zxing-cpp", "zbar"]')
    for d in decoders:
        validate_method(d, DECODERS, "decoder")
    design = validate_method(study.get("design", "grid"), DESIGNS, "study design")
    validator = study.get("validator", False)
    if not isinstance(validator, bool):
        raise InputError(f"study.validator must be true or false, got {validator!r}")
    return name, trials, seed, decoders, design, validator


def _render_source(source: dict, base: Path, factors_in: dict) -> tuple[dict, dict]:
    """A ``kind = "render"`` source (a generated plate or a mesh file) and its factors, checked."""
    allowed = ("kind", "mesh", "plate", "expected", "module_mm", "size_modules", "center", *DEFAULT_RENDER)
    _check_keys(source, allowed, "source")
    if ("mesh" in source) == ("plate" in source):
        raise InputError("[source] of kind 'render' needs exactly one of mesh = \"FILE\" and a [source.plate] table")
    src = {**DEFAULT_RENDER, **{k: v for k, v in source.items() if k in DEFAULT_RENDER}}
    validate_method(src["engine"], RENDER_ENGINES, "render engine")
    validate_method(src["material"], MATERIALS, "material")
    for key in ("n_rays", "spp", "supersample"):
        src[key] = check_positive_int(src[key], f"source.{key}")
    src["kind"] = "render"
    if "plate" in source:
        src["plate"] = plate = _plate_table(dict(source["plate"]))
        src["expected"] = str(plate["payload"])
    else:
        src.update(_mesh_source(source, base))
    allowed_factors = FACTORS if "plate" in source else tuple(RENDER_FACTORS)
    unknown = sorted(set(factors_in) - set(allowed_factors))
    if unknown:
        raise InputError(f"unknown factor(s) {', '.join(map(repr, unknown))}; a rendered study has: "
                         f"{', '.join(allowed_factors)}")
    return src, {k: _levels(k, v) for k, v in factors_in.items()}


def _plate_table(plate: dict) -> dict:
    """The ``[source.plate]`` table checked, with its defaults, version and size resolved."""
    _check_keys(plate, (*DEFAULT_PLATE, *PLATE_FACTORS), "source.plate")
    plate = {**DEFAULT_PLATE, **PLATE_FACTORS, **plate}
    for key in PLATE_FACTORS:
        plate[key] = _levels(f"source.plate.{key}", [plate[key]])[0]
    qz = plate["quiet_zone"]
    if isinstance(qz, bool) or not isinstance(qz, int) or qz < 0:
        raise InputError(f"source.plate.quiet_zone must be an integer >= 0 (modules), got {qz!r}")
    try:
        sym = encode(plate["payload"], version=plate["version"], ecc=plate["ecc"])  # PayloadError if too long
    except InputError as exc:  # "version must be in [1, 40]": say where in the protocol
        raise type(exc)(f"source.plate: {exc}") from None
    plate["version"] = sym.version
    plate["size"] = sym.size
    return plate


def _mesh_source(source: dict, base: Path) -> dict:
    """The mesh file, the code's text, module size, modules a side and centre of a mesh source."""
    mesh = (base / source["mesh"]).resolve()
    if not mesh.is_file():
        raise InputError(f"source mesh {mesh} does not exist; give a path relative to the protocol file")
    for key in ("expected", "module_mm", "size_modules"):
        if key not in source:
            raise InputError(f"[source] with a mesh needs {key} (the code's text, module size mm, modules a side)")
    center = source.get("center")
    return dict(mesh=str(mesh), expected=str(source["expected"]),
                module_mm=_levels("source.module_mm", [source["module_mm"]])[0],
                size_modules=check_positive_int(source["size_modules"], "source.size_modules"),
                center=None if center is None else tuple(as_vector(center, "source.center").tolist()))


def _photo_source(source: dict, base: Path, factors_in: dict) -> tuple[dict, dict]:
    """A ``kind = "photos"`` source (a folder and its manifest) and the factors its columns give."""
    _check_keys(source, ("kind", "folder", "manifest", "expected"), "source")
    folder = (base / str(source.get("folder", "."))).resolve()
    if not folder.is_dir():
        raise InputError(f"photo folder {folder} does not exist")
    if "manifest" not in source:
        raise InputError("[source] of kind 'photos' needs manifest = \"FILE.csv\" (columns file, expected, conditions)")
    manifest = (base / str(source["manifest"])).resolve()
    rows = _read_manifest(manifest, folder, source.get("expected"))
    if factors_in:
        raise InputError("a photo study takes its factors from the manifest's columns; remove [factors]")
    columns = [c for c in rows[0] if c not in ("file", "expected")]
    factors = {c: tuple(dict.fromkeys(r[c] for r in rows)) for c in columns}
    return {"kind": "photos", "folder": str(folder), "manifest": str(manifest), "rows": rows}, factors


def with_trials(protocol: Protocol, trials: int) -> Protocol:
    """The protocol with another number of trials per cell (a rendered study), checked.

    Raises
    ------
    InputError
        ``trials`` not an integer >= 1, a photo study (one trial a manifest row), or too many trials.
    """
    if protocol.source["kind"] == "photos":
        raise InputError("a photo study has one trial per manifest row; leave out trials")
    changed = replace(protocol, trials=check_positive_int(trials, "trials"))
    _check_size(changed)
    return changed


def _n_cells(protocol: Protocol) -> int:
    counts = [len(v) for v in protocol.factors.values()]
    if protocol.design == "grid":
        return math.prod(counts)
    return 1 + sum(c - 1 for c in counts)


def _check_size(protocol: Protocol) -> None:
    """Refuse a study too large to run: too many trials, or images too large or too coarse."""
    src = protocol.source
    if src["kind"] == "photos":
        n = len(src["rows"])
    else:
        n = _n_cells(protocol) * protocol.trials
    if n > MAX_TRIALS:
        raise InputError(f"this protocol holds {n} trials, more than {MAX_TRIALS}; lower study.trials or the "
                         "number of levels, or split it into several studies")
    if src["kind"] == "photos":
        return
    for levels in _cells(protocol):
        side, px_module = _image_side(src, {**RENDER_FACTORS, **levels})
        if side * src["supersample"] > MAX_IMAGE_PX:
            raise InputError(f"a trial at {_cell_key(levels) or 'the baseline'} renders {side} px a side x "
                             f"supersample {src['supersample']}, more than {MAX_IMAGE_PX}; lower px_per_module, "
                             "module_mm or supersample")
        if px_module < MIN_PX_PER_MODULE:
            raise InputError(f"a trial at {_cell_key(levels) or 'the baseline'} sees {px_module:.3g} px a module, "
                             f"fewer than {MIN_PX_PER_MODULE:g}; raise px_per_module")


def _read_manifest(manifest: Path, folder: Path, expected: str | None) -> list[dict]:
    """Rows of a photo manifest, checked: files exist, expected text known, condition columns usable."""
    if not manifest.is_file():
        raise InputError(f"manifest {manifest} does not exist")
    try:  # utf-8-sig: Excel's "CSV UTF-8" starts with a byte-order mark
        with manifest.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            rows = [dict(r) for r in reader]
            header = list(reader.fieldnames or [])
    except UnicodeDecodeError as exc:
        raise InputError(f"manifest {manifest} is not UTF-8 text (byte {exc.start}: {exc.reason}); "
                         "save it as CSV UTF-8") from None
    except csv.Error as exc:
        raise InputError(f"manifest {manifest} is not a CSV file ({exc})") from None
    _check_manifest_header(manifest, header)
    if not rows:
        images = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        what = "the folder holds no images either" if not images else f"the folder holds {len(images)} images"
        raise InputError(f"manifest {manifest} lists no photos ({what}); add a row per photo: file,expected,...")
    if "file" not in rows[0]:
        raise InputError(f"manifest {manifest} needs a 'file' column, got columns {list(rows[0])}")
    if expected is None and "expected" not in rows[0]:
        raise InputError(f"manifest {manifest} needs an 'expected' column, or set expected = \"TEXT\" in [source]")
    missing = [r["file"] for r in rows if not (folder / r["file"]).is_file()]
    if missing:
        shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise InputError(f"manifest {manifest} names {len(missing)} missing file(s) in {folder}: {shown}")
    for r in rows:
        if None in r or None in r.values():
            raise InputError(f"manifest {manifest}: the row of {r.get('file')!r} has {'more' if None in r else 'fewer'} "
                             "fields than the header; give every row one value a column")
        check_image_file(folder / r["file"])  # an unreadable photo is found now, not mid-study
        if expected is not None and not r.get("expected"):
            r["expected"] = expected
    return rows


def _check_manifest_header(manifest: Path, header: list[str]) -> None:
    """Condition columns must be named, once each, and not clash with the columns the study writes."""
    conditions = [c for c in header if c not in ("file", "expected")]
    if any(not c.strip() for c in conditions):
        raise InputError(f"manifest {manifest} has a column without a name; name every column in the header")
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise InputError(f"manifest {manifest} names column(s) {', '.join(map(repr, repeated))} more than once")
    clash = [c for c in conditions if c.strip().lower() in RESERVED_COLUMNS]
    if clash:
        raise InputError(f"manifest {manifest} has condition column(s) {', '.join(map(repr, clash))}, names the "
                         f"study's own columns take ({', '.join(RESERVED_COLUMNS)}); rename them, e.g. "
                         f"{clash[0]}_level")


# ----------------------------------------------------------------------------- trials
@dataclass(frozen=True)
class TrialSpec:
    """One trial: an image to make (or load) and decode; picklable for process pools and Dask.

    Attributes
    ----------
    trial_id : str
        Stable key: the conditions and the trial index (what resuming matches on).
    cell : str
        The conditions alone.
    trial : int
    seed : int
        Seed of the render's ray sets and noise.
    levels : dict
        Factor -> level of this trial.
    source : dict
        The protocol's source (render settings or the photo row).
    decoders : tuple of str
    validator : bool
    """

    trial_id: str
    cell: str
    trial: int
    seed: int
    levels: dict
    source: dict
    decoders: tuple
    validator: bool


def _cell_key(levels: Mapping) -> str:
    return "|".join(f"{k}={_level_text(v)}" for k, v in levels.items())


def _cells(protocol: Protocol) -> list[dict]:
    names = list(protocol.factors)
    if not names:
        return [{}]
    if protocol.design == "grid":
        return [dict(zip(names, combo)) for combo in itertools.product(*protocol.factors.values())]
    baseline = {k: v[0] for k, v in protocol.factors.items()}
    cells = [dict(baseline)]
    for k, levels in protocol.factors.items():
        for level in levels[1:]:
            cells.append({**baseline, k: level})
    return cells


def trial_specs(protocol: Protocol) -> list[TrialSpec]:
    """Every trial of a protocol, in a stable order.

    Returns
    -------
    list of TrialSpec
        Rendered: cells x ``trials``. Photos: one per manifest row.
    """
    src = {k: v for k, v in protocol.source.items() if k != "rows"}
    out = []
    if protocol.source["kind"] == "photos":
        seen: set[str] = set()
        for i, row in enumerate(protocol.source["rows"]):
            levels = {k: row[k] for k in protocol.factors}
            cell = _cell_key(levels)
            tid = f"{row['file']}|{cell}"
            if tid in seen:  # the same photo and conditions listed again: a trial of its own
                tid = f"{tid}|row={i}"
            seen.add(tid)
            out.append(TrialSpec(tid, cell, i, 0, levels, {**src, "file": row["file"], "expected": row["expected"]},
                                 protocol.decoders, protocol.validator))
        return out
    for levels in _cells(protocol):
        cell = _cell_key(levels)
        for t in range(protocol.trials):
            tid = f"{cell}|trial={t}" if cell else f"trial={t}"
            seed = (protocol.seed * 1_000_003 + zlib.crc32(tid.encode())) % (2**31)
            out.append(TrialSpec(tid, cell, t, seed, levels, src, protocol.decoders, protocol.validator))
    return out


@lru_cache(maxsize=8)
def _plate_mesh(payload: str, version: int, ecc: str, quiet_zone: int, module_mm: float, depth_mm: float):
    """A flat plate with the symbol's dark modules carved ``depth_mm`` deep (cached per process)."""
    sym = encode(payload, version=version, ecc=ecc)
    depths = np.where(sym.matrix, depth_mm, 0.0)
    mesh = module_pocket_plate(depths, module_mm, quiet_zone=quiet_zone)
    n = sym.size
    centre = ((n / 2 + quiet_zone) * module_mm, (n / 2 + quiet_zone) * module_mm, float(mesh.bounds[1, 2]))
    return mesh, centre, n


@lru_cache(maxsize=4)
def _mesh_file(path: str):
    return load_mesh(path)


def _image_side(src: Mapping, levels: Mapping) -> tuple[int, float]:
    """Pixels a side of a rendered trial's image, and pixels a module, at these levels.

    One camera for every module size: its pixels a mm are fixed at the plate's own module.
    """
    if "plate" in src:
        own_mm = float(src["plate"]["module_mm"])
        module_mm = float(levels.get("module_mm", own_mm))
        n = src["plate"]["size"]
    else:
        own_mm = module_mm = float(src["module_mm"])
        n = int(src["size_modules"])
    px_per_mm = float(levels["px_per_module"]) / own_mm
    return int(math.ceil((n + 2 * VIEW_MARGIN_MODULES) * module_mm * px_per_mm)), module_mm * px_per_mm


def render_trial_image(spec: TrialSpec) -> tuple[np.ndarray, str]:
    """The sRGB 8-bit image of a rendered trial and its expected text.

    The camera is orthographic, looks down -Z at the code's centre, tilted by
    ``tilt_deg``, with ``px_per_module`` pixels a module (of the plate's own module size:
    the camera does not move when the ``module_mm`` factor changes) and the symbol plus
    :data:`VIEW_MARGIN_MODULES` modules a side in view.

    Returns
    -------
    image : (H, W) uint8, sRGB-encoded
    expected : str
    """
    src, lv = spec.source, {**RENDER_FACTORS, **spec.levels}
    if "plate" in src:
        p = {**src["plate"], **{k: spec.levels[k] for k in PLATE_FACTORS if k in spec.levels}}
        mesh, centre, n = _plate_mesh(str(p["payload"]), int(p["version"]), str(p["ecc"]), int(p["quiet_zone"]),
                                      float(p["module_mm"]), float(p["depth_mm"]))
        module_mm = float(p["module_mm"])
    else:
        mesh = _mesh_file(src["mesh"])
        n, module_mm = int(src["size_modules"]), float(src["module_mm"])
        centre = src.get("center") or (*mesh.bounds.mean(axis=0)[:2], float(mesh.bounds[1, 2]))
    modules_in_view = n + 2 * VIEW_MARGIN_MODULES
    px, _ = _image_side(src, lv)
    extent = float(np.linalg.norm(mesh.extents))
    camera = Camera.view_along(centre, (0.0, 0.0, -1.0), distance=2.0 * extent + 10.0, tilt_deg=lv["tilt_deg"],
                               width_mm=modules_in_view * module_mm, resolution=(px, px))
    light = None
    if lv["light_irradiance"] > 0:
        el, az = math.radians(lv["light_elevation_deg"]), math.radians(lv["light_azimuth_deg"])
        light = DirectionalLight((math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
                                 irradiance=lv["light_irradiance"])
    result = render(mesh, camera, engine=src["engine"], material=src["material"], ambient=lv["ambient"], light=light,
                    supersample=src["supersample"], n_rays=src["n_rays"], spp=src["spp"],
                    noise_sigma=lv["noise_sigma"], blur_sigma_px=lv["blur_sigma_px"],
                    background=float(src["background"]), seed=spec.seed)
    return result.to_uint8(), src["expected"]


def run_trial(spec: TrialSpec) -> list[dict]:
    """Make (or load) one trial's image and decode it with every decoder of the study.

    Returns
    -------
    list of dict
        One row per decoder (and one for the validator when asked), with the
        :data:`TRIAL_COLUMNS` and one column per factor; ``attempt`` is ``original``
        for a decoder alone, ``DECODER/RETRY`` for the validator's successful attempt;
        ``error`` the decoder's exception when it raised on the image (for the
        validator, those of its attempts when it read nothing), empty for a plain miss.
    """
    if spec.source["kind"] == "photos":
        image = load_image(Path(spec.source["folder"]) / spec.source["file"])
        expected = spec.source["expected"]
    else:
        image, expected = render_trial_image(spec)
    base = {"trial_id": spec.trial_id, "cell": spec.cell, "trial": spec.trial, "seed": spec.seed, **spec.levels}
    rows = []
    for name, r in decode_all(image, spec.decoders).items():
        rows.append({**base, "decoder": name, "read": r.text is not None, "correct": r.text == expected,
                     "attempt": "original", "seconds": round(r.seconds, 5), "text": r.text or "",
                     "error": r.error or ""})
    if spec.validator:
        t0 = time.perf_counter()
        v = validate(image, expected=expected, decoders=spec.decoders, measure=False)
        errors = dict.fromkeys(f"{a.decoder}/{a.method}: {a.error}" for a in v.attempts if a.error)
        rows.append({**base, "decoder": VALIDATOR_LINE, "read": v.text is not None, "correct": bool(v),
                     "attempt": f"{v.read_by.decoder}/{v.read_by.method}" if v else "",
                     "seconds": round(time.perf_counter() - t0, 5), "text": v.text or "",
                     "error": "" if v else "; ".join(errors)})
    return rows


# ----------------------------------------------------------------------------- summary
def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``scipy.stats.binomtest``).

    Parameters
    ----------
    successes, n : int
        Successes out of ``n`` trials (n >= 1).
    confidence : float in (0, 1)
        Two-sided confidence level (default 95 %).

    Returns
    -------
    (low, high) : floats in [0, 1]
    """
    from scipy.stats import binomtest

    if isinstance(n, bool) or isinstance(successes, bool) or n < 1 or not 0 <= successes <= n:
        raise InputError(f"need 0 <= successes <= n and n >= 1, got {successes} of {n}")
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return max(0.0, float(ci.low)), min(1.0, float(ci.high))


def _as_bool(value: Any) -> bool:
    return value is True or str(value).lower() == "true"


def summarize(rows: list[dict], factors: Iterable[str], decoders: Iterable[str] | None = None) -> list[dict]:
    """Success rates per decoder, overall and per level of each factor.

    Parameters
    ----------
    rows : list of dict
        Trial rows (:func:`run_trial`, or read back from trials.csv).
    factors : iterable of str
        Factor columns.
    decoders : iterable of str, optional
        Order of the decoders in the output; default their order of appearance.

    Returns
    -------
    list of dict
        Keys factor ('all' for overall), level, decoder, n, correct, rate, ci_low, ci_high.
    """
    out = []
    seen = list(dict.fromkeys(r["decoder"] for r in rows))
    decoders = [d for d in (decoders or ()) if d in seen] + [d for d in seen if d not in (decoders or ())]
    groups: dict[tuple, list[int]] = {}
    for r in rows:
        ok = int(_as_bool(r["correct"]))
        keys = [("all", "")] + [(f, str(r[f])) for f in factors]
        for f, level in keys:
            g = groups.setdefault((f, level, r["decoder"]), [0, 0])
            g[0] += ok
            g[1] += 1
    for (f, level, decoder), (k, n) in sorted(
        groups.items(), key=lambda kv: (kv[0][0] != "all", kv[0][0], _sort_level(kv[0][1]), decoders.index(kv[0][2]))
    ):
        lo, hi = wilson_interval(k, n)
        out.append({"factor": f, "level": level, "decoder": decoder, "n": n, "correct": k,
                    "rate": round(k / n, 4), "ci_low": round(lo, 4), "ci_high": round(hi, 4)})
    return out


def _sort_level(level: str):
    try:
        return (0, float(level), "")
    except ValueError:
        return (1, 0.0, level)


# ----------------------------------------------------------------------------- outputs
#: Files run_study writes in its output folder (besides plots/FACTOR.png).
OUTPUT_FILES = ("trials.csv", "summary.csv", "report.html", "study.json")


def _input_files(protocol: Protocol) -> list[Path]:
    """Every file a study reads: the protocol, the mesh, the manifest and each photo."""
    src = protocol.source
    files = [Path(p) for p in (protocol.path, src.get("manifest"), src.get("mesh")) if p]
    if src["kind"] == "photos":
        files += [Path(src["folder"]) / r["file"] for r in src["rows"]]
    return files


def _check_not_inputs(protocol: Protocol, out: Path, plots: Iterable[str]) -> None:
    """Refuse an output folder where an output (a table, the report, a plot) would replace an input."""
    inputs = _input_files(protocol)
    for name in (*OUTPUT_FILES, *plots):
        check_not_input(out / name, inputs)


def _sha256(path: str | Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


#: Source entries that are paths: recorded, but a study folder moved with its inputs still resumes.
_PATH_KEYS = ("mesh", "folder", "manifest")


def protocol_record(protocol: Protocol) -> dict:
    """The protocol as run, JSON-ready: every setting, the file's text, and the inputs' content hashes.

    Returns
    -------
    dict
        ``name``, ``trials``, ``seed``, ``decoders``, ``validator``, ``design``,
        ``factors`` (factor -> levels), ``source`` (the checked ``[source]`` with, for a
        mesh, ``mesh_sha256``; for photos, the manifest's ``rows`` and ``photo_sha256``,
        file -> hash), ``path`` and ``text`` (the protocol file and its content; None for
        a protocol not read from a file).
    """
    src = dict(protocol.source)
    if "mesh" in src:
        src["mesh_sha256"] = _sha256(src["mesh"])
    if src["kind"] == "photos":
        src["photo_sha256"] = {r["file"]: _sha256(Path(src["folder"]) / r["file"]) for r in src["rows"]}
    record = {"name": protocol.name, "trials": protocol.trials, "seed": protocol.seed,
              "decoders": list(protocol.decoders), "validator": protocol.validator, "design": protocol.design,
              "factors": {k: list(v) for k, v in protocol.factors.items()}, "source": src,
              "path": protocol.path, "text": protocol.text}
    return json.loads(json.dumps(record))  # tuples as lists: as read back from study.json


def _resume_key(record: Mapping) -> dict:
    """What must be equal for a study folder to be resumed (:data:`RESUMABLE_CHANGES` may differ)."""
    key = {k: v for k, v in record.items() if k not in ("path", "text", *RESUMABLE_CHANGES)}
    key["source"] = {k: v for k, v in dict(record.get("source") or {}).items() if k not in _PATH_KEYS}
    return key


def _differences(before: Any, now: Any, where: str = "") -> list[str]:
    """Where two JSON-like values differ, as 'key old -> new' lines (nested keys joined by dots)."""
    if isinstance(before, dict) and isinstance(now, dict):
        out = []
        for k in dict.fromkeys([*before, *now]):
            out += _differences(before.get(k), now.get(k), f"{where}.{k}" if where else str(k))
        return out
    if before == now:
        return []
    shown = [repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..." for v in (before, now)]
    return [f"{where or 'protocol'} {shown[0]} -> {shown[1]}"]


def _check_same_protocol(out: Path, record: Mapping) -> None:
    """Refuse to resume a study folder whose trials were made by another protocol.

    Raises
    ------
    InputError
        trials.csv is there but study.json is missing, unreadable, or records another protocol.
    """
    study_json = out / "study.json"
    try:
        stored = json.loads(study_json.read_text(encoding="utf-8"))["protocol"]
        if isinstance(stored, str) or stored is None:
            raise InputError(f"{study_json} names its protocol only by path (an older shadowqr wrote it), so its "
                             "trials cannot be matched to this protocol; use another --out folder")
        if not isinstance(stored, dict):
            raise TypeError("protocol is not a table")
    except FileNotFoundError:
        raise InputError(f"{out} holds a trials.csv but no study.json saying which protocol made it; "
                         "use another --out folder") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise InputError(f"{study_json} is not a study record ({type(exc).__name__}: {exc}); "
                         "use another --out folder") from None
    changed = _differences(_resume_key(stored), _resume_key(record))
    if changed:
        shown = "; ".join(changed[:4]) + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
        raise InputError(f"{out} holds the trials of another protocol ({shown}); use another --out folder "
                         f"(only {', '.join(RESUMABLE_CHANGES)} may change when a study is resumed)")


def _decoder_versions(decoders: Iterable[str]) -> dict[str, str | None]:
    """The library behind each decoder, with its version (None where it is not installed)."""
    from importlib import metadata

    def zbar() -> str:
        import ctypes

        from pyzbar import zbar_library

        lib, _ = zbar_library.load()
        v = [ctypes.c_uint() for _ in range(3)]
        lib.zbar_version(*map(ctypes.byref, v))
        return f"libzbar {'.'.join(str(x.value) for x in v)} (pyzbar {metadata.version('pyzbar')})"

    def opencv() -> str:
        import cv2

        return f"OpenCV {cv2.__version__}"

    which = {"zxing-cpp": lambda: f"zxing-cpp {metadata.version('zxing-cpp')}", "zbar": zbar}
    out = {}
    for name in decoders:
        try:
            out[name] = which.get(name, opencv)()
        except Exception:  # noqa: BLE001 - a decoder library that cannot say its version is recorded as None
            out[name] = None
    return out


def _made_with(protocol: Protocol) -> dict:
    """Software, decoders and machine of this run (what study.json and the report record)."""
    return {"software": software_versions(), "decoders": _decoder_versions(protocol.decoders), "machine": machine()}


def _plot_names(factors: Iterable[str]) -> dict[str, str]:
    """plots/FACTOR.png for each factor: a name safe as a file name, one file a factor.

    A factor (a manifest column, for photos) that is not already a safe name gets the safe
    form plus a short hash of the original, so ``a b`` and ``a_b`` never share a plot; names
    that differ only in case are told apart too (one file on macOS and Windows).
    """
    out: dict[str, str] = {}
    taken: set[str] = set()
    for factor in factors:
        stem = re.sub(r"[^A-Za-z0-9._-]", "_", factor).lstrip(".") or "factor"
        if stem != factor:
            stem = f"{stem}-{zlib.crc32(factor.encode('utf-8')):08x}"
        name, k = stem, 2
        while name.lower() in taken:
            name, k = f"{stem}-{k}", k + 1
        taken.add(name.lower())
        out[factor] = f"plots/{name}.png"
    return out


def _csv_text(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _read_trials(path: Path) -> list[dict]:
    """The rows of a study folder's trials.csv ([] when there is none)."""
    if not path.is_file():
        return []
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = [dict(r) for r in csv.DictReader(fh)]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path} is not a trials.csv a study wrote ({type(exc).__name__}: {exc}); "
                         "use another --out folder, or remove it") from None
    if any(None in r or None in r.values() for r in rows):
        raise InputError(f"{path} has rows whose fields do not match its header; use another --out folder, "
                         "or remove it")
    return rows


def _plot(summary: list[dict], factor: str, title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in summary if r["factor"] == factor]
    decoders = list(dict.fromkeys(r["decoder"] for r in rows))
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=100)
    numeric = all(_sort_level(r["level"])[0] == 0 for r in rows)
    levels = sorted(dict.fromkeys(r["level"] for r in rows), key=_sort_level)
    positions = [float(lv) for lv in levels] if numeric else list(range(len(levels)))
    for i, d in enumerate(decoders):
        pts = {r["level"]: r for r in rows if r["decoder"] == d}
        shift = _dodge(positions, i, len(decoders))  # side by side, so no interval hides another
        xs = [x + shift for x, lv in zip(positions, levels) if lv in pts]
        ys = [pts[lv]["rate"] for lv in levels if lv in pts]
        lo = [pts[lv]["rate"] - pts[lv]["ci_low"] for lv in levels if lv in pts]
        hi = [pts[lv]["ci_high"] - pts[lv]["rate"] for lv in levels if lv in pts]
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=d,
                    linestyle="--" if d == VALIDATOR_LINE else "-")
    if not numeric:
        ax.set_xticks(range(len(levels)), levels)
    ax.set_xlabel(factor)
    ax.set_ylabel("success rate (95 % Wilson interval)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


#: Share of the narrowest gap between levels that the decoders' points spread over.
DODGE_SHARE = 0.5


def _dodge(positions: list[float], index: int, count: int) -> float:
    """Offset along x of decoder ``index`` of ``count``: centred on the level, within DODGE_SHARE of a gap."""
    if count < 2:
        return 0.0
    gaps = [b - a for a, b in zip(positions, positions[1:]) if b > a]
    width = DODGE_SHARE * (min(gaps) if gaps else 1.0)
    return (index / (count - 1) - 0.5) * width


def _report_html(protocol: Protocol, summary: list[dict], plots: dict[str, str], record: Mapping) -> str:
    """report.html: the rates, one plot a factor, and how the study was made (record: study.json)."""
    esc = html.escape
    overall = [r for r in summary if r["factor"] == "all"]
    lines = [
        "<!doctype html>", "<html><head><meta charset='utf-8'>",
        f"<title>{esc(protocol.name)}: decode-rate study</title>",
        "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#eee}"
        "pre{background:#f6f6f6;padding:0.5em;overflow-x:auto}</style></head><body>",
        f"<h1>{esc(protocol.name)}</h1>",
        f"<p>Protocol {esc(protocol.path or '(not from a file)')}; source: {esc(protocol.source['kind'])}; "
        f"design {esc(protocol.design)}; {record['trials']} trials ({record['run']} run now, {record['skipped']} "
        f"resumed); seed {protocol.seed}; this run {record['seconds']:.1f} s, {esc(record['started_utc'])} to "
        f"{esc(record['finished_utc'] or '')}.</p>",
        "<h2>Success rate per decoder</h2><table><tr><th>decoder</th><th>n</th><th>correct</th><th>rate</th>"
        f"<th>{CONFIDENCE:.0%} Wilson interval</th></tr>",
    ]
    for r in overall:
        lines.append(f"<tr><td>{esc(r['decoder'])}</td><td>{r['n']}</td><td>{r['correct']}</td><td>{r['rate']:.3f}</td>"
                     f"<td>{r['ci_low']:.3f}-{r['ci_high']:.3f}</td></tr>")
    lines.append("</table>")
    for factor, rel in plots.items():
        lines.append(f"<h2>{esc(factor)}</h2><img src='{esc(rel)}' alt='success rate against {esc(factor)}'>")
    lines.append("<h2>All rates</h2><table><tr><th>factor</th><th>level</th><th>decoder</th><th>n</th><th>rate</th>"
                 f"<th>{CONFIDENCE:.0%} CI</th></tr>")
    for r in summary:
        if r["factor"] == "all":
            continue
        lines.append(f"<tr><td>{esc(r['factor'])}</td><td>{esc(r['level'])}</td><td>{esc(r['decoder'])}</td>"
                     f"<td>{r['n']}</td><td>{r['rate']:.3f}</td><td>{r['ci_low']:.3f}-{r['ci_high']:.3f}</td></tr>")
    lines.append("</table>")
    lines += _made_with_html(record)
    lines.append("</body></html>")
    return "\n".join(lines) + "\n"


def _made_with_html(record: Mapping) -> list[str]:
    """The report's record of software, decoders, machine and the protocol as run."""
    esc = html.escape
    lines = ["<h2>How this study was made</h2><table><tr><th>software</th><th>version</th></tr>"]
    for name, version in record["software"].items():
        if version is not None:
            lines.append(f"<tr><td>{esc(name)}</td><td>{esc(version)}</td></tr>")
    for name, version in record["decoders"].items():
        lines.append(f"<tr><td>decoder {esc(name)}</td><td>{esc(version or 'unknown')}</td></tr>")
    lines.append("</table><table><tr><th>machine</th><th></th></tr>")
    for key, value in record["machine"].items():
        lines.append(f"<tr><td>{esc(key)}</td><td>{esc(str(value))}</td></tr>")
    runner = record["runner"]
    where = f"Dask scheduler {runner['dask']}" if runner["dask"] else f"{runner['workers'] or 'all'} local worker(s)"
    lines.append(f"</table><p>Trials ran on {esc(where)}.</p>")
    protocol = record["protocol"]
    if protocol["text"] is not None:
        lines.append(f"<h3>Protocol as run ({esc(protocol['path'] or '')})</h3>")
        in_file = tomllib.loads(protocol["text"]).get("study", {}).get("trials", 1)
        if in_file != protocol["trials"]:
            lines.append(f"<p>Run with {protocol['trials']} trial(s) a cell instead of the file's {esc(str(in_file))}.</p>")
        lines.append(f"<pre>{esc(protocol['text'])}</pre>")
    else:
        shown = {k: v for k, v in protocol.items() if k not in ("path", "text")}
        lines.append(f"<h3>Protocol as run</h3><pre>{esc(json.dumps(shown, indent=2))}</pre>")
    return lines


@dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` did and wrote.

    Attributes
    ----------
    out : str
        Output folder.
    trials_csv, summary_csv, report_html : str
        Paths written.
    plots : tuple of str
        One PNG per factor with more than one level.
    n_trials : int
        Trials in the protocol.
    n_run, n_skipped : int
        Trials run now, and trials found already done in trials.csv (resume).
    seconds : float
    summary : tuple of dict
        The rows of summary.csv.
    study_json : str
        The record of the run: protocol as run, software, decoders, machine, times.
    """

    out: str
    trials_csv: str
    summary_csv: str
    report_html: str
    plots: tuple
    n_trials: int
    n_run: int
    n_skipped: int
    seconds: float
    summary: tuple = field(repr=False, default=())
    study_json: str = ""

    def rate(self, decoder: str, factor: str = "all", level: Any = "") -> float:
        """Success rate of ``decoder`` (overall, or at one level of a factor)."""
        key = "" if factor == "all" else _level_text(level)
        for r in self.summary:
            if r["factor"] == factor and r["decoder"] == decoder and (factor == "all" or r["level"] in (key, str(level))):
                return float(r["rate"])
        raise InputError(f"no rate for decoder {decoder!r} at {factor}={level!r}")


def run_study(
    protocol: Protocol,
    out: str | Path,
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
) -> StudyResult:
    """Run every trial of a protocol not yet done, then write the CSVs, plots, record and report.

    Parameters
    ----------
    protocol : Protocol
    out : path
        Output folder (created); its trials.csv, if any, is resumed when its study.json
        records the same protocol (all but :data:`RESUMABLE_CHANGES`).
    workers : int >= 1, optional
        Local worker processes; default the CPU count; 1 runs in this process.
        Ignored with ``dask_address``.
    dask_address : str, optional
        A Dask scheduler (``tcp://host:port``, or the address of a LocalCluster):
        trials are mapped over its workers with ``distributed.Client``.
    progress : bool
        Show a tqdm progress bar (on stderr).

    Returns
    -------
    StudyResult

    Raises
    ------
    InputError
        ``out`` is a file, an output would replace an input, or ``out`` holds the trials of
        another protocol (or a trials.csv this tool did not write).
    """
    start, started_utc = time.perf_counter(), utc_now()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder for the study's outputs")
    if workers is not None:
        check_positive_int(workers, "workers")  # before study.json and trials.csv are written
    factor_cols = list(protocol.factors)
    plot_names = {f: rel for f, rel in _plot_names(factor_cols).items() if len(protocol.factors[f]) > 1}
    _check_not_inputs(protocol, out, plot_names.values())
    if "mesh" in protocol.source:
        _mesh_file(protocol.source["mesh"])  # a mesh that cannot be loaded is found before any trial
    record = protocol_record(protocol)
    trials_path = out / "trials.csv"
    specs = trial_specs(protocol)
    columns = [*TRIAL_COLUMNS[:4], *factor_cols, *TRIAL_COLUMNS[4:]]
    rows, todo = _resumed(protocol, out, specs, columns, record)
    skipped = len(specs) - len(todo)
    study_record = partial(_study_record, protocol, record, started_utc, {"workers": workers, "dask": dask_address},
                           _made_with(protocol), len(specs), len(todo), skipped)
    if dask_address is not None and todo:
        check_dask_scheduler(dask_address)  # before anything is written
    if not trials_path.is_file():
        # a new study's record comes first: an interrupted run is resumed against it (a resumed
        # folder's study.json already records this protocol, and stays until the new one is complete)
        atomic_write_json(out / "study.json", study_record(False, time.perf_counter() - start))
    _run_trials(protocol, todo, rows, columns, trials_path, workers=workers, dask_address=dask_address,
                progress=progress)

    order = {s.trial_id: i for i, s in enumerate(specs)}
    line_order = [*protocol.decoders, VALIDATOR_LINE]
    rank = {d: i for i, d in enumerate(line_order)}
    rows.sort(key=lambda r: (order.get(r["trial_id"], len(order)), rank.get(r["decoder"], len(rank))))
    atomic_write_text(trials_path, _csv_text(rows, columns))
    summary = summarize(rows, factor_cols, line_order)
    summary_path = atomic_write_text(out / "summary.csv", _csv_text(summary, list(summary[0]) if summary else ["factor"]))
    for f, rel in plot_names.items():
        atomic_write_bytes(out / rel, _plot(summary, f, f"{protocol.name}: success rate against {f}"))
    seconds = time.perf_counter() - start
    final = study_record(True, seconds)
    report = atomic_write_text(out / "report.html", _report_html(protocol, summary, plot_names, final))
    study_json = atomic_write_json(out / "study.json", final)
    return StudyResult(out=str(out), trials_csv=str(trials_path), summary_csv=str(summary_path),
                       report_html=str(report), plots=tuple(str(out / p) for p in plot_names.values()),
                       n_trials=len(specs), n_run=len(todo), n_skipped=skipped, seconds=seconds,
                       summary=tuple(summary), study_json=str(study_json))


def _resumed(protocol: Protocol, out: Path, specs: list, columns: list[str], record: dict):
    """The rows of ``out``'s trials.csv whose trials finished (every decoder line there) and the
    specs still to run; InputError where the folder holds another protocol's trials."""
    trials_path = out / "trials.csv"
    rows = _read_trials(trials_path)
    if trials_path.is_file():
        _check_same_protocol(out, record)
    if rows and set(columns) - set(rows[0]):
        raise InputError(f"{trials_path} has columns {list(rows[0])}, not this protocol's {columns}; "
                         "use another --out folder or remove it")
    lines_needed = {*protocol.decoders, *([VALIDATOR_LINE] if protocol.validator else [])}
    seeds = {s.trial_id: str(s.seed) for s in specs}
    foreign = [r for r in rows if seeds.get(r["trial_id"]) != r["seed"] or r["decoder"] not in lines_needed]
    if foreign:
        r = foreign[0]
        raise InputError(f"{trials_path} holds {len(foreign)} row(s) this protocol would not write (e.g. trial "
                         f"{r['trial_id']!r}, seed {r['seed']}, decoder {r['decoder']!r}): it comes from another "
                         "protocol (other levels, seed or decoders); use another --out folder")
    lines: dict[str, set] = {}
    for r in rows:
        lines.setdefault(r["trial_id"], set()).add(r["decoder"])
    done = {tid for tid, seen in lines.items() if seen >= lines_needed}
    rows = [r for r in rows if r["trial_id"] in done]  # a trial cut short is run again
    return rows, [s for s in specs if s.trial_id not in done]


def _study_record(protocol: Protocol, record: dict, started_utc: str, runner: dict, made_with: dict, n_trials: int,
                  n_run: int, skipped: int, complete: bool, seconds: float) -> dict:
    """study.json: the run (complete or not, how long, where) and the protocol as run."""
    return stamp({"schema_version": STUDY_SCHEMA_VERSION, "name": protocol.name, "complete": complete,
                  "trials": n_trials, "run": n_run, "skipped": skipped, "seconds": round(seconds, 3),
                  "started_utc": started_utc, "finished_utc": utc_now() if complete else None, "runner": runner,
                  **made_with, "protocol": record})


def _run_trials(protocol: Protocol, todo: list, rows: list[dict], columns: list[str], trials_path: Path, *,
                workers, dask_address, progress: bool) -> None:
    """Run ``todo``, appending each result's rows to ``rows`` and writing trials.csv every
    :data:`CHECKPOINT_SECONDS` and at the end, also when interrupted."""
    factor_cols = list(protocol.factors)
    last_write = time.perf_counter()

    def checkpoint(force: bool = False) -> None:
        nonlocal last_write
        if force or time.perf_counter() - last_write > CHECKPOINT_SECONDS:
            atomic_write_text(trials_path, _csv_text(rows, columns))
            last_write = time.perf_counter()

    def collect(result: list[dict]) -> None:
        for r in result:
            rows.append({k: _level_text(v) if k in factor_cols else v for k, v in r.items()})
        checkpoint()

    try:
        run_tasks(run_trial, todo, workers=workers, dask_address=dask_address, progress=progress,
                  desc=protocol.name, unit="trial", on_result=collect)
    finally:
        checkpoint(force=True)  # what finished is kept, even on an interrupt
