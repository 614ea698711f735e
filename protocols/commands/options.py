"""Options and argument types shared by the subcommands, each defined once.

Defaults, choices and help defaults of the carve's options come from one
:class:`carve.settings.CarveSettings` (:data:`CARVE_DEFAULTS`), where each is defined once.

One name for one thing across the commands (as rasterio's ``rio/options.py``): the text to
encode is ``--data``, the material ``--profile NAME|FILE``, the view ``--direction`` and
``--up``, the readability target ``--target``, the QR version ``--qr-version``, the seed
``--seed``. Old spellings stay as hidden aliases (``--payload``, ``--material``,
``--view-dir``, ``--version``). Every option's help states its default and unit.

Vector options take negative numbers as they are (``--at -12.3,4,5``): argparse would
read ``-12.3,4,5`` as an option, so :func:`join_negative_values` rewrites such a pair as
``--at=-12.3,4,5`` before parsing.
"""

from __future__ import annotations

import argparse
import math
import re
from contextlib import contextmanager
from typing import Iterable, Mapping, Sequence

from carve.settings import (
    BOUNCE_N_RAYS,
    AO_N_RAYS,
    ECC_LEVELS,
    MAX_PX_PER_MODULE,
    MAX_SEED,
    RENDER_PX_PER_MODULE,
    CarveSettings,
)

__all__ = [
    "vector3",
    "direction3",
    "scale_factor",
    "number_in",
    "payload_text",
    "positive_int",
    "qr_version",
    "flag_names",
    "bounces_type",
    "positive_mm",
    "seed_type",
    "MAX_SEED",
    "CONVERGED_WORDS",
    "DEFAULT_PX_PER_MODULE",
    "MIN_PX_PER_MODULE",
    "MAX_PX_PER_MODULE",
    "CARVE_DEFAULTS",
    "add_option",
    "add_data",
    "add_profile",
    "add_target",
    "add_view",
    "add_symbol",
    "add_check_render",
    "add_rays",
    "add_seed",
    "add_json",
    "format_vector",
    "join_negative_values",
]

#: Words that ask for converged bounces (None).
CONVERGED_WORDS = ("converged", "none")
#: The carve's settings at their defaults: every carve option's default and help default.
CARVE_DEFAULTS = CarveSettings()
#: Pixels a module of the final render (:class:`carve.settings.RenderSettings`).
DEFAULT_PX_PER_MODULE = CARVE_DEFAULTS.render.px_per_module
MIN_PX_PER_MODULE = RENDER_PX_PER_MODULE

# A value that argparse would take for an option: '-' then a digit or '.digit'.
_NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def format_vector(values: Sequence[float]) -> str:
    """``(0.0, 0.0, -1.0)`` as ``"0,0,-1"``, as the vector options are written."""
    return ",".join(f"{float(v):g}" for v in values)


# --- argument types ---------------------------------------------------------------------


def vector3(text: str) -> tuple[float, float, float]:
    """argparse type: ``"x,y,z"`` as three finite floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers x,y,z, got {text!r}")
    return values


def direction3(text: str) -> tuple[float, float, float]:
    """argparse type: ``"x,y,z"`` as three finite floats, not all zero (a direction)."""
    values = vector3(text)
    if math.hypot(*values) < 1e-12:
        raise argparse.ArgumentTypeError(f"expected a direction x,y,z, not the zero vector, got {text!r}")
    return values


def number_in(ok, expected: str):
    """argparse type: a float for which ``ok(value)`` holds (nan for text that is not a
    number), else "expected ``expected``, got ...". """

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    return parse


#: argparse type: ``--scale``, a finite factor > 0 from a file's units to mm.
scale_factor = number_in(lambda x: math.isfinite(x) and x > 0,
                         "a factor > 0 from the file's units to mm (1000 for metres, 25.4 for inches)")


def payload_text(text: str) -> str:
    """argparse type: the text to encode, not empty (decoders report an empty code as no code)."""
    if text == "":
        raise argparse.ArgumentTypeError("expected the text to encode, got an empty text (is a shell variable "
                                         "unset?)")
    return text


def seed_type(text: str) -> int:
    """argparse type: a seed, an integer in [0, :data:`MAX_SEED`]."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected an integer seed from 0 to {MAX_SEED} (2^32 - 1), got {text!r}")
    return value


