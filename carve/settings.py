"""The settings of a carve, each defined once: its default, what it allows, its check.

:class:`CarveSettings` is one frozen object for everything a carve is asked to do; it holds
the few it is made of (:class:`SymbolSettings`, :class:`PlacementSettings`,
:class:`TargetSettings`, :class:`RenderSettings`). Every default below is written here and
nowhere else: :func:`carve.carving.carve` takes the object, the command line takes its
defaults, choices and help from it (``protocols/commands/options.py``), and so do the batch
runner, the demo and ``bench/bench_carve.py``. Each object is validated where it is made
(``__post_init__``), with one clear line (an :class:`sim.errors.InputError` subclass), so a
bad setting is refused before any ray is cast. Adding a setting is a field here (with its
constant) plus its flag. (As rasterio's ``rio/options.py`` defines each shared option once.)

The depth is a named method, as colour's ``method=``: ``depth="optimized"`` (per-module
depths, the default), ``"shallowest"`` (the shallowest uniform depth that meets the target,
searched) or a number of mm (every black module that deep); :data:`DEPTH_METHODS` names
them and :func:`carve.carving.carve` dispatches over them.

>>> s = CarveSettings(symbol=SymbolSettings(ecc="Q"), depth="shallowest")
>>> s.depth_method, s.symbol.ecc, s.placement.module_size
('shallowest', 'Q', 1.2)
>>> CarveSettings(depth=2).depth_method
'uniform'
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from carve.conditions import DEFAULT_CONDITIONS, Conditions, get_conditions
from carve.targets import CONDITIONED_TARGETS, DEFAULT_TARGET, FLOOR_SHAPES, Target, get_target
from sim.conditions import MAX_TILT_DEG
from sim.errors import InputError, PlacementError
from sim.material import DEFAULT_MATERIAL, Material, get_material
from sim.path import MAX_PATH_SEED
from sim.checks import check_nonnegative_int, check_positive_int, check_seed, validate_method

__all__ = [
    "FLOOR_SHAPES",
    "DEFAULT_MODULE_SIZE",
    "MODULE_SIZE_RANGE_MM",
    "DEFAULT_QUIET_ZONE",
    "DEFAULT_SAMPLES",
    "ECC_LEVELS",
    "DEFAULT_ECC",
    "MODULE_LAM",
    "AO_N_RAYS",
    "BOUNCE_N_RAYS",
    "DEFAULT_SEED",
    "MAX_SEED",
    "DEFAULT_MAX_ITERATIONS",
    "MIN_DEPTH_MM",
    "MIN_WALL_MM",
    "DEPTH_OPTIMIZED",
    "DEPTH_SHALLOWEST",
    "DEPTH_UNIFORM",
    "DEPTH_METHODS",
    "DEFAULT_DEPTH",
    "RENDER_PX_PER_MODULE",
    "MAX_PX_PER_MODULE",
    "RENDER_SPP",
    "MAX_TILT_DEG",
    "check_module_size",
    "default_rays",
    "SymbolSettings",
    "PlacementSettings",
    "TargetSettings",
    "RenderSettings",
    "CarveSettings",
    "settings_from_keywords",
]

# --- the placement: module grid and samples -----------------------------------------------

#: Module size (mm): the paper's 1.2 mm, three widths of a 0.4 mm nozzle.
DEFAULT_MODULE_SIZE = 1.2
#: Module sizes a code may have (mm, inclusive). Below 0.1 mm no printer forms a module
#: (the paper's 0.6 mm ones already fail on a 0.4 mm nozzle) and the sample grid nears the
#: float32 spacing rays are cast at; above 100 mm a Version 1 code is 2.9 m wide.
MODULE_SIZE_RANGE_MM = (0.1, 100.0)
#: Quiet zone around the symbol (modules), read as uncarved surface; ISO/IEC 18004 asks 4.
DEFAULT_QUIET_ZONE = 4
#: Samples per module along each side (the paper's 5 x 5).
DEFAULT_SAMPLES = 5

# --- the symbol ---------------------------------------------------------------------------

#: Error-correction levels, lowest to highest.
ECC_LEVELS = ("L", "M", "Q", "H")
#: Error-correction level of a carve.
DEFAULT_ECC = "M"
#: Weight of the error-budget term in module optimization (:func:`carve.modules.optimize`'s
#: ``lam``; the paper's 0.1). A carve pays for every black module in depth, so flips that save
#: depth are worth more budget than the paper spends; the ``reserve`` (1 correctable codeword
#: a block, :data:`carve.modules.DEFAULT_RESERVE`) stays the safety margin. Measured on the
#: bench's bunny (V4-M, pla-white-measured, paper target; 16 codewords of budget): lam 0.1
#: spends 6, code-area mean 1.89 mm; 0.05 spends 12, 1.77 mm, still 5 decoders on the path
#: render and 4 with sensor noise 0.01 on 7 of 8 seeds (3 on one; 0.1: 4 on all 8); 0.02 (and
#: 0.03) spends all 16, 1.73 mm, but 4 decoders clean and 2-4 with noise (zxing-cpp and zbar
#: drop out). With lambertian-0.87 0.05 saves 0.05 mm (black mean 1.87 -> 1.82 mm) at about
#: the same noisy decodes (8 seeds: mean 4.1 decoders, min 2; 0.1: mean 4.0, min 3).
MODULE_LAM = 0.05

# --- the depth loop -----------------------------------------------------------------------

#: Ray directions per sample point in the loop (one fixed stratified set), for a material
#: without inter-reflection (ambient occlusion).
AO_N_RAYS = 64
#: The same for a material with bounced light, whose estimates are noisier: on the bench's
#: bunny (lambertian-0.87) 64 rays left the predicted SC 0.014 below the path render's on
#: one region; 96 agree within 0.003 on both regions, and the depths come out shallower
#: (1.93 -> 1.87 mm there), at about 1.4 times the loop's time.
BOUNCE_N_RAYS = 96
#: Seed of every random choice of a carve (ray directions, module optimization, region search).
DEFAULT_SEED = 0
#: Largest seed: the path engine's (Mitsuba's sampler takes an unsigned 32-bit seed).
MAX_SEED = MAX_PATH_SEED
#: Simulations of the carved geometry at most.
DEFAULT_MAX_ITERATIONS = 18
#: Shallowest pocket cut (mm): below it a printer leaves no real pocket.
MIN_DEPTH_MM = 0.2
#: Material left behind the deepest pocket floor, along d (mm): what a printer needs.
MIN_WALL_MM = 1.0

#: Depth methods: per-module depths optimized to the target; the shallowest uniform depth
#: that meets it (a search, to :data:`carve.depth.DEPTH_TOLERANCE_MM`); one given uniform
#: depth (``depth=`` a number of mm, not a name).
DEPTH_OPTIMIZED = "optimized"
DEPTH_SHALLOWEST = "shallowest"
DEPTH_UNIFORM = "uniform"
DEPTH_METHODS = (DEPTH_OPTIMIZED, DEPTH_SHALLOWEST, DEPTH_UNIFORM)
DEFAULT_DEPTH = DEPTH_OPTIMIZED

# --- the final render (the check that is decoded) -----------------------------------------

#: Pixels a module in the final render: at least 8 (the decoders and the blur need them).
RENDER_PX_PER_MODULE = 8
#: Most pixels a module of the final render (a Version 40 code is then 11,000 pixels a side).
MAX_PX_PER_MODULE = 64
#: Samples per pixel of the final path render. Its irradiance is smoothed within each surface
#: before the curve (:data:`sim.denoise.PATH_DENOISE_PX`), so 32 read as 64 did: the bench's bunny
#: (paper target, pla-white-measured and lambertian-0.87) is read by all five decoders at 64, 32
#: and 16, its SC 0.203 / 0.204 / 0.205 and 0.209 / 0.209 / 0.210; the render takes 2.1 s, not 3.6.
RENDER_SPP = 32


def check_module_size(size, name: str = "module_size") -> float:
    """``size`` as a float in :data:`MODULE_SIZE_RANGE_MM`, or PlacementError naming ``name``.

    The one check of a module size, wherever one enters (a placement, a plate, the settings).
    """
    low, high = MODULE_SIZE_RANGE_MM
    if isinstance(size, bool) or not isinstance(size, (int, float, np.floating, np.integer)) or not (
        math.isfinite(size) and low <= size <= high
    ):
        raise PlacementError(f"{name} must be a number of mm from {low:g} to {high:g}, got {size!r}")
    return float(size)


def default_rays(material: Material) -> int:
    """Ray directions a sample for ``material``'s model: :data:`AO_N_RAYS` for ambient
    occlusion, :data:`BOUNCE_N_RAYS` with inter-reflection."""
    return AO_N_RAYS if material.bounces == 0 else BOUNCE_N_RAYS


def _length_mm(value, name: str, *, zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``zero``), mm, or InputError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not (
        math.isfinite(value) and (value >= 0 if zero else value > 0)
    ):
        raise InputError(f"{name} must be a length in mm {'>=' if zero else '>'} 0, got {value!r}")
    return float(value)


def _set(obj, name: str, value) -> None:
    """Store a checked value on a frozen dataclass (in ``__post_init__`` only)."""
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class SymbolSettings:
    """The QR symbol: version, error-correction level, mask.

    Attributes
    ----------
    version : int in [1, 40] or None
        None: the smallest that holds the payload.
    ecc : {'L', 'M', 'Q', 'H'}
        :data:`ECC_LEVELS`; default :data:`DEFAULT_ECC`.
    mask : int in [0, 7] or None
        None: module optimization picks the best one (or the encoder, without it).
    """

    version: int | None = None
    ecc: str = DEFAULT_ECC
    mask: int | None = None

    def __post_init__(self):
        if self.version is not None:
            check_positive_int(self.version, "version")
        validate_method(self.ecc, ECC_LEVELS, "error-correction level")
        if self.mask is not None:
            check_nonnegative_int(self.mask, "mask")


@dataclass(frozen=True)
class PlacementSettings:
    """How the module grid is laid on the surface (:class:`carve.placement.Placement`'s own
    settings; the point and the view come from ``--at`` or the region search).

    Attributes
    ----------
    module_size : float, mm, in :data:`MODULE_SIZE_RANGE_MM`
    samples : int >= 1
        Samples a module side in the depth loop.
    quiet_zone : int >= 0, modules
    """

    module_size: float = DEFAULT_MODULE_SIZE
    samples: int = DEFAULT_SAMPLES
    quiet_zone: int = DEFAULT_QUIET_ZONE

    def __post_init__(self):
        _set(self, "module_size", check_module_size(self.module_size, "module_size"))
        check_positive_int(self.samples, "samples")
        check_nonnegative_int(self.quiet_zone, "quiet_zone")

    def keywords(self) -> dict:
        """As keyword arguments of :func:`carve.placement.placement_for` and
        :func:`carve.region.find_region`."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class TargetSettings:
    """The readability target the depths are optimized to, and its viewing conditions.

    Attributes
    ----------
    name : str or carve.targets.Target
        ``'paper'``, ``'iso-c'``, ``'room'`` (:data:`carve.targets.TARGETS`) or a Target.
    conditions : carve.conditions.Conditions or None
        Of a conditioned target (``room``): given as a built-in name or a Conditions,
        default :data:`carve.conditions.DEFAULT_CONDITIONS`; stored resolved. None for the
        others (giving conditions to them is an error).
    target : carve.targets.Target
        ``name`` resolved.
    """

    name: Target | str = DEFAULT_TARGET
    conditions: Conditions | str | None = None
    target: Target = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        target = get_target(self.name)
        _set(self, "target", target)
        if target.name in CONDITIONED_TARGETS:
            _set(self, "conditions", get_conditions(DEFAULT_CONDITIONS if self.conditions is None else self.conditions))
        elif self.conditions is not None:
            raise InputError(f"viewing conditions go with the {', '.join(CONDITIONED_TARGETS)} target, "
                             f"not {target.name}")

    @property
    def conditioned(self) -> bool:
        """The target is judged under viewing conditions (and decoded in the loop)."""
        return self.conditions is not None


