"""The bed's central zone and the band in motion around it, read off the section map.

The paper notes that as beta drops "the central zone shrinks progressively as the granular band
in motion at the edges of the drum enlarges slightly" (Section 3.1). It sees both by eye on its
lab-frame velocity fields of every particle (its Fig. 2) and defines neither. drumlig reads them
in that frame: the **central zone** (the slow eye) is the material whose mean velocity, the
stationary field's ``|(vx, vy)|``, is below ``speed_fraction`` of the drum wall's speed omega Rd:
the still middle of the bed, where the wall's lift and the flow down the surface cancel. The
**band** is the rest of the material, moving along the wall and down the surface. The band
holds most of the material, so its *share* is what can move "slightly" while the eye's moves
much: the paper study tests the eye's share of the material (bench/paper_study.py).

A second partition is measured beside it, in the drum's frame: the **plug**, the material
turning with the drum (its mean velocity relative to the drum's rigid rotation,
``|v - omega z x r|``, below the same limit). It is the classic passive region of a rotating
drum, not a reading of the paper's words: it lies along the wall (its mean radius was 0.68-0.86
Rd at the certain calls of the 30 campaign maps of 2026-12-25, 0.95 on the shearing bed of C0
20 rpm beta -0.5; its complement's 0.46-0.68 Rd), where the paper puts the band. Within
``speed_fraction`` Rd of the axis any slow material counts as plug, which on the small pipes
(C1, C3) includes open bed around the pipe.

The speed limit is absolute, so a bed turning with the drum within ``speed_fraction`` Rd of the
axis counts as slow eye as well: on the small pipes (C1, C3) a fuller bed covers more of that
disc, which raises the eye's share with the fill (the paper study's claim reads against that).

Material is the cells whose solid fraction reaches ``threshold`` of the bulk (the outline's
level, :data:`drumlig.analyse.surface.OUTLINE_THRESHOLD`), so the dilute flow counts, and whose
mean velocity was measured. The drum turns counter-clockwise seen from +z
(docs/conventions.md). Areas are of the cross-section, in m^2.

The mean velocity, not the map's ``speed`` (the mean of the grains' |v|), marks the eye: the
grains' fluctuation keeps ``speed`` at about twice the mean velocity on the line where the lift
and the flow cancel, so on ``speed`` the eye is empty at 10 rpm on the small pipes and, on the
big one, mostly the stagnant grains on the pipe's uphill face.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from drumlig.analyse.fields.section import solid_fraction_grid
from drumlig.analyse.surface import OUTLINE_THRESHOLD
from drumlig.errors import ConfigError
from drumlig.render.validate import is_number

#: Default speed limit of the central zone, as a fraction of the wall's speed omega Rd: slow
#: against the stream down the surface, which runs at a few times omega Rd (1.6 m/s against
#: 0.63 at C3 30 rpm beta 0.5). Chosen before the claim's trends were computed; the paper study
#: reads the claim at 0.15 and 0.35 too.
CORE_SPEED_FRACTION = 0.25
#: The relative difference allowed between a given cell and the map's mean centre spacing.
_CELL_TOLERANCE = 1e-6


@dataclass(frozen=True)
class BedRegions:
    """The section map's material split into the central zone and its band (and the plug).

    Attributes
    ----------
    material_area : float
        Cross-section area of the material (m^2).
    slow_area : float
        Area of the central zone, the slow eye: mean velocity below ``speed_fraction * omega *
        Rd`` (m^2).
    plug_area : float
        Area of the plug: mean velocity relative to the drum's rotation below the same limit (m^2).
    slow_radius, plug_radius : float
        Mean distance of the eye's and the plug's cells from the axis (m); NaN when empty.
    speed_fraction, threshold_fraction : float
        The speed limit (fraction of omega Rd) and the material's level (fraction of the bulk
        solid fraction) the areas were read at.
    cell_size : float
        Edge of a section cell (m).
    """

    material_area: float
    slow_area: float
    plug_area: float
    slow_radius: float
    plug_radius: float
    speed_fraction: float
    threshold_fraction: float
    cell_size: float



def bed_regions(section: pd.DataFrame, bulk: float, omega: float, drum_radius: float, *,
                speed_fraction: float = CORE_SPEED_FRACTION, threshold: float = OUTLINE_THRESHOLD,
                cell_size: float | None = None) -> BedRegions:
    """Split a section map's material into the central zone, its band, and the plug.

    Parameters
    ----------
    section : DataFrame
        ``section.csv`` (:meth:`~drumlig.analyse.fields.section.SectionField.to_dataframe`): one
        row per cell with ``x``, ``y`` (m), ``vx``, ``vy`` (m/s) and ``solid_fraction``.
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
        The map's exact cell edge (m), within a relative 1e-6 of its centres' spacing; None reads
        it off the centres.

    Returns
    -------
    BedRegions

    Raises
    ------
    ConfigError
        On a limit outside its range, a bulk, omega, radius or cell that is not a positive number,
        or a cell unlike the map's.
    AnalysisError
        If the table is not a square grid of equal cells.
    """
    _check_fraction("speed_fraction", speed_fraction, upper_open=True)
    _check_fraction("threshold", threshold, upper_open=False)
    for name, value in (("bulk", bulk), ("omega", omega), ("drum_radius", drum_radius)):
        _check_positive(name, value)
    _, _, mean_cell = solid_fraction_grid(section)  # refuses a table that is no square grid
    cell = mean_cell if cell_size is None else _given_cell(cell_size, mean_cell)
    x, y = section["x"].to_numpy(float), section["y"].to_numpy(float)
    vx, vy = section["vx"].to_numpy(float), section["vy"].to_numpy(float)
    measured = np.isfinite(vx) & np.isfinite(vy)
    material = measured & (section["solid_fraction"].to_numpy(float) >= threshold * bulk)
    limit = speed_fraction * omega * drum_radius
    slow = material & (np.hypot(vx, vy) < limit)
    # the drum's rigid rotation at (x, y) is omega z x r = (-omega y, omega x)
    plug = material & (np.hypot(vx + omega * y, vy - omega * x) < limit)
    r = np.hypot(x, y)
    area = cell * cell
    return BedRegions(material_area=float(material.sum() * area), slow_area=float(slow.sum() * area),
                      plug_area=float(plug.sum() * area), slow_radius=_mean_or_nan(r[slow]),
                      plug_radius=_mean_or_nan(r[plug]), speed_fraction=float(speed_fraction),
                      threshold_fraction=float(threshold), cell_size=cell)


def _mean_or_nan(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else math.nan


def _given_cell(cell_size: float, mean_cell: float) -> float:
    _check_positive("cell_size", cell_size)
    if abs(cell_size - mean_cell) > _CELL_TOLERANCE * mean_cell:
        raise ConfigError(f"cell_size={cell_size!r} is not the map's cell: its centres are {mean_cell:.6g} m apart")
    return float(cell_size)


def _check_positive(name: str, value: float) -> None:
    if not (is_number(value) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{name}={value!r} must be a positive number")


def _check_fraction(name: str, value: float, *, upper_open: bool) -> None:
    ok = is_number(value) and math.isfinite(value) and 0 < value and (value < 1 if upper_open else value <= 1)
    if not ok:
        raise ConfigError(f"{name}={value!r} must lie in (0, 1{')' if upper_open else ']'}")
