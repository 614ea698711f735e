"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
import math

__all__ = ["vector3", "bounces_type", "positive_mm", "CONVERGED_WORDS"]

#: Words that ask for converged bounces (None).
CONVERGED_WORDS = ("converged", "none")


def vector3(text: str) -> tuple[float, float, float]:
    """argparse type: ``"x,y,z"`` as three finite floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers x,y,z, got {text!r}")
    return values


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

    def parse(text: str):
        if text in words:
            return text
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"expected a length in mm > 0{choices}, got {text!r}")
        return value

    return parse