@dataclass(frozen=True)
class RenderSettings:
    """The final render that is decoded (the carve command's check, not the depth loop).

    Attributes
    ----------
    px_per_module : int in [:data:`RENDER_PX_PER_MODULE`, :data:`MAX_PX_PER_MODULE`]
    spp : int >= 1
        Samples a pixel of the path render.
    tilt_check : float in (0, :data:`MAX_TILT_DEG`] degrees, or None
        Also decode renders seen this far off the view direction (None: off).
    """

    px_per_module: int = RENDER_PX_PER_MODULE
    spp: int = RENDER_SPP
    tilt_check: float | None = None

    def __post_init__(self):
        if not RENDER_PX_PER_MODULE <= check_positive_int(self.px_per_module, "px_per_module") <= MAX_PX_PER_MODULE:
            raise InputError(f"px_per_module must be from {RENDER_PX_PER_MODULE} to {MAX_PX_PER_MODULE} (the check "
                             f"render needs at least {RENDER_PX_PER_MODULE}), got {self.px_per_module}")
        _set(self, "px_per_module", int(self.px_per_module))
        _set(self, "spp", check_positive_int(self.spp, "spp"))
        if self.tilt_check is not None and not (
            isinstance(self.tilt_check, (int, float, np.floating, np.integer)) and 0.0 < self.tilt_check <= MAX_TILT_DEG
        ):
            raise InputError(f"tilt_check must be degrees, 0 < DEG <= {MAX_TILT_DEG:g}, got {self.tilt_check!r}")


