"""Carve a QR code into a built-in shape: a block with a gently curved top.

The demo is ``shadowqr carve`` on built-in inputs: it generates the shape (a 56 x 56 mm
block, 16 mm thick in the middle, its top a spherical cap of radius 150 mm; see
data_fixtures/README.md), writes it to ``--out``/shape.stl, and carves the built-in
payload into the middle of the top with the default profile (``pla-white-measured``)
and target (``room``: read under the ``room`` conditions, confirmed on path renders): module and depth optimization, the pockets, the ``path`` render
looking along the view direction and its decoding. ``--out`` then holds ``shape.stl``
(the input) and what ``shadowqr carve`` writes: ``carved.stl``, ``carved.3mf``,
``placement.json``, ``report.json``, ``simulated.png`` and ``render.png``.

Exit 0 when the target is met and a decoder reads the render, 1 otherwise.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

DEFAULT_PAYLOAD = "https://example.org/shadowqr"
#: The built-in shape: block side and thickness at the centre (mm), radius of the top cap.
SHAPE_SIDE_MM = 56.0
SHAPE_THICKNESS_MM = 16.0
SHAPE_CAP_RADIUS_MM = 150.0
#: Segments of the sphere whose cap is the top (facets of about 0.4 mm at its radius).
SHAPE_SEGMENTS = 2048

__all__ = ["add_arguments", "run", "demo_shape", "DEFAULT_PAYLOAD"]


def demo_shape(
    side: float = SHAPE_SIDE_MM, thickness: float = SHAPE_THICKNESS_MM, cap_radius: float = SHAPE_CAP_RADIUS_MM
):
    """The demo's built-in shape: a square block whose top is a gently curved spherical cap.

    Parameters
    ----------
    side : float, mm
        Side of the square block, centred on the origin in x and y.
    thickness : float, mm
        Height at the centre; the bottom is z = 0, the top's apex at z = thickness.
    cap_radius : float, mm
        Radius of the sphere whose cap is the top (larger is flatter).

    Returns
    -------
    trimesh.Trimesh
        Closed, one body, outward normals.
    """
    import manifold3d

    from carve.mesh import from_manifold

    block = manifold3d.Manifold.cube((side, side, thickness + cap_radius), center=False).translate(
        (-side / 2.0, -side / 2.0, 0.0)
    )
    sphere = manifold3d.Manifold.sphere(cap_radius, SHAPE_SEGMENTS).translate((0.0, 0.0, thickness - cap_radius))
    mesh = from_manifold(block ^ sphere)
    return mesh


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from carve.targets import READ_TARGET, TARGETS
    from sim.material import DEFAULT_MATERIAL

    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: demo_out)")
    parser.add_argument("--payload", default=DEFAULT_PAYLOAD, help="text to encode")
    parser.add_argument("--profile", default=DEFAULT_MATERIAL, help=f"material profile (default {DEFAULT_MATERIAL})")
    parser.add_argument("--target", default=READ_TARGET, choices=tuple(TARGETS),
                        help=f"readability target (default {READ_TARGET}: read under the room conditions)")
    parser.add_argument("--conditions", default=None, metavar="NAME|FILE",
                        help="viewing conditions of the room target (default room)")
    parser.add_argument("--ecc", default="M", choices=("L", "M", "Q", "H"), help="error correction (default M)")
    parser.add_argument("--px-per-module", type=int, default=8, help="pixels a module of render.png")
    parser.add_argument("--spp", type=int, default=64, help="samples per pixel of the path render")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from carve.export import export_mesh
    from protocols.commands import carve as carve_command

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shape = out / "shape.stl"
    mesh = demo_shape()
    export_mesh(mesh, shape)
    if not args.json:
        print(f"built-in shape ({SHAPE_SIDE_MM:g} mm block, top a cap of radius {SHAPE_CAP_RADIUS_MM:g} mm): {shape}")
    top = float(np.asarray(mesh.bounds)[1, 2])
    carve_args = argparse.Namespace(
        mesh=shape, data=args.payload, out=out, at=(0.0, 0.0, top), direction=None, up=None, scale=1.0,
        module_size=1.2, version=None, ecc=args.ecc, profile=args.profile, target=args.target,
        layer_height=None, uniform=None, no_module_optimization=False, samples=5, rays=None,
        px_per_module=args.px_per_module, spp=args.spp, seed=args.seed, json=args.json, tilt_check=None,
        conditions=args.conditions,
    )
    return carve_command.run(carve_args)
