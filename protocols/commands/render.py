"""Render a mesh to an sRGB 8-bit PNG, as a camera would photograph it.

The default view is orthographic, looking along -Z at the centre of the mesh's bounding
box, wide enough to hold the whole mesh. The material is any profile, built in or
calibrated (--profile NAME|FILE, as carve takes it). The PNG is sRGB-encoded 8-bit gray
(as a camera stores a photo); gray inside shadowqr is linear. An interrupted render
(SIGINT or SIGTERM) writes nothing and exits 130/143.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from sim.files import atomic_write_bytes, check_not_input, check_writable_folder, png_bytes
from carve.mesh import load_mesh, mesh_repairs
from protocols.commands.options import (
    add_json,
    add_option,
    add_profile,
    add_seed,
    add_view,
    bounces_type,
    direction3,
    flag_names,
    format_vector,
    scale_factor,
    vector3,
)
from sim.camera import Camera
from sim.denoise import PATH_DENOISE_PX
from sim.errors import InputError
from sim.render import (
    BOUNCES_FROM_MATERIAL,
    DEFAULT_ENGINE,
    RENDER_N_RAYS,
    DEFAULT_SPP,
    DEFAULT_SUPERSAMPLE,
    RENDER_ENGINES,
    DirectionalLight,
    render,
)

__all__ = ["add_arguments", "run", "default_camera", "DEFAULT_VIEW_DIR", "DEFAULT_SIZE", "MAX_SIDE_PX",
           "MAX_PIXELS", "FIT_MARGIN", "RENDER_FLAGS"]

#: Default viewing direction: straight down.
DEFAULT_VIEW_DIR = (0.0, 0.0, -1.0)
#: Default image size (width_px, height_px).
DEFAULT_SIZE = (320, 320)
#: Largest image: pixels a side and pixels in all (16.8 megapixels, 4096 x 4096); the ao
#: engine traces supersample^2 x rays rays a pixel, so larger renders take hours.
MAX_SIDE_PX = 8192
MAX_PIXELS = 4096 * 4096
#: Extra room around the mesh when the view is fitted to it (fraction of its extent).
FIT_MARGIN = 0.05
#: The flag of each parameter whose check (in sim) names it: the message names what was typed.
RENDER_FLAGS = {"noise_sigma": "--noise", "blur_sigma_px": "--blur", "background": "--background",
                "supersample": "--supersample", "n_rays": "--rays", "spp": "--spp", "denoise_px": "--denoise",
                "tilt_deg": "--tilt", "azimuth_deg": "--azimuth", "ambient": "--ambient", "distance": "--distance",
                "light direction": "--light-dir", "light irradiance": "--light-irradiance"}


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH in pixels (e.g. 320x240), got {text!r}") from None
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected WxH with both >= 1 pixel, got {text!r}")
    if max(values) > MAX_SIDE_PX or values[0] * values[1] > MAX_PIXELS:
        raise argparse.ArgumentTypeError(
            f"{text!r} is too large: at most {MAX_SIDE_PX} pixels a side and {MAX_PIXELS / 1e6:.1f} megapixels "
            f"(e.g. 4096x4096); render a smaller image"
        )
    return values[0], values[1]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help="mesh file (STL, OBJ, PLY, OFF, 3MF, glTF), mm")
    parser.add_argument("--out", required=True, metavar="X.png", help="output PNG, sRGB 8-bit gray (required)")
    parser.add_argument("--scale", type=scale_factor, default=1.0, help="file units to mm (default 1)")
    parser.add_argument("--engine", choices=list(RENDER_ENGINES), default=DEFAULT_ENGINE,
                        help=f"ao (embree, ours) or path (Mitsuba) (default {DEFAULT_ENGINE})")
    add_profile(parser)
    parser.add_argument("--bounces", type=bounces_type(BOUNCES_FROM_MATERIAL), default=BOUNCES_FROM_MATERIAL,
                        help="inter-reflections: 'material' (the profile's own model), 'converged' or an integer "
                             f"(default {BOUNCES_FROM_MATERIAL})")
    view = parser.add_argument_group("camera")
    add_view(view, direction_default=DEFAULT_VIEW_DIR,
             direction_help=f"viewing direction before tilt (default {format_vector(DEFAULT_VIEW_DIR)}: looking down)",
             up_help="image up vector (default: world +Z, or +Y when viewing along Z)")
    add_option(view, "--look-at", "--target", type=vector3, default=None, metavar="X,Y,Z",
               help="point at the image centre, mm (default: the mesh's bounding-box centre)")
    view.add_argument("--distance", type=float, default=None, metavar="MM",
                      help="eye to the --look-at point, mm (default: outside the mesh, fitted for perspective); "
                      "orthographic rays start on the eye's plane, so keep the eye outside the mesh")
    view.add_argument("--tilt", type=float, default=0.0, metavar="DEG",
                      help="tilt of the view about the --look-at point, degrees (default 0)")
    view.add_argument("--azimuth", type=float, default=0.0, metavar="DEG",
                      help="which way the tilt goes: 0 lowers the camera towards the image bottom, degrees "
                           "(default 0)")
    proj = view.add_mutually_exclusive_group()
    proj.add_argument("--ortho-width", type=float, default=None, metavar="MM",
                      help="orthographic view width, mm (default: fits the mesh)")
    proj.add_argument("--fov", type=float, default=None, metavar="DEG",
                      help="perspective camera with this vertical field of view, degrees (default: orthographic)")
    view.add_argument("--size", type=_size, default=DEFAULT_SIZE, metavar="WxH",
                      help=f"image size in pixels, at most {MAX_SIDE_PX} a side and {MAX_PIXELS / 1e6:.1f} "
                           f"megapixels (default {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})")
    light = parser.add_argument_group("light")
    light.add_argument("--ambient", type=float, default=1.0, metavar="L",
                       help="radiance of the uniform sky, relative: 1 gives an open flat surface the irradiance "
                            "E = 1 (default 1)")
    light.add_argument("--light-dir", type=direction3, default=None, metavar="X,Y,Z",
                       help="a directional light, the direction towards it (default: none)")
    light.add_argument("--light-irradiance", type=float, default=None, metavar="E",
                       help="its irradiance on a surface facing it, relative to the open sky's E = 1 "
                            "(default 1 with --light-dir)")
    sensor = parser.add_argument_group("sampling and sensor")
    sensor.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                        help="Gaussian sensor noise, linear gray in [0, 1] (default 0)")
    sensor.add_argument("--blur", type=float, default=0.0, metavar="PX",
                        help="Gaussian blur sigma, pixels (default 0)")
    sensor.add_argument("--background", type=float, default=0.0, metavar="GRAY",
                        help="linear gray in [0, 1] where the mesh is missed (default 0: black)")
    sensor.add_argument("--supersample", type=int, default=DEFAULT_SUPERSAMPLE, metavar="N",
                        help=f"camera samples per pixel per axis, ao engine (default {DEFAULT_SUPERSAMPLE})")
    sensor.add_argument("--rays", type=int, default=RENDER_N_RAYS, metavar="N",
                        help=f"hemisphere rays per sample, ao engine (default {RENDER_N_RAYS})")
    sensor.add_argument("--spp", type=int, default=DEFAULT_SPP, metavar="N",
                        help=f"samples per pixel, path engine (default {DEFAULT_SPP})")
    sensor.add_argument("--denoise", type=float, default=PATH_DENOISE_PX, metavar="PX",
                        help="path engine: its Monte Carlo noise smoothed within each surface before the profile's "
                             f"curve, sigma in pixels (default {PATH_DENOISE_PX:g}; 0: none)")
    add_seed(sensor)
    add_json(parser, "a summary")


def default_camera(
    bounds: np.ndarray,
    *,
    size=DEFAULT_SIZE,
    view_dir=DEFAULT_VIEW_DIR,
    target=None,
    up=None,
    distance: float | None = None,
    tilt_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    ortho_width: float | None = None,
    fov_deg: float | None = None,
) -> Camera:
    """A camera that views a mesh's bounding box ``bounds`` ((2, 3) mm) whole.

    Orthographic unless ``fov_deg`` is given; the view width (orthographic) or distance
    (perspective) is fitted to the box's corners with :data:`FIT_MARGIN` to spare; the
    eye of an orthographic camera is placed outside the box. ``target`` (--look-at) is the
    point at the image centre, ``up`` the image's up hint (:meth:`sim.camera.Camera.view_along`).
    """
    bounds = np.asarray(bounds, dtype=np.float64)
    centre = bounds.mean(axis=0)
    target = centre if target is None else np.asarray(target, dtype=np.float64)
    corners = np.array([[bounds[i, 0], bounds[j, 1], bounds[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    reach = float(np.linalg.norm(corners - target, axis=1).max())
    reach = max(reach, 1e-3)
    if fov_deg is None:
        d = distance if distance is not None else 2.0 * reach + 1.0
        probe = Camera.view_along(target, view_dir, distance=d, tilt_deg=tilt_deg, azimuth_deg=azimuth_deg,
                                  up=up, width_mm=1.0, resolution=size)
        if ortho_width is None:
            rel = corners - target
            half_x = np.abs(rel @ np.asarray(probe.right)).max()
            half_y = np.abs(rel @ np.asarray(probe.up)).max()
            ortho_width = 2.0 * max(half_x, half_y * size[0] / size[1]) * (1.0 + FIT_MARGIN)
            ortho_width = max(ortho_width, 1e-3)
        return Camera.view_along(target, view_dir, distance=d, tilt_deg=tilt_deg, azimuth_deg=azimuth_deg,
                                 up=up, width_mm=ortho_width, resolution=size)
    if not (0 < fov_deg < 180):
        raise InputError(f"--fov must be in (0, 180) degrees, got {fov_deg}")
    if distance is None:
        half = math.radians(fov_deg) / 2
        half = min(half, math.atan(math.tan(half) * size[0] / size[1]))
        distance = reach * (1.0 + FIT_MARGIN) / math.sin(half)
    return Camera.view_along(target, view_dir, distance=distance, tilt_deg=tilt_deg, azimuth_deg=azimuth_deg,
                             up=up, fov_deg=fov_deg, resolution=size)


def run(args: argparse.Namespace) -> int:
    from calib.profile import resolve_profile
    from sim.versions import stamp

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--out {out} must end in .png (the render is written as a PNG)")
    if out.is_dir():
        raise InputError(f"--out {out} is a folder; give the path of a .png file")
    check_not_input(out, [args.mesh])
    check_writable_folder(out.parent)  # before the render, not after it
    if args.light_irradiance is not None and args.light_dir is None:
        raise InputError("--light-irradiance needs --light-dir (the direction towards the light)")
    for name in ("distance", "ortho_width"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"--{name.replace('_', '-')} must be > 0 mm, got {value}")
    material = resolve_profile(args.profile)
    mesh = load_mesh(args.mesh, scale=args.scale)
    for note in mesh_repairs(mesh):
        sys.stderr.write(f"shadowqr render: note: {Path(args.mesh).name}: {note}\n")
    with flag_names(RENDER_FLAGS):
        camera = default_camera(
            mesh.bounds, size=args.size, view_dir=args.direction, target=args.look_at, up=args.up,
            distance=args.distance, tilt_deg=args.tilt, azimuth_deg=args.azimuth, ortho_width=args.ortho_width,
            fov_deg=args.fov,
        )
        light = None
        if args.light_dir is not None:
            irr = 1.0 if args.light_irradiance is None else args.light_irradiance
            light = DirectionalLight(direction=args.light_dir, irradiance=irr)
        result = render(
            mesh, camera, engine=args.engine, material=material, ambient=args.ambient, light=light,
            supersample=args.supersample, n_rays=args.rays, bounces=args.bounces, noise_sigma=args.noise,
            blur_sigma_px=args.blur, background=args.background, seed=args.seed, spp=args.spp,
            denoise_px=args.denoise,
        )
    atomic_write_bytes(out, png_bytes(result.to_uint8()))
    summary = stamp({
        "out": str(out),
        "mesh": str(args.mesh),
        "engine": result.engine,
        "profile": str(args.profile),
        "material": result.material.name,
        "bounces": result.bounces,
        "samples": result.samples,
        "size": [camera.width_px, camera.height_px],
        "camera": {
            "projection": camera.projection,
            "eye": list(camera.eye),
            "forward": list(camera.forward),
            "up": list(camera.up),
            "width_mm": camera.width_mm,
            "fov_deg": camera.fov_deg,
        },
        "settings": result.settings,
        "hit_fraction": float(result.hit.mean()),
        "mean_gray_on_mesh": float(result.gray[result.hit].mean()) if result.hit.any() else None,
        "encoding": "sRGB 8-bit gray",
        "seconds": round(result.seconds, 4),
    })
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        sys.stdout.write(
            f"wrote {out} ({camera.width_px}x{camera.height_px}, {result.engine} engine, "
            f"{result.material.name}, {result.seconds:.2f} s)\n"
        )
    return 0