@dataclass(frozen=True)
class CarveSettings:
    """Everything a carve is asked to do, each setting defined, defaulted and checked here.

    Attributes
    ----------
    symbol : SymbolSettings
    placement : PlacementSettings
        Used where the placement is made (``--at`` or the region search); :func:`carve.carving.carve`
        takes the :class:`carve.placement.Placement` itself.
    target : TargetSettings
    render : RenderSettings
    material : sim.material.Material
        Given as a Material or a built-in name (a profile file is resolved by
        :func:`calib.profile.resolve_profile` first); stored resolved. Its irradiance model
        and response curve predict the gray.
    depth : {'optimized', 'shallowest'} or float (mm)
        The depth method (:data:`DEPTH_METHODS`), or one uniform depth in mm.
    layer_height : float (mm) or None
        Depths snapped up to whole layers (None: no snapping).
    optimize_modules : bool
        Run module optimization (mask, padding, flips) first.
    module_lam : float in [0, 1]
        Its weight of the error budget (:data:`MODULE_LAM`; lower spends more on flips).
    min_wall, min_depth : float, mm, >= 0
        Material kept behind every pocket floor along ``d``; shallowest pocket.
    max_iterations : int >= 1
        Of the depth loop.
    n_rays : int >= 1 or None
        Ray directions a sample in the depth loop; None: :func:`default_rays` of the material
        (:attr:`rays`).
    seed : int in [0, :data:`MAX_SEED`]
        Of every random choice.
    floors : {'flat', 'sloped'} or None
        Pocket floors (:data:`carve.targets.FLOOR_SHAPES`); None: the target's (sloped for
        ``room``, flat for ``paper`` and ``iso-c``: :attr:`floor_shape`).
    """

    symbol: SymbolSettings = field(default_factory=SymbolSettings)
    placement: PlacementSettings = field(default_factory=PlacementSettings)
    target: TargetSettings = field(default_factory=TargetSettings)
    render: RenderSettings = field(default_factory=RenderSettings)
    material: Material | str = DEFAULT_MATERIAL
    depth: float | str = DEFAULT_DEPTH
    layer_height: float | None = None
    optimize_modules: bool = True
    module_lam: float = MODULE_LAM
    min_wall: float = MIN_WALL_MM
    min_depth: float = MIN_DEPTH_MM
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    n_rays: int | None = None
    seed: int = DEFAULT_SEED
    floors: str | None = None

    def __post_init__(self):
        for name, kind in (("symbol", SymbolSettings), ("placement", PlacementSettings),
                           ("target", TargetSettings), ("render", RenderSettings)):
            if not isinstance(getattr(self, name), kind):
                raise InputError(f"{name} must be a carve.settings.{kind.__name__}, "
                                 f"got {type(getattr(self, name)).__name__}")
        material = get_material(self.material) if isinstance(self.material, str) else self.material
        if not isinstance(material, Material):
            raise InputError(f"material must be a Material or a built-in name, got {type(self.material).__name__}")
        _set(self, "material", material)
        if isinstance(self.depth, str):
            validate_method(self.depth, DEPTH_METHODS[:2], "depth method (or a depth in mm)")
        else:
            _set(self, "depth", _length_mm(self.depth, "depth"))
        if self.target.conditioned and self.depth != DEPTH_OPTIMIZED:
            raise InputError(f"the {self.target.target.name} target optimizes depths under its conditions; leave "
                             "out uniform (or use the paper or iso-c target with a uniform depth)")
        if self.layer_height is not None:
            _set(self, "layer_height", _length_mm(self.layer_height, "layer_height"))
        if not isinstance(self.optimize_modules, (bool, np.bool_)):
            raise InputError(f"optimize_modules must be True or False, got {self.optimize_modules!r}")
        if not (isinstance(self.module_lam, (int, float)) and 0.0 <= self.module_lam <= 1.0):
            raise InputError(f"module_lam must be a number in [0, 1], got {self.module_lam!r}")
        _set(self, "min_wall", _length_mm(self.min_wall, "min_wall", zero=True))
        _set(self, "min_depth", _length_mm(self.min_depth, "min_depth", zero=True))
        check_positive_int(self.max_iterations, "max_iterations")
        if self.n_rays is not None:
            check_positive_int(self.n_rays, "n_rays")
        if check_seed(self.seed) > MAX_SEED:
            raise InputError(f"seed must be an integer in [0, {MAX_SEED}] (32 bits), got {self.seed}")
        if self.floors is not None:
            validate_method(self.floors, FLOOR_SHAPES, "floors")
        if self.floor_shape != "flat" and self.depth == DEPTH_SHALLOWEST:
            raise InputError("sloped floors go with optimized or uniform depths, not the shallowest-uniform search; "
                             "use flat floors (--floors flat)")

    @property
    def floor_shape(self) -> str:
        """The pocket floors carved: ``floors``, else the target's."""
        return self.target.target.floors if self.floors is None else self.floors

    @property
    def depth_method(self) -> str:
        """The name in :data:`DEPTH_METHODS` of the depth setting (``'uniform'`` for a number)."""
        return self.depth if isinstance(self.depth, str) else DEPTH_UNIFORM

    @property
    def rays(self) -> int:
        """Ray directions a sample in the depth loop: ``n_rays``, else the material's default."""
        return default_rays(self.material) if self.n_rays is None else int(self.n_rays)

    def replace(self, **changes) -> "CarveSettings":
        """A copy with ``changes`` (checked again)."""
        return dataclasses.replace(self, **changes)


