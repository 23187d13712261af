"""Fidelity presets: named bundles of the knobs that trade accuracy for CPU time.

A preset only sets scene inputs (drum length and ends, time-step fraction, rolling resistance,
revolutions, ring dumps), so a run rendered with ``--fidelity draft`` is described, identified
and reproduced by its ``scene.toml`` like any other; explicit command-line options override the
preset's values. What a preset costs and loses is measured on the validation map
(``bench/fidelity_map.py``, ``docs/fidelity.md``): at every point, relative L2 errors of the
ring speed and packing profiles against that point's reference (``standard``: the full drum with
end plates, dt = 0.1 t_c, 4 revolutions), with their seed-to-seed spreads, and the reference's
CPU over the preset's. The worst case over the points measured so far is kept in the package
(:data:`MEASURED_FILE`) and printed by ``drumlig render --fidelity X``."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from importlib import resources
from typing import Any

from drumlig.errors import ConfigError
from drumlig.render.scene import Scene

__all__ = ["FIDELITIES", "DEFAULT_FIDELITY", "CUSTOM", "Fidelity", "apply_fidelity", "fidelity_of", "get_fidelity",
           "measured_worst_case"]

_SECTIONS = ("geometry", "numerics", "output")


def _frozen(mapping: Mapping[str, Any]) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class Fidelity:
    """One preset.

    Attributes
    ----------
    name : str
        What ``--fidelity`` takes.
    summary : str
        One line: what it is for. What it was measured to cost and lose is
        :func:`measured_worst_case`, from the validation map.
    drum_diameters : float or None
        Shorten the drum to this many mean bead diameters (never lengthen it): the preset is
        then the same for the paper's scene and for a smaller one.
    max_revolutions : float or None
        Cap the revolutions simulated (never raise them), for the same reason.
    geometry, numerics, output : mapping
        Overrides of the fields of those scene sections.
    """

    name: str
    summary: str
    drum_diameters: float | None = None
    max_revolutions: float | None = None
    geometry: Mapping[str, Any] = field(default_factory=dict)
    numerics: Mapping[str, Any] = field(default_factory=dict)
    output: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for section in _SECTIONS:
            object.__setattr__(self, section, _frozen(getattr(self, section)))

    def overrides(self) -> dict[str, dict[str, Any]]:
        """The preset as ``{section: {field: value}}`` (only non-empty sections)."""
        return {s: dict(getattr(self, s)) for s in _SECTIONS if getattr(self, s)}


FIDELITIES: Mapping[str, Fidelity] = MappingProxyType({
    f.name: f
    for f in (
        Fidelity(
            "draft",
            "regime maps and trends: a periodic slab 5 diameters thick with rolling resistance 0.1, "
            "dt 0.2 t_c, 3 revolutions",
            drum_diameters=5.0,
            max_revolutions=3.0,
            geometry={"ends": "periodic"},
            numerics={"dt_fraction": 0.2, "rolling_friction": 0.1},
        ),
        Fidelity(
            "fast",
            "the full drum with end plates at a coarser step: dt 0.2 t_c, no rolling resistance, "
            "3 revolutions (1 transient)",
            max_revolutions=3.0,
            geometry={"ends": "plates"},
            numerics={"dt_fraction": 0.2, "rolling_friction": 0.0},
        ),
        Fidelity(
            "standard",
            "no change: the scene's own values (the defaults: full drum with plates, dt 0.1 t_c, "
            "4 revolutions)",
        ),
        Fidelity(
            "paper",
            "the one-point study's reference, and the map's check of standard's step: dt 0.05 t_c "
            "and 72 ring dumps per revolution (on the default full drum with plates, 4 revolutions)",
            numerics={"dt_fraction": 0.05},
            output={"ring_dumps_per_revolution": 72},
        ),
    )
})

DEFAULT_FIDELITY = "standard"


def get_fidelity(name: str) -> Fidelity:
    """The preset called ``name``; :class:`ConfigError` naming the allowed ones otherwise."""
    try:
        return FIDELITIES[name]
    except KeyError:
        raise ConfigError(f"--fidelity {name!r} is unknown; allowed: {', '.join(FIDELITIES)}") from None


def apply_fidelity(scene: Scene, name: str) -> Scene:
    """``scene`` with the preset ``name``'s values set (ConfigError for an unknown name)."""
    preset = get_fidelity(name)
    overrides = preset.overrides()
    if preset.drum_diameters is not None:
        length = min(scene.geometry.drum_length, preset.drum_diameters * 2 * scene.particles.radius)
        overrides.setdefault("geometry", {})["drum_length"] = length
    if preset.max_revolutions is not None:
        revolutions = min(scene.numerics.revolutions, preset.max_revolutions)
        overrides.setdefault("numerics", {})["revolutions"] = revolutions
    sections = {s: dataclasses.replace(getattr(scene, s), **values) for s, values in overrides.items()}
    return scene.replace(**sections)


