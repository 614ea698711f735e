"""Validate photos or renders of QR codes: decode with retries, measure and grade.

Each IMAGE is decoded by every available decoder, retried on transformed images
(contrast, binarizations, scales, inversion, rectification) when none reads it, then
located, sampled on a local module grid and graded (ISO/IEC 15415, with ISO/IEC 29158
cell contrast and modulation beside it). One line per image (files of a folder in
natural order: 2.png before 10.png), then a summary line; exit 0 when every image
decodes (to its expected text when one is given), 1 otherwise.

Expected text: ``--expect TEXT`` for every image, ``--expect-beside`` for a ``NAME.txt``
beside each image (UTF-8, read as is: line ends kept), or ``--expect-from CSV`` with
columns ``image`` and ``expected`` (image paths relative to the CSV's folder).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from collections import Counter
from pathlib import Path

from sim.files import IMAGE_SUFFIXES, atomic_write_bytes, check_not_input, check_writable_folder, png_bytes
from protocols.validate import (
    DEFAULT_GRAY,
    DEFAULT_RETRIES,
    DEFAULT_THRESHOLD,
    GRADE_LETTERS,
    GRAY_SPACES,
    MAX_IMAGE_PIXELS,
    THRESHOLDS,
    MeasurementConditions,
    Validation,
    annotate,
    check_image_file,
    load_image,
    validate,
)
from sim.errors import InputError
from sim.versions import software_versions, stamp

__all__ = ["add_arguments", "run", "ANNOTATION_SUFFIX", "IMAGE_SUFFIXES", "TEXT_PREVIEW_CHARS"]

#: Suffix of the annotated PNG written for each image under --annotate DIR.
ANNOTATION_SUFFIX = ".annotated.png"
#: Characters of a decoded text shown on an image's line (the JSON holds it whole).
TEXT_PREVIEW_CHARS = 60


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE",
                        help="photos or renders (PNG, JPEG, TIFF), or folders of them")
    expect = parser.add_mutually_exclusive_group()
    expect.add_argument("--expect", default=None, metavar="TEXT",
                        help="the text every image should decode to (default: any text)")
    expect.add_argument("--expect-beside", action="store_true",
                        help="each image's expected text is in NAME.txt beside it (UTF-8)")
    expect.add_argument("--expect-from", default=None, metavar="CSV",
                        help="a CSV with columns image,expected (paths relative to the CSV's folder) (default: none)")
    parser.add_argument("--json", action="store_true",
                        help="print a JSON list, one record per image with the tool and decoder versions "
                             "(instead of the lines and the summary)")
    parser.add_argument("--annotate", default=None, metavar="DIR",
                        help=f"write the measured symbol with its modules classified and a legend to "
                             f"DIR/NAME{ANNOTATION_SUFFIX} (default: none written)")
    parser.add_argument("--decoders", default=None, metavar="A,B",
                        help="decoders to use, comma-separated (default: every available one)")
    parser.add_argument("--no-retries", action="store_true", help="decode the images as given only")
    parser.add_argument("--gray", choices=GRAY_SPACES, default=DEFAULT_GRAY,
                        help=f"measure linear reflectance (ISO) or the stored sRGB values (default {DEFAULT_GRAY})")
    parser.add_argument("--threshold", choices=THRESHOLDS, default=DEFAULT_THRESHOLD,
                        help="grade modulation against each module's local threshold, as decoders read, or "
                             f"the global one of ISO/IEC 15415's reference decode (default {DEFAULT_THRESHOLD}; "
                             "both are reported)")
    parser.add_argument("--lighting", default=None, metavar="TEXT",
                        help="the lighting the images were taken under, kept in the results (default: not recorded)")
    parser.add_argument("--aperture", type=int, default=None, metavar="N",
                        help="measuring aperture reference number (thousandths of an inch, e.g. 5), for the "
                             "grade notation (default: unknown)")
    parser.add_argument("--wavelength", default=None, metavar="NM|W",
                        help="light's peak wavelength in nm, or W for white light (default: unknown)")
    parser.add_argument("--angle", type=float, default=None, metavar="DEG",
                        help="lighting angle, degrees from the symbol plane (default: unknown)")
    parser.add_argument("--max-pixels", type=int, default=MAX_IMAGE_PIXELS, metavar="N",
                        help=f"refuse images of more pixels than N (default {MAX_IMAGE_PIXELS})")


def _natural_key(path: Path) -> list:
    """Sort key: digit runs compared as numbers (2.png before 10.png)."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def _expand(items: list[str]) -> list[Path]:
    """Image paths, a folder standing for the images in it (natural order)."""
    out = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
                           key=_natural_key)
            if not found:
                raise InputError(f"folder {path} holds no images ({', '.join(IMAGE_SUFFIXES)}); pass image files")
            out += found
        else:
            out.append(path)
    return out


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise InputError(f"cannot read {what} {path} ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"{what} {path} is not UTF-8 text; save it as UTF-8") from None


def _expected_texts(args, paths: list[Path]) -> list[str | None]:
    """The expected text of each image, from --expect, --expect-beside or --expect-from."""
    if args.expect_beside:
        missing = [p for p in paths if not p.with_suffix(".txt").is_file()]
        if missing:
            raise InputError(f"--expect-beside: {missing[0].with_suffix('.txt')} does not exist "
                             f"({len(missing)} image(s) without their .txt); write one beside each image")
        return [_read_text(p.with_suffix(".txt"), "expected text") for p in paths]
    if args.expect_from is not None:
        manifest = Path(args.expect_from)
        reader = csv.DictReader(_read_text(manifest, "manifest").splitlines(keepends=True))
        try:
            rows = list(reader)
        except csv.Error as exc:
            raise InputError(f"--expect-from {manifest} is not a CSV file ({exc}); write a header image,expected "
                             "and one row per image") from None
        if not {"image", "expected"} <= set(reader.fieldnames or ()):
            raise InputError(f"--expect-from {manifest} needs a header with columns image,expected, got "
                             f"{list(reader.fieldnames or ())}")
        if not rows:
            raise InputError(f"--expect-from {manifest} has a header but no rows; add one row image,expected per image")
        table, first = {}, {}
        for i, row in enumerate(rows, start=1):  # rows after the header (a quoted text may span lines)
            if not row["image"] or row["expected"] is None:
                raise InputError(f"--expect-from {manifest}, row {i}: a row needs an image and its expected "
                                 "text (image,expected; quote a text that holds a comma)")
            key = (manifest.parent / row["image"]).resolve()
            if key in first:  # two expectations for one image: which is meant cannot be told
                raise InputError(f"--expect-from {manifest}, row {i}: {row['image']} is listed again (first in "
                                 f"row {first[key]}); give each image one row")
            first[key] = i
            table[key] = row["expected"]
            table.setdefault(Path(row["image"]).resolve(), row["expected"])
        missing = [p for p in paths if p.resolve() not in table]
        if missing:
            raise InputError(f"--expect-from {manifest} has no row for {missing[0]} ({len(missing)} image(s) "
                             "missing); add them or leave the images out")
        return [table[p.resolve()] for p in paths]
    return [args.expect] * len(paths)


def _annotation_names(paths: list[Path]) -> list[str]:
    """One distinct output stem per image: the file stem, with parent folders prefixed where stems collide."""
    names = [p.stem for p in paths]
    for depth in range(1, max(len(p.parts) for p in paths)):
        counts = Counter(names)
        if all(counts[n] == 1 for n in names):
            break
        names = [("-".join(p.parent.parts[-depth:] + (p.stem,)) if counts[n] > 1 else n).replace("/", "-")
                 for p, n in zip(paths, names)]
    taken: set[str] = set()
    out = []
    for n in names:  # anything still shared (the same file twice): numbered, never reusing a name
        name, k = n, 2
        while name in taken:
            name, k = f"{n}-{k}", k + 1
        taken.add(name)
        out.append(name)
    return out


def _quoted(text: str | None) -> str:
    """The text as a closed Python literal, shortened inside the quotes."""
    if text is None:
        return "None"
    if len(text) > TEXT_PREVIEW_CHARS:
        return repr(text[:TEXT_PREVIEW_CHARS]) + f"... ({len(text)} chars)"
    return repr(text)


def _line(v: Validation) -> str:
    if v.read_by is not None:
        head = f"read by {v.read_by.decoder} ({v.read_by.method}) {_quoted(v.text)}"
    elif v.text is not None:
        head = f"NOT MATCHED: read {_quoted(v.text)}, expected {_quoted(v.expected)}"
    else:
        head = "NOT READ"
    if v.version is None or v.grades is None:
        return f"{head}; grade {v.grade} ({v.notation}); {v.message}"
    g = v.grades
    p = g.parameters
    parts = [
        f"V{v.version}-{v.ecc} mask {v.mask}{' mirrored' if v.mirrored else ''} {v.symbology_identifier or ''}".rstrip(),
        f"grade {v.grade} {v.notation}",
        f"SC {g.sc:.3f} {p['symbol_contrast']}",
        f"MOD {p['modulation']}",
        f"RM {p.get('reflectance_margin', '-')}",
        f"FPD {p['fixed_pattern_damage']}",
        f"QZ {p.get('quiet_zone', '-')}",
        f"AN {p.get('axial_nonuniformity', '-')}",
        f"GN {p.get('grid_nonuniformity', '-')}",
        f"UEC {g.uec:.2f} {p['unused_error_correction']}" if g.uec is not None else "UEC -",
        f"CC(29158) {g.cell_contrast:.3f} {g.cell_contrast_grade}, CM {g.cell_modulation_grade}",
    ]
    if v.n_wrong_modules is not None:
        parts.append(f"{v.n_wrong_modules} modules wrong")
    line = f"{head}; " + ", ".join(parts)
    if g.limited_by and v.grade != "A":
        line += f"; limited by {', '.join(g.limited_by)}"
    return line


def _summary(results: list[Validation]) -> dict:
    expected = [v for v in results if v.expected is not None]
    grades = Counter(v.grade for v in results)
    return {
        "images": len(results),
        "read": sum(v.text is not None for v in results),
        "matched": sum(bool(v) for v in expected) if expected else None,
        "expected": len(expected),
        "grades": {letter: grades.get(letter, 0) for letter in GRADE_LETTERS},
    }


def _summary_line(s: dict) -> str:
    matched = "" if s["matched"] is None else f", {s['matched']} of {s['expected']} matched their expected text"
    hist = " ".join(f"{k} {n}" for k, n in s["grades"].items())
    return f"{s['images']} image(s): {s['read']} read{matched}; grades {hist}"


def _stamp(record: dict) -> dict:
    """A JSON record with ``schema_version``, ``shadowqr_version`` first and ``software`` (decoder versions)."""
    return {**stamp(record), "software": software_versions()}


def run(args: argparse.Namespace) -> int:
    decoders = None
    if args.decoders is not None:
        decoders = [d.strip() for d in args.decoders.split(",") if d.strip()]
        if not decoders:
            raise InputError("--decoders needs at least one decoder name")
    if args.max_pixels < 1:
        raise InputError(f"--max-pixels must be at least 1, got {args.max_pixels}")
    conditions = MeasurementConditions(args.aperture, args.wavelength, args.angle)
    paths = _expand(args.images)
    for p in paths:  # every input checked before any work; pixels are read one image at a time
        check_image_file(p, max_pixels=args.max_pixels)
    texts = _expected_texts(args, paths)
    out_dir = None if args.annotate is None else Path(args.annotate)
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--annotate {out_dir} is a file; give a folder")
    if out_dir is not None:
        check_writable_folder(out_dir)  # before the first image is validated
    names = _annotation_names(paths)
    results, records = [], []
    for path, expected, name in zip(paths, texts, names):
        v = validate(load_image(path, max_pixels=args.max_pixels), expected=expected, decoders=decoders,
                     retries=() if args.no_retries else DEFAULT_RETRIES, gray=args.gray, lighting=args.lighting,
                     conditions=conditions, threshold=args.threshold, source=str(path))
        record = v.to_dict()
        if out_dir is not None:
            picture = annotate(v)
            record["annotation"] = None
            if picture is not None:
                target = out_dir / (name + ANNOTATION_SUFFIX)
                check_not_input(target, [str(p) for p in paths])
                atomic_write_bytes(target, png_bytes(picture))
                record["annotation"] = str(target)
        results.append(v)
        records.append(record)
        if not args.json:
            sys.stdout.write(f"{path}: {_line(v)}\n")
    if args.json:
        sys.stdout.write(json.dumps([_stamp(r) for r in records], indent=2, ensure_ascii=False) + "\n")
    else:
        sys.stdout.write(_summary_line(_summary(results)) + "\n")
    return 0 if all(bool(v) for v in results) else 1