#: Old keyword arguments of :func:`carve.carving.carve` and where each went.
_KEYWORDS = {
    "material": ("", "material"), "layer_height": ("", "layer_height"),
    "optimize_modules": ("", "optimize_modules"), "module_lam": ("", "module_lam"), "min_wall": ("", "min_wall"),
    "min_depth": ("", "min_depth"), "max_iterations": ("", "max_iterations"), "n_rays": ("", "n_rays"),
    "seed": ("", "seed"), "version": ("symbol", "version"), "ecc": ("symbol", "ecc"), "mask": ("symbol", "mask"),
    "target": ("target", "name"), "conditions": ("target", "conditions"), "floors": ("", "floors"),
}


def settings_from_keywords(base: CarveSettings | None = None, **keywords) -> CarveSettings:
    """``base`` (default: the defaults) with :func:`carve.carving.carve`'s old keyword arguments.

    ``uniform`` (a depth in mm, ``'shallowest'`` or None) maps to ``depth``; the others
    keep their names (``target`` and ``conditions`` go to :class:`TargetSettings`,
    ``version``, ``ecc`` and ``mask`` to :class:`SymbolSettings`).

    Raises
    ------
    InputError
        An unknown keyword.
    """
    s = CarveSettings() if base is None else base
    unknown = sorted(set(keywords) - set(_KEYWORDS) - {"uniform"})
    if unknown:
        raise InputError(f"unknown carve setting(s) {', '.join(unknown)}; known: "
                         f"{', '.join(sorted([*_KEYWORDS, 'uniform']))}")
    top, parts = {}, {"symbol": {}, "target": {}}
    if "uniform" in keywords:
        uniform = keywords.pop("uniform")
        top["depth"] = DEPTH_OPTIMIZED if uniform is None else uniform
    for key, value in keywords.items():
        part, name = _KEYWORDS[key]
        (parts[part] if part else top)[name] = value
    if parts["symbol"]:
        top["symbol"] = dataclasses.replace(s.symbol, **parts["symbol"])
    if parts["target"]:
        given = parts["target"]
        # a new target drops the old one's conditions unless they are given too
        conditions = given.get("conditions", s.target.conditions if "name" not in given else None)
        top["target"] = TargetSettings(given.get("name", s.target.name), conditions)
    return dataclasses.replace(s, **top)
