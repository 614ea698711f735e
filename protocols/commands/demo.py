"""Carve a QR code into a built-in shape: a block with a gently curved top.

The demo is 'shadowqr carve' on built-in inputs: it generates the shape (a 56 x 56 mm
block, 16 mm thick in the middle, its top a spherical cap of radius 150 mm; see
data_fixtures/README.md) and carves the built-in payload into the middle of the top with
the default profile (pla-white-measured) and target (room: read under the room
conditions, confirmed on path renders): module and depth
optimization, the pockets, the path render looking along the view direction and its
decoding. --out then holds shape.stl (the input) and what 'shadowqr carve' writes:
carved.stl, carved.3mf, placement.json, report.json, simulated.png and render.png, written
as one set once all of it is computed (report.json last; every input is checked first).

Exit 0 when the target is met and a decoder reads the render, 1 otherwise; 2 for input
that cannot be processed; 130/143 when interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

DEFAULT_PAYLOAD = "https://example.org/shadowqr"
#: The built-in shape: block side and thickness at the centre (mm), radius of the top cap.
SHAPE_SIDE_MM = 56.0
SHAPE_THICKNESS_MM = 16.0
SHAPE_CAP_RADIUS_MM = 150.0
#: Segments of the sphere whose cap is the top (facets of about 0.4 mm at its radius).
SHAPE_SEGMENTS = 2048
#: The input shape's file in --out, written with the carve's set.
SHAPE_FILE = "shape.stl"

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
    from protocols.commands.carve import add_carve_options
    from protocols.commands.options import add_data

    parser.add_argument("--out", type=Path, default=Path("demo_out"), metavar="DIR",
                        help="output folder (default demo_out)")
    add_data(parser, default=DEFAULT_PAYLOAD)
    add_carve_options(parser)


def run(args: argparse.Namespace) -> int:
    import time

    from carve.export import export_mesh
    from sim.files import OutputSet
    from carve.mesh import load_mesh
    from protocols.commands import carve as carve_command
    from protocols.progress import StageBar

    t0 = time.perf_counter()
    files = OutputSet(args.out, (SHAPE_FILE, *carve_command.OUTPUTS), marker=carve_command.MARKER)
    # every input checked before anything is made or written; the code goes on the top's apex
    job = carve_command.prepare(args, mesh=Path(args.out) / SHAPE_FILE, at=(0.0, 0.0, 0.0))
    with StageBar(carve_command.progress_stages(job, extra=["built-in shape"]), enabled=not job.json) as bar:
        bar.stage("built-in shape")
        t = time.perf_counter()
        shape = demo_shape()
        job = dataclasses.replace(job, at=(0.0, 0.0, float(np.asarray(shape.bounds)[1, 2])))
        with files:
            staged = export_mesh(shape, files.path(SHAPE_FILE))
            timings = {"shape": time.perf_counter() - t}
            if not job.json:
                bar.write(f"built-in shape ({SHAPE_SIDE_MM:g} mm block, top a cap of radius "
                          f"{SHAPE_CAP_RADIUS_MM:g} mm): {files.folder / SHAPE_FILE}")
            bar.stage("load")
            # carve the shape as read back from shape.stl (float32), so that
            # 'shadowqr carve shape.stl' on the written file gives the same carve
            t = time.perf_counter()
            mesh = load_mesh(staged)
            timings["load"] = time.perf_counter() - t
            return carve_command.carve_into(files, mesh, job, bar, t0=t0, timings=timings)
