"""The project's one error hierarchy.

Every failure a user can cause raises a subclass of :class:`ShadowQRError` whose
message says what to do. The CLI turns these into one line on stderr and exit code 2.
Expected outcomes (a fit that did not converge, a code that did not decode) are
results, not exceptions.
"""

from __future__ import annotations

__all__ = [
    "ShadowQRError",
    "InputError",
    "MeshError",
    "PlacementError",
    "PayloadError",
    "ProfileError",
    "PhotoError",
    "BackendUnavailable",
]


class ShadowQRError(Exception):
    """Base of every error a user of shadowqr can cause."""


class InputError(ShadowQRError, ValueError):
    """An argument is out of range, of the wrong shape, or of an unknown name."""


class MeshError(InputError):
    """A mesh cannot be used: not a triangle mesh, empty, open where closed is needed."""


class PlacementError(InputError):
    """A code placement is off the mesh, self-occluded, too steep or too thin."""


class PayloadError(InputError):
    """A payload does not fit the asked QR version and error level."""


class ProfileError(InputError):
    """A material profile is malformed or unknown."""


class PhotoError(InputError):
    """A photograph cannot be analysed (unreadable, clipped, plate not found)."""


class BackendUnavailable(ShadowQRError, RuntimeError):
    """An optional backend (a decoder, a renderer) is not installed here."""
