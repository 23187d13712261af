"""The bed's central zone and its moving band, read off the section map.

The paper notes that as beta drops "the central zone shrinks progressively as the granular band
in motion at the edges of the drum enlarges slightly" (Section 3.1). It sees both by eye on its
velocity fields of every particle (its Fig. 2) and defines neither. drumlig measures two
readings of the words. Each splits the material of the section map into a central zone and a
band around it:

``slow`` (lab frame)
    The central zone is the material whose mean speed (the map's ``speed``, the mean of the
    grains' |v|, as a snapshot of the particles shows them) is below ``speed_fraction`` of the
    drum wall's speed omega Rd. It is the still eye of the bed, where the wall's lift and the flow
    down the surface cancel. The band is the material moving faster, along the wall and down
    the surface.
``plug`` (drum frame)
    The central zone is the material turning with the drum: its mean velocity relative to the
    drum's rigid rotation, ``|v - omega z x r|`` (in the plane), is below the same fraction of
    omega Rd. It is
    the bed's plug. The band is what moves against the drum: the flowing layers and the flow
    around the pipe.

Material is the cells whose solid fraction reaches ``threshold`` of the bulk (the outline's
level, :data:`drumlig.analyse.surface.OUTLINE_THRESHOLD`), so the dilute flow counts, and
whose mean velocity was measured. The drum turns counter-clockwise seen from +z
(docs/conventions.md). Areas are of the cross-section, in m^2.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from drumlig.analyse.fields.section import solid_fraction_grid
from drumlig.analyse.surface import OUTLINE_THRESHOLD
from drumlig.errors import ConfigError

#: Default speed limit of a central zone, as a fraction of the wall's speed omega Rd: slow
#: against the stream down the surface, which runs at a few times omega Rd (1.6 m/s against
#: 0.63 at C3 30 rpm beta 0.5). Chosen, and the claim's test written, before the claim's trends
#: were computed; read the claim at 0.15 and 0.35 too.
CORE_SPEED_FRACTION = 0.25


@dataclass(frozen=True)
class BedRegions:
    """The section map's material split two ways into a central zone and a band.

    Attributes
    ----------
    material_area : float
        Cross-section area of the material (m^2).
    slow_area : float
        Area of the lab-frame central zone: mean |v| below ``speed_fraction * omega * Rd`` (m^2).
    plug_area : float
        Area of the drum-frame central zone: speed relative to the drum's rotation below the same
        limit (m^2).
    speed_fraction, threshold_fraction : float
        The speed limit (fraction of omega Rd) and the material's level (fraction of the bulk
        solid fraction) the areas were read at.
    cell_size : float
        Edge of a section cell (m).
    """

    material_area: float
    slow_area: float
    plug_area: float
    speed_fraction: float
    threshold_fraction: float
    cell_size: float

    @property
    def slow_band_area(self) -> float:
        """The lab-frame band: material moving at least the speed limit (m^2)."""
        return self.material_area - self.slow_area

    @property
    def plug_band_area(self) -> float:
        """The drum-frame band: material moving against the drum (m^2)."""
        return self.material_area - self.plug_area

    def as_dict(self) -> dict[str, float]:
        return {**asdict(self), "slow_band_area": self.slow_band_area, "plug_band_area": self.plug_band_area}


def bed_regions(section: pd.DataFrame, bulk: float, omega: float, drum_radius: float, *,
                speed_fraction: float = CORE_SPEED_FRACTION, threshold: float = OUTLINE_THRESHOLD,
                cell_size: float | None = None) -> BedRegions:
    """Split a section map's material into the two readings of the central zone.

    Parameters
    ----------
    section : DataFrame
        ``section.csv`` (:meth:`~drumlig.analyse.fields.section.SectionField.to_dataframe`): one
        row per cell with ``x``, ``y`` (m), ``vx``, ``vy``, ``speed`` (m/s) and ``solid_fraction``.
    bulk : float
        The bulk solid fraction (``repose.json``'s ``bulk``).
    omega : float
        The drum's angular speed (rad/s), counter-clockwise seen from +z.
    drum_radius : float
        Rd (m).
    speed_fraction : float
        The central zone's speed limit, a fraction of omega Rd, in (0, 1).
    threshold : float
        The material's level, a fraction of ``bulk``, in (0, 1].
    cell_size : float, optional
        The map's exact cell edge (m); None reads it off the cell centres.

    Returns
    -------
    BedRegions

    Raises
    ------
    ConfigError
        On a limit outside its range, or a bulk, omega or radius that is not positive.
    AnalysisError
        If the table is not a square grid of equal cells.
    """
    _check_fraction("speed_fraction", speed_fraction, upper_open=True)
    _check_fraction("threshold", threshold, upper_open=False)
    for name, value in (("bulk", bulk), ("omega", omega), ("drum_radius", drum_radius)):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{name}={value!r} must be a positive number")
    _, _, mean_cell = solid_fraction_grid(section)  # refuses a table that is no square grid
    cell = mean_cell if cell_size is None else float(cell_size)
    x, y = section["x"].to_numpy(float), section["y"].to_numpy(float)
    vx, vy = section["vx"].to_numpy(float), section["vy"].to_numpy(float)
    measured = np.isfinite(vx) & np.isfinite(vy)
    material = measured & (section["solid_fraction"].to_numpy(float) >= threshold * bulk)
    limit = speed_fraction * omega * drum_radius
    speed = section["speed"].to_numpy(float)
    # the drum's rigid rotation at (x, y) is omega z x r = (-omega y, omega x)
    slip = np.hypot(vx + omega * y, vy - omega * x)
    area = cell * cell
    return BedRegions(material_area=float(material.sum() * area),
                      slow_area=float((material & (speed < limit)).sum() * area),
                      plug_area=float((material & (slip < limit)).sum() * area),
                      speed_fraction=float(speed_fraction), threshold_fraction=float(threshold),
                      cell_size=cell)


def _check_fraction(name: str, value: float, *, upper_open: bool) -> None:
    ok = math.isfinite(value) and 0 < value and (value < 1 if upper_open else value <= 1)
    if not ok:
        raise ConfigError(f"{name}={value!r} must lie in (0, 1{')' if upper_open else ']'}")
