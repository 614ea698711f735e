"""Carve a QR code into a built-in plate; write the mesh, a simulated photo and a decode report.

The demo runs the whole chain on built-in defaults: encode the payload (segno, with its
codeword map), cut the black modules as pockets of one depth into a flat plate
(manifold3d), render the carved plate as a camera looking straight at it would see it
under a uniform sky (the ``ao`` engine on embree, or ``path`` on Mitsuba), and decode the
render with every available decoder. Outputs in ``--out``: ``carved.stl``, ``render.png``
(sRGB 8-bit, as a camera stores a photo) and ``report.json``.

Exit 0 when the default decoder (zxing-cpp) reads the payload back, 1 when it does not.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

DEFAULT_PAYLOAD = "https://example.org/shadowqr"
DEFAULT_VERSION = 4
DEFAULT_ECC = "M"
DEFAULT_MODULE_MM = 1.2
DEFAULT_DEPTH_MM = 3.0
DEFAULT_QUIET_ZONE = 4
DEFAULT_FLOOR_MM = 2.0
DEFAULT_PX_PER_MODULE = 8
DEFAULT_RAYS = 64


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: demo_out)")
    parser.add_argument("--payload", default=DEFAULT_PAYLOAD, help="text to encode")
    parser.add_argument("--version", type=int, default=DEFAULT_VERSION, help="QR version 1-40 (default 4)")
    parser.add_argument("--ecc", default=DEFAULT_ECC, help="error-correction level L, M, Q or H (default M)")
    parser.add_argument("--module-size", type=float, default=DEFAULT_MODULE_MM, help="module size, mm (default 1.2)")
    parser.add_argument("--depth", type=float, default=DEFAULT_DEPTH_MM, help="pocket depth, mm (default 3.0)")
    parser.add_argument("--material", default=None, help="built-in material (default pla-white-measured)")
    parser.add_argument("--engine", default="ao", choices=("ao", "path"), help="render engine (default ao)")
    parser.add_argument("--px-per-module", type=int, default=DEFAULT_PX_PER_MODULE, help="render pixels a module")
    parser.add_argument("--rays", type=int, default=DEFAULT_RAYS, help="hemisphere rays a camera sample (ao)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from carve.export import export_mesh
    from carve.files import atomic_write_bytes, atomic_write_json
    from carve.pockets import module_pocket_plate
    from carve.qr import encode
    from protocols.decoders import decode_all
    from sim.camera import Camera
    from sim.errors import InputError
    from sim.measures import measure_image
    from sim.render import render, resolve_material
    from sim.validation import check_positive_int

    import cv2

    if not (args.depth > 0 and args.module_size > 0):
        raise InputError("--depth and --module-size must be > 0 mm")
    px = check_positive_int(args.px_per_module, "--px-per-module")
    material = resolve_material(args.material)
    symbol = encode(args.payload, version=args.version, ecc=args.ecc)
    h, w = symbol.matrix.shape
    q = DEFAULT_QUIET_ZONE
    mesh = module_pocket_plate(
        symbol.matrix * float(args.depth), args.module_size, quiet_zone=q, thickness=args.depth + DEFAULT_FLOOR_MM
    )

    side_mm = (w + 2 * q) * args.module_size
    top = float(mesh.bounds[1, 2])
    centre = (side_mm / 2, side_mm / 2, top)
    n_px = (w + 2 * q) * px
    camera = Camera.view_along(
        centre, (0, 0, -1), distance=100.0, up=(0, 1, 0), resolution=(n_px, n_px), width_mm=side_mm
    )
    image = render(mesh, camera, engine=args.engine, material=material, n_rays=args.rays, seed=args.seed)
    photo = image.to_uint8()

    decoded = decode_all(photo)
    measures = measure_image(image.gray, (q * px, q * px), px, (h, w))
    read = {name: r.text == args.payload for name, r in decoded.items()}
    met = read.get("zxing-cpp", False)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    export_mesh(mesh, out / "carved.stl")
    ok, png = cv2.imencode(".png", photo)
    atomic_write_bytes(out / "render.png", png.tobytes())
    report = {
        "payload": args.payload,
        "symbol": {"version": symbol.version, "ecc": symbol.ecc, "mask": symbol.mask, "modules": [h, w]},
        "material": material.name,
        "module_size_mm": args.module_size,
        "depth_mm": args.depth,
        "mean_depth_mm": args.depth,
        "mean_depth_code_mm": float(args.depth * symbol.matrix.mean()),
        "mesh": {
            "file": "carved.stl",
            "watertight": bool(mesh.is_watertight),
            "volume_mm3": float(mesh.volume),
            "bounds_mm": np.asarray(mesh.bounds).tolist(),
        },
        "render": {
            "file": "render.png",
            "engine": image.engine,
            "bounces": image.bounces,
            "pixels": [n_px, n_px],
            "px_per_module": px,
            "seconds": round(image.seconds, 3),
        },
        "measures": {
            "sc_simulated": measures.sc,
            "threshold": measures.threshold,
            "min_modulation": measures.min_modulation,
            "sc_grade": measures.sc_grade,
            "modulation_grade": measures.modulation_grade,
        },
        "decoders": {
            name: {"text": r.text, "read": read[name], "seconds": round(r.seconds, 4), "error": r.error}
            for name, r in decoded.items()
        },
        "met": bool(met),
    }
    atomic_write_json(out / "report.json", report)

    if args.json:
        print(json.dumps(report, indent=2))
    else:
        readers = ", ".join(n for n, ok_ in read.items() if ok_) or "none"
        print(f"carved {symbol.version}-{symbol.ecc} code, {args.depth} mm pockets: {out / 'carved.stl'}")
        print(f"render ({image.engine}, {image.seconds:.1f} s): {out / 'render.png'}; SC {measures.sc:.3f}")
        print(f"read by: {readers}; report: {out / 'report.json'}")
    if not met:
        sys.stderr.write("shadowqr demo: zxing-cpp did not read the payload back from the render\n")
    return 0 if met else 1
