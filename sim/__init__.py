"""sim: the physics of shadowqr (rays, ambient occlusion, bounced irradiance, ...)."""

from sim.irradiance import ambient_occlusion, irradiance
from sim.rays import RayEngine

__all__ = ["ambient_occlusion", "irradiance", "RayEngine"]
