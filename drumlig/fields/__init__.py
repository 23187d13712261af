"""Binned fields of a drum frame, freud-style: parameters at construction, ``compute`` returns self.

* :mod:`drumlig.fields.voxel`: solid volume of spheres inside bins, counted on voxels.
* :mod:`drumlig.fields.annulus`: :class:`AnnulusLattice`, solid volume of spheres in the sectors of
  the ring, exact across it and along z, on rays in theta (the ring's default).
* :mod:`drumlig.fields.ring`: :class:`RingField` (one frame) and :class:`RingAverage` (per revolution,
  then over revolutions) in the ring of interest around the pipe.
* :mod:`drumlig.fields.section`: :class:`SectionField`, the time-averaged cross-section map, and its
  angle of repose.
"""

from drumlig.fields.annulus import AnnulusLattice
from drumlig.fields.ring import PACKING_METHODS, RingAverage, RingField, free_fall_speed, theta_degrees
from drumlig.fields.section import ReposeFit, SectionField
from drumlig.fields.voxel import (
    DEFAULT_EDGE_SUBSAMPLES,
    DEFAULT_VOXEL_FRACTION,
    BoxBins,
    ColumnCache,
    annular_sector_volume,
    default_voxel_size,
    sphere_volume_in_bins,
    voxel_counts_in_bins,
)

__all__ = [
    "PACKING_METHODS",
    "AnnulusLattice",
    "DEFAULT_EDGE_SUBSAMPLES",
    "DEFAULT_VOXEL_FRACTION",
    "BoxBins",
    "ColumnCache",
    "ReposeFit",
    "RingAverage",
    "RingField",
    "SectionField",
    "annular_sector_volume",
    "default_voxel_size",
    "free_fall_speed",
    "sphere_volume_in_bins",
    "theta_degrees",
    "voxel_counts_in_bins",
]