#: The label of a scene whose knobs match no preset (a preset changed by explicit options).
CUSTOM = "custom"

#: The scene fields the presets govern: ``(section, field)``.
_KNOBS = (("geometry", "ends"), ("geometry", "drum_length"), ("numerics", "dt_fraction"),
          ("numerics", "rolling_friction"), ("numerics", "revolutions"),
          ("output", "ring_dumps_per_revolution"))


def _knobs(scene: Scene) -> tuple[Any, ...]:
    return tuple(getattr(getattr(scene, section), name) for section, name in _KNOBS)


def fidelity_of(scene: Scene) -> str:
    """The preset whose values ``scene`` carries, or :data:`CUSTOM`.

    A scene is at preset ``X`` (other than ``standard``) when applying ``X`` to it changes
    nothing, i.e. it carries the preset's values. It is at ``standard`` when it carries none of
    the other presets' settings: the default time-step fraction, rolling resistance, ends and ring
    dumps (the drum's length and the revolutions stay the scene's own, as ``standard`` keeps
    them). Anything else -- a preset with an explicit option overriding one of its values -- is
    ``custom``. The label is computed from the inputs alone, so runs rendered before it was
    recorded get one too.
    """
    for name in FIDELITIES:
        if name != DEFAULT_FIDELITY and _knobs(apply_fidelity(scene, name)) == _knobs(scene):
            return name
    default = Scene()
    same = [getattr(getattr(scene, s), f) == getattr(getattr(default, s), f)
            for s, f in _KNOBS if (s, f) not in {("geometry", "drum_length"), ("numerics", "revolutions")}]
    return DEFAULT_FIDELITY if all(same) else CUSTOM


#: Package file with each preset's measured worst case over the validation map, written by
#: ``bench/fidelity_map.py table`` (``docs/fidelity.md``).
MEASURED_FILE = "fidelity_measured.json"


def _measured() -> dict[str, Any]:
    try:
        text = resources.files("drumlig.render").joinpath(MEASURED_FILE).read_text()
    except (FileNotFoundError, OSError):
        return {}
    return json.loads(text)


def _g(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def _ratio_range(low: float | None, high: float | None) -> str:
    return _g(low) if low == high else f"{_g(low)}-{_g(high)}"


def measured_worst_case(name: str) -> str:
    """One line: the measured worst case of preset ``name`` over the validation map.

    ``name`` may be :data:`CUSTOM` (then: nothing was measured for it). The numbers are those
    of ``drumlig/render/fidelity_measured.json``: errors are relative L2 errors of the ring speed
    and packing profiles against the map's reference at each point, seed means with their
    seed-to-seed spread, and the CPU ratio is the reference's CPU over the preset's.
    """
    if name == CUSTOM:
        return "custom fidelity (a preset changed by explicit options): its accuracy was not measured"
    data = _measured()
    entry = data.get("presets", {}).get(name)
    if not entry:
        return f"fidelity {name}: not measured on the validation map yet (docs/fidelity.md)"
    of = f"{entry['points']} of {data['points_planned']} validation points"
    if entry.get("reference"):
        return (f"fidelity {name}: the validation map's reference ({of}; seed-to-seed difference, the floor of "
                f"every error: speed {_g(entry['speed_floor'])}, packing {_g(entry['packing_floor'])})")
    return (f"fidelity {name}: measured worst case over {of}: speed profile error {_g(entry['speed_err'])} "
            f"(seed spread {_g(entry['speed_spread'], 2)}, at {entry['speed_point']}), packing "
            f"{_g(entry['packing_err'])} (spread {_g(entry['packing_spread'], 2)}, at {entry['packing_point']})"
            f"{_beyond_noise(entry)}; CPU {_ratio_range(entry['cpu_ratio_min'], entry['cpu_ratio_max'])}x less than "
            f"the reference; regime agrees at {entry['regime_agrees']}/{entry['points']} (docs/fidelity.md)")


def _beyond_noise(entry: dict) -> str:
    """How often the errors stood above their noise floors (seed and revolution spreads)."""
    speed, packing = entry.get("speed_beyond_noise"), entry.get("packing_beyond_noise")
    if speed is None or packing is None:
        return ""
    if speed == packing == 0:
        return ", every error within the noise (no measurable difference at any point)"
    return f", beyond the noise at {speed} (speed) and {packing} (packing) of {entry['points']} points"