def bounces_type(*keep: str):
    """argparse type for an irradiance model: ``converged`` (or ``none``) gives None, an
    integer >= 0 that many inter-reflections; the words in ``keep`` pass through as they are
    (e.g. ``"material"``: the material's own model)."""
    words = ", ".join(repr(w) for w in (*keep, CONVERGED_WORDS[0]))

    def parse(text: str):
        if text in keep:
            return text
        if text.lower() in CONVERGED_WORDS:
            return None
        try:
            value = int(text)
        except ValueError:
            value = -1
        if value < 0:
            raise argparse.ArgumentTypeError(f"expected {words} or an integer >= 0, got {text!r}")
        return value

    return parse


def positive_mm(*words: str):
    """argparse type for a length: a finite number of mm > 0, or one of ``words`` as it is
    (e.g. ``"shallowest"``: search for it)."""
    choices = "".join(f" or {w!r}" for w in words)

    length = number_in(lambda x: math.isfinite(x) and x > 0, f"a length in mm > 0{choices}")

    def parse(text: str):
        return text if text in words else length(text)

    return parse


def _integer_in(low: int, high: float, unit: str):
    """argparse type: an integer in [low, high]."""
    bounds = f"from {low} to {high}" if math.isfinite(high) else f">= {low}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = low - 1
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected an integer {bounds}{unit}, got {text!r}")
        return value

    return parse


_px_per_module = _integer_in(MIN_PX_PER_MODULE, MAX_PX_PER_MODULE, " pixels a module")
#: argparse type: an integer >= 1 (a count: workers, trials, rays, samples).
positive_int = _integer_in(1, math.inf, "")
#: argparse type: a QR version, 1 to 40.
qr_version = _integer_in(1, 40, "")


@contextmanager
def flag_names(flags: Mapping[str, str]):
    """Re-raise a :class:`sim.errors.ShadowQRError` whose message starts with a parameter's name
    (``"n_rays must be ..."``, ``"light direction is ..."``) with the command's flag for it
    (``"--rays must be ..."``): the checks live in the library, which knows no flags.

    ``flags`` maps the names the library's messages start with to the flags; the longest
    name that matches wins, and only whole words match.
    """
    from sim.errors import ShadowQRError

    try:
        yield
    except ShadowQRError as exc:
        text = str(exc)
        for name in sorted(flags, key=len, reverse=True):
            if text.startswith(name + " "):
                raise type(exc)(f"{flags[name]}{text[len(name):]}") from None
        raise


# --- shared options ---------------------------------------------------------------------


def add_option(parser, name: str, *aliases: str, required: bool = False, **kwargs) -> argparse.Action:
    """Add option ``name`` with hidden ``aliases`` (old spellings): same value, not in --help.

    Giving the option and an alias together is refused (they are one option).
    """
    if not aliases:
        return parser.add_argument(name, required=required, **kwargs)
    group = parser.add_mutually_exclusive_group(required=required)
    action = group.add_argument(name, **kwargs)
    hidden = {k: v for k, v in kwargs.items() if k in ("type", "choices", "metavar", "action")}
    for alias in aliases:
        group.add_argument(alias, dest=action.dest, default=argparse.SUPPRESS, help=argparse.SUPPRESS, **hidden)
    return action


def add_data(parser, *, default: str | None = None) -> None:
    """``--data TEXT`` (alias ``--payload``): the text to encode; required without a default."""
    if default is None:
        add_option(parser, "--data", "--payload", required=True, type=payload_text, metavar="TEXT",
                   help="text to encode (required; no default)")
    else:
        add_option(parser, "--data", "--payload", default=default, type=payload_text, metavar="TEXT",
                   help=f"text to encode (default {default})")


def add_profile(parser) -> None:
    """``--profile NAME|FILE`` (alias ``--material``): a built-in profile or a profile file,
    resolved by :func:`calib.profile.resolve_profile` in every command."""
    from calib.profile import BUILTIN_PROFILES

    default = CARVE_DEFAULTS.material.name
    add_option(parser, "--profile", "--material", default=default, metavar="NAME|FILE",
               help=f"material profile: a built-in name ({', '.join(BUILTIN_PROFILES)}) or a .toml file "
                    f"from 'shadowqr calibrate' (default {default})")


def add_target(parser, *, default: str | None = None, help_default: str | None = None) -> None:
    """``--target NAME``: the readability target the depths are optimized to.

    ``default`` None is :data:`carve.targets.DEFAULT_TARGET`; ``help_default`` says in the
    help what a default the command resolves itself (``default=None``) is.
    """
    from carve.targets import TARGETS

    if default is None and help_default is None:
        default = CARVE_DEFAULTS.target.target.name
    parser.add_argument("--target", default=default, choices=tuple(TARGETS),
                        help="readability target: 'room' (decoded under viewing conditions, confirmed on path "
                             "renders), 'paper' (the paper's per-module rules on camera gray) or 'iso-c' "
                             f"(ISO/IEC 15415 grade C on reflectance) (default {help_default or default})")


