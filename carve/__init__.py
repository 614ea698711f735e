"""carve: from payload + mesh + placement + material to a carved, printable mesh.

One step a module: the QR symbol and its codeword map (:mod:`carve.qr`), module
optimization (:mod:`carve.modules`), the placement and the flattest region
(:mod:`carve.placement`, :mod:`carve.region`), the grid projected on the surface
(:mod:`carve.surface`), targets and depth optimization (:mod:`carve.targets`,
:mod:`carve.depth`), viewing conditions and the room loop (:mod:`carve.conditions`,
:mod:`carve.room`), pockets by boolean (:mod:`carve.pockets`), mesh loading and export
(:mod:`carve.mesh`, :mod:`carve.export`), the decoder adapters (:mod:`carve.decoders`), and
the whole carve (:func:`carve.carving.carve`).

The names below are imported on first use (PEP 562): ``import carve.qr`` does not pull in
the ray engine, the booleans or the decoders.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: Public name -> the module that defines it.
_EXPORTS = {
    "carve": "carve.carving",
    "CarveResult": "carve.carving",
    "encode": "carve.qr",
    "QRSymbol": "carve.qr",
    "optimize": "carve.modules",
    "ModuleResult": "carve.modules",
    "Placement": "carve.placement",
    "placement_for": "carve.placement",
    "read_placement": "carve.placement",
    "write_placement": "carve.placement",
    "Region": "carve.region",
    "find_region": "carve.region",
    "SurfaceSamples": "carve.surface",
    "PlaneDeviation": "carve.surface",
    "project_grid": "carve.surface",
    "plane_deviation": "carve.surface",
    "Target": "carve.targets",
    "TARGETS": "carve.targets",
    "get_target": "carve.targets",
    "DepthResult": "carve.depth",
    "optimize_depths": "carve.depth",
    "uniform_depths": "carve.depth",
    "shallowest_uniform_depths": "carve.depth",
    "Conditions": "carve.conditions",
    "get_conditions": "carve.conditions",
    "load_conditions": "carve.conditions",
    "pocketed_plate": "carve.pockets",
    "surface_pockets": "carve.pockets",
    "load_mesh": "carve.mesh",
    "check_closed": "carve.mesh",
    "export_mesh": "carve.export",
    "decode": "carve.decoders",
    "decode_all": "carve.decoders",
    "available_decoders": "carve.decoders",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'carve' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next look-up is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # what type checkers and editors see
    from carve.carving import CarveResult, carve
    from carve.conditions import Conditions, get_conditions, load_conditions
    from carve.decoders import available_decoders, decode, decode_all
    from carve.depth import DepthResult, optimize_depths, shallowest_uniform_depths, uniform_depths
    from carve.export import export_mesh
    from carve.mesh import check_closed, load_mesh
    from carve.modules import ModuleResult, optimize
    from carve.placement import Placement, placement_for, read_placement, write_placement
    from carve.pockets import pocketed_plate, surface_pockets
    from carve.qr import QRSymbol, encode
    from carve.region import Region, find_region
    from carve.surface import PlaneDeviation, SurfaceSamples, plane_deviation, project_grid
    from carve.targets import TARGETS, Target, get_target
