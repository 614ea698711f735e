"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
import math

__all__ = ["vector3"]


def vector3(text: str) -> tuple[float, float, float]:
    """argparse type: ``"x,y,z"`` as three finite floats."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected three finite numbers x,y,z, got {text!r}")
    return values