def add_view(parser, *, direction_default=None, direction_help: str, up_help: str) -> None:
    """``--direction DX,DY,DZ`` (alias ``--view-dir``) and ``--up UX,UY,UZ``: the view."""
    add_option(parser, "--direction", "--view-dir", type=direction3, default=direction_default, metavar="DX,DY,DZ",
               help=direction_help)
    parser.add_argument("--up", type=direction3, default=None, metavar="UX,UY,UZ", help=up_help)


def add_symbol(parser) -> None:
    """``--qr-version N`` (alias ``--version``) and ``--ecc L|M|Q|H``: the QR symbol."""
    add_option(parser, "--qr-version", "--version", dest="version", type=qr_version, default=None, metavar="N",
               help="QR version 1-40 (default: the smallest that holds the data)")
    ecc = CARVE_DEFAULTS.symbol.ecc
    parser.add_argument("--ecc", default=ecc, choices=ECC_LEVELS, help=f"error-correction level (default {ecc})")


def add_check_render(parser) -> None:
    """``--px-per-module`` and ``--spp``: the final path render that is decoded."""
    spp = CARVE_DEFAULTS.render.spp
    parser.add_argument("--px-per-module", type=_px_per_module, default=DEFAULT_PX_PER_MODULE, metavar="PX",
                        help=f"pixels a module of render.png, {MIN_PX_PER_MODULE}-{MAX_PX_PER_MODULE} "
                             f"(default {DEFAULT_PX_PER_MODULE})")
    parser.add_argument("--spp", type=positive_int, default=spp, metavar="N",
                        help=f"samples per pixel of the path render (default {spp})")


def add_rays(parser) -> None:
    """``--rays N``: ray directions a sample in the depth loop (default: the material's)."""
    parser.add_argument("--rays", type=int, default=CARVE_DEFAULTS.n_rays, metavar="N",
                        help=f"ray directions a sample in the depth loop (default {AO_N_RAYS}; {BOUNCE_N_RAYS} "
                             "for materials with inter-reflection)")


def add_seed(parser) -> None:
    """``--seed N``: the seed of every random choice, 0 to :data:`MAX_SEED`."""
    seed = CARVE_DEFAULTS.seed
    parser.add_argument("--seed", type=seed_type, default=seed, metavar="N",
                        help=f"seed of every random choice, 0 to {MAX_SEED} (default {seed})")


def add_json(parser, what: str, *, progress: bool = False) -> None:
    """``--json``: machine-readable output on stdout (and, for a command that draws one, no progress line)."""
    quiet = ", without the progress line" if progress else ""
    parser.add_argument("--json", action="store_true", help=f"print {what} as JSON on stdout{quiet}")


# --- argv preprocessing -----------------------------------------------------------------


def _single_value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Long option strings of ``parser`` that take exactly one value."""
    return {s for a in parser._actions if a.option_strings and a.nargs is None  # no public list of actions
            for s in a.option_strings if s.startswith("--")}


def _subcommands(parser: argparse.ArgumentParser) -> dict:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def join_negative_values(argv: Iterable[str], parser: argparse.ArgumentParser) -> list[str]:
    """``argv`` with ``--opt -1,2,3`` rewritten as ``--opt=-1,2,3`` for one-value options.

    argparse takes a token that starts with '-' for an option unless it is a plain negative
    number, so ``--at -12.3,4,5`` fails with "expected one argument"; joined, it parses.
    The options are those of the subcommand named in ``argv`` (unique prefixes match, as in
    argparse); tokens after ``--`` are left alone.
    """
    argv = list(argv)
    options, commands = _single_value_options(parser), _subcommands(parser)
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        if token == "--":
            out.extend(argv[i:])
            break
        if token in commands:  # from here on, the subcommand's options
            options, commands = _single_value_options(commands[token]), _subcommands(commands[token])
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if nxt is not None and token.startswith("--") and "=" not in token and _NEGATIVE_VALUE.match(nxt):
            matches = {token} if token in options else {o for o in options if o.startswith(token)}
            if len(matches) == 1:
                out.append(f"{token}={nxt}")
                i += 2
                continue
        out.append(token)
        i += 1
    return out
