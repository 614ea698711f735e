"""Validate photos or renders of QR codes: decode with retries, measure and grade.

Each IMAGE is decoded by every available decoder, retried on transformed images
(contrast, binarizations, scales, inversion, rectification) when none reads it, then
located, rectified and graded (ISO/IEC 15415-style grades, ISO/IEC 29158 cell
contrast). One result per image; exit 0 when every image decodes (to --expect when
given), 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


from carve.files import atomic_write_bytes, check_not_input, png_bytes
from protocols.validate import (
    DEFAULT_GRAY,
    DEFAULT_RETRIES,
    GRAY_SPACES,
    Validation,
    annotate,
    check_image_file,
    load_image,
    validate,
)
from sim.errors import InputError

__all__ = ["add_arguments", "run", "ANNOTATION_SUFFIX"]

#: Suffix of the annotated PNG written for each image under --annotate DIR.
ANNOTATION_SUFFIX = ".annotated.png"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE",
                        help="photos or renders (PNG, JPEG, TIFF), or folders of them")
    parser.add_argument("--expect", default=None, metavar="TEXT",
                        help="the text every image should decode to (default: any text)")
    parser.add_argument("--json", action="store_true", help="print a JSON list, one object per image")
    parser.add_argument("--annotate", default=None, metavar="DIR",
                        help=f"write the rectified symbol with its modules classified to DIR/NAME{ANNOTATION_SUFFIX} "
                             "(default: none written)")
    parser.add_argument("--decoders", default=None, metavar="A,B",
                        help="decoders to use, comma-separated (default: every available one)")
    parser.add_argument("--no-retries", action="store_true", help="decode the images as given only")
    parser.add_argument("--gray", choices=GRAY_SPACES, default=DEFAULT_GRAY,
                        help=f"measure linear reflectance (ISO) or the stored sRGB values (default {DEFAULT_GRAY})")
    parser.add_argument("--lighting", default=None, metavar="TEXT",
                        help="the lighting the images were taken under, kept in the results (default: not recorded)")


#: Suffixes of the images taken from a folder given as IMAGE.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def _expand(items: list[str]) -> list[str]:
    """Image paths, a folder standing for the images in it (sorted)."""
    out = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted(str(p) for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
            if not found:
                raise InputError(f"folder {path} holds no images ({', '.join(IMAGE_SUFFIXES)}); pass image files")
            out += found
        else:
            out.append(item)
    return out


def _line(v: Validation) -> str:
    if v.read_by is not None:
        head = f"read by {v.read_by.decoder} ({v.read_by.method}) {v.text!r:.60}"
    elif v.text is not None:
        head = f"NOT MATCHED: read {v.text!r:.60}, expected {v.expected!r:.60}"
    else:
        head = "NOT READ"
    if v.version is None:
        return f"{head}; grade {v.grade}; {v.message}"
    rm = "-" if v.reflectance_margin_grade is None else v.reflectance_margin_grade
    parts = [
        f"V{v.version}-{v.ecc} mask {v.mask}{' mirrored' if v.mirrored else ''}",
        f"grade {v.grade}",
        f"SC {v.sc:.3f} {v.sc_grade}",
        f"MOD {v.modulation_grade}",
        f"RM {rm}",
        f"UEC {v.uec:.2f} {v.uec_grade}",
        f"CC(29158) {v.cell_contrast:.3f} {v.cell_contrast_grade}",
    ]
    if v.n_wrong_modules is not None:
        parts.append(f"{v.n_wrong_modules} modules wrong")
    return f"{head}; " + ", ".join(parts)


def run(args: argparse.Namespace) -> int:
    decoders = None
    if args.decoders is not None:
        decoders = [d.strip() for d in args.decoders.split(",") if d.strip()]
        if not decoders:
            raise InputError("--decoders needs at least one decoder name")
    paths = _expand(args.images)
    for p in paths:  # every input checked before any work; pixels are read one image at a time
        check_image_file(p)
    out_dir = None if args.annotate is None else Path(args.annotate)
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--annotate {out_dir} is a file; give a folder")
    results = []
    stems = [Path(p).stem for p in paths]
    for path in paths:
        v = validate(load_image(path), expected=args.expect, decoders=decoders,
                     retries=() if args.no_retries else DEFAULT_RETRIES, gray=args.gray,
                     lighting=args.lighting, source=str(path))
        record = v.to_dict()
        if out_dir is not None:
            picture = annotate(v)
            if picture is not None:
                stem = Path(path).stem
                if stems.count(stem) > 1:  # same names from different folders: keep them apart
                    stem = f"{stem}-{len(results) + 1}"
                target = out_dir / (stem + ANNOTATION_SUFFIX)
                check_not_input(target, paths)
                atomic_write_bytes(target, png_bytes(picture))
                record["annotation"] = str(target)
            else:
                record["annotation"] = None
        results.append(record)
        if not args.json:
            sys.stdout.write(f"{path}: {_line(v)}\n")
    if args.json:
        from sim.versions import stamp

        sys.stdout.write(json.dumps([stamp(r) for r in results], indent=2, ensure_ascii=False) + "\n")
    return 0 if all(r["read"] for r in results) else 1
