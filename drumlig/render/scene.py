"""The scene: every number a deck or an analysis uses, validated, derived and recorded.

A :class:`Scene` holds the *inputs* (frozen dataclasses, paper defaults); :meth:`Scene.derive`
computes everything that follows from them (speeds, fill, contact parameters, time step,
step plan) into a :class:`Derived` record. Both go into ``scene.toml`` in the run folder,
with a stable id computed from the inputs alone, so two renders of the same inputs share
an id whatever the drumlig version (what was *run*, inputs plus templates plus drumlig's
version, is the deck id of :func:`drumlig.render.folder.deck_identity`).

:meth:`Scene.validate` (:mod:`drumlig.render.validate`) bounds every number by what the
engine and the machine can take; :meth:`Scene.derive` (:mod:`drumlig.render.derive`) computes
the rest.  The names a scene may take are in :mod:`drumlig.render.choices`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from drumlig import __version__
from drumlig.errors import ConfigError
from drumlig.files import plain, read_toml
from drumlig.render.choices import CONFIGS, DT_FRACTION_LIMIT, DUMP_EXTENSIONS, ENDS
from drumlig.render.contact import GLASS, PLEXIGLASS, Material
from drumlig.render.derive import Derived, derive_scene
from drumlig.render.heat import Heat
from drumlig.render.geometry import (
    bed_area,
    disk_area_below,
    froude_from_omega,
    omega_from_froude,
)
from drumlig.render.seeds import class_seeds, next_prime
from drumlig.render.validate import is_number, show_value, validate_scene

#: Names other modules have always taken from here.
__all__ = [
    "CONFIGS", "DT_FRACTION_LIMIT", "DUMP_EXTENSIONS", "ENDS", "Derived", "Fill", "Geometry", "Heat", "Motion",
    "Numerics", "Output", "Particles", "Scene", "bed_area", "class_seeds", "disk_area_below",
    "environment_versions", "froude_from_omega", "next_prime", "omega_from_froude", "small_scene",
]

#: Fields added after drumlig 0.2, with the behaviour drumlig had before them: a scene at that
#: value has the id it had before the field existed, so existing run folders and sweeps still
#: match, and a recorded scene that lacks the field was rendered with that value
#: (:meth:`Scene.from_record`). ``fill.trim`` has defaulted to "count" since 0.4; before, every
#: bed was height-trimmed.
_ID_NEUTRAL_DEFAULTS = {("output", "dump_format"): "binary", ("fill", "pour_layer"): 0.0,
                        ("fill", "trim"): "height", ("fill", "bed_packing"): 0.55}


# ---------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    """Drum and pipe. Lengths in m.

    ``ratio`` is Rd/Rp; ``config`` names it (C0..C3) or is ``"custom"``.
    ``ends="plates"`` closes the drum with two end plates turning with it;
    ``"periodic"`` makes the axis periodic (a slab: no plates).
    """

    drum_radius: float = 0.2
    drum_length: float = 0.16
    config: str = "C2"
    ratio: float = 10.0
    ends: str = "plates"

    @classmethod
    def from_config(cls, config: str, **kwargs: Any) -> "Geometry":
        if config not in CONFIGS:
            raise ConfigError(f"--cfg {config!r} is unknown; allowed: {', '.join(CONFIGS)}")
        return cls(config=config, ratio=CONFIGS[config], **kwargs)

    @property
    def pipe_radius(self) -> float:
        return self.drum_radius / self.ratio


@dataclass(frozen=True)
class Particles:
    """Beads: mean radius (m), relative half-width of the uniform spread, size classes."""

    radius: float = 0.004
    spread: float = 0.10
    size_classes: int = 5
    material: Material = GLASS

    def class_radii(self) -> np.ndarray:
        """Radii of equally likely size classes approximating the uniform spread, shape (n,).

        Midpoints of n equal slices of [r(1-s), r(1+s)], so the mean radius is exact.
        """
        n = self.size_classes
        k = np.arange(n)
        return self.radius * (1 - self.spread + self.spread * (2 * k + 1) / n)

    @property
    def radius_max(self) -> float:
        return float(self.class_radii().max())

    @property
    def radius_min(self) -> float:
        return float(self.class_radii().min())

    @property
    def mean_volume(self) -> float:
        """Mean sphere volume over the classes, m^3."""
        return float(np.mean(4 / 3 * np.pi * self.class_radii() ** 3))


@dataclass(frozen=True)
class Motion:
    """Drum speed, stored as its Froude number (rpm and omega are derived)."""

    froude: float = 0.134

    @classmethod
    def from_rpm(cls, rpm: float, drum_radius: float) -> "Motion":
        if not (is_number(rpm) and math.isfinite(rpm) and rpm > 0):
            raise ConfigError(f"--rpm {rpm!r} must be a finite number > 0")
        return cls(froude=froude_from_omega(rpm * 2 * math.pi / 60, drum_radius))


@dataclass(frozen=True)
class Fill:
    """Fill height h0 = beta Rp above the drum centre, and how the deck reaches it.

    The deck pours in stages: each fills the empty drum above the highest particle (plus a
    gap of one diameter) to ``insert_fraction`` by volume and lets it fall, until the bed's
    top stands ``overfill`` diameters above h0 (or ``max_pours`` stages were poured). It then
    settles, trims the bed and settles again.

    ``trim="count"`` (the default) keeps ``bed_packing x bed volume below h0 / mean bead
    volume`` beads, so the count is set by the scene alone, not by how densely the pour
    happened to pack: h0 is the height the bed has at ``bed_packing``, the packing measured
    while the drum turns (a still poured bed is denser and stands lower; docs/deck.md, "Fill").
    ``trim="height"`` (drumlig before 0.4) deletes every particle whose centre lies above h0,
    so the still surface lands on h0 and the count follows the pour (docs/engine.md: a poured
    bed's packing is not predictable to better than a diameter). ``packing_guess`` estimates
    the count of a height trim for the record. ``pour_layer`` pours bands that many mean
    diameters thick (0: the whole empty drum), which packs the bed denser.
    """

    beta: float = 0.5
    packing_guess: float = 0.60
    overfill: float = 2.0
    insert_fraction: float = 0.25
    max_pours: int = 40
    pour_layer: float = 0.0
    trim: str = "count"
    bed_packing: float = 0.55


@dataclass(frozen=True)
class Numerics:
    """Every numerical choice, named, with its default.

    Parameters
    ----------
    dt_fraction : float
        Time step as a fraction of the smallest contact time in the scene.
    stiffness_scale : float
        Factor on both Young's moduli (softer: longer step, more overlap).
    mixing_rule : {"mean", "min_angle"}
        Friction mixing: the paper's average, or Yade's smaller friction angle.
    rolling_friction : float
        Coefficient of the constant-torque rolling resistance (0: none, as the paper).
    mesh_size : float
        Target facet size of the wall meshes, m.
    min_segments : int
        Fewest facets around any circle.
    skin_fraction : float
        Neighbour skin as a fraction of the mean radius (0.5 was fastest here).
    settle_time : float
        Simulated time after the final trim, before rotation, s.
    revolutions : float
        Drum revolutions to simulate.
    transient_revolutions : float
        Revolutions the analysis skips by default (flow establishing itself).
    seed : int
        Root of the engine's random seeds (each made a prime > 10000).
    """

    dt_fraction: float = 0.1
    stiffness_scale: float = 1.0
    mixing_rule: str = "mean"
    rolling_friction: float = 0.0
    mesh_size: float = 0.02
    min_segments: int = 48
    skin_fraction: float = 0.5
    settle_time: float = 0.3
    revolutions: float = 4.0
    transient_revolutions: float = 1.0
    seed: int = 10007


@dataclass(frozen=True)
class Output:
    """Dump plan: frames per revolution of the ring region and of the whole bed."""

    ring_dumps_per_revolution: int = 36
    full_dumps_per_revolution: int = 4
    restarts_per_revolution: int = 2
    thermo_per_revolution: int = 50
    mesh_dumps: bool = False
    dump_columns: tuple[str, ...] = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "radius")
    #: ``binary`` (LAMMPS binary frames, ``*.bin``: compact and fast to read) or ``text``
    #: (``*.dump``: what LPP/pizza and other text-dump tools read).
    dump_format: str = "binary"

    @property
    def dump_extension(self) -> str:
        """The file extension of the dumps: ``bin`` or ``dump``."""
        return DUMP_EXTENSIONS[self.dump_format]


@dataclass(frozen=True)
class Scene:
    """All inputs of one run."""

    geometry: Geometry = field(default_factory=Geometry)
    particles: Particles = field(default_factory=Particles)
    wall: Material = PLEXIGLASS
    motion: Motion = field(default_factory=Motion)
    fill: Fill = field(default_factory=Fill)
    numerics: Numerics = field(default_factory=Numerics)
    output: Output = field(default_factory=Output)
    #: Heat conduction (docs/heat.md); ``None``, the default, renders no heat fix at all.
    heat: Heat | None = None

    # -- identity ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Inputs as nested plain types (TOML/JSON ready); no ``heat`` key without heat."""
        data = plain(dataclasses.asdict(self))
        if self.heat is None:  # a scene without heat keeps the id and the record it had before [heat]
            del data["heat"]
        return data

    @property
    def id(self) -> str:
        """Stable 12-hex id of the inputs (sha256 of their canonical JSON)."""
        data = self.to_dict()
        for (section, key), default in _ID_NEUTRAL_DEFAULTS.items():
            if data[section].get(key) == default:  # added later: old scenes keep their id
                del data[section][key]
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @property
    def name(self) -> str:
        """Default run-folder name, e.g. ``C2_fr0.134_b0.50``."""
        cfg = self.geometry.config if self.geometry.config != "custom" else f"R{self.geometry.ratio:.3g}"
        return f"{cfg}_fr{self.motion.froude:.3f}_b{self.fill.beta:.2f}"

    def replace(self, **sections: Any) -> "Scene":
        """A copy with whole sections replaced."""
        return replace(self, **sections)

    def updated(self, **changes: Mapping[str, Any]) -> "Scene":
        """A copy with some fields of some sections replaced, the rest of each section kept.

        ``scene.updated(numerics={"revolutions": 2.0}, fill={"beta": -0.5})``.

        Parameters
        ----------
        **changes : mapping of str to mapping
            Section name (``geometry``, ``fill``, ``numerics``, ...) to ``{field: new value}``.

        Raises
        ------
        ConfigError
            A name that is not a section, or a field its section does not have.
        """
        sections = {}
        for name, values in changes.items():
            section = getattr(self, name, None)
            if not dataclasses.is_dataclass(section):
                raise ConfigError(f"scene section {name!r}: not a section with fields of its own")
            known = [f.name for f in fields(section)]
            unknown = sorted(set(values) - set(known))
            if unknown:
                raise ConfigError(f"[{name}] has no field {unknown[0]!r}; its fields: {', '.join(known)}")
            sections[name] = replace(section, **values)
        return replace(self, **sections)

    # -- checks and derived numbers ---------------------------------------------------------
    def validate(self, force: bool = False) -> None:
        """Raise :class:`ConfigError` naming the first bad value and the allowed range."""
        validate_scene(self, force)

    def derive(self) -> "Derived":
        """All derived numbers (validates first)."""
        self.validate(force=True)
        return derive_scene(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Scene":
        """Build from nested mappings (a scene TOML); unknown keys are errors."""
        return _scene_from_dict(data)

    @classmethod
    def from_record(cls, inputs: Mapping[str, Any]) -> "Scene":
        """Build from a run folder's recorded ``[inputs]``: a field added after the folder was
        rendered takes the value that reproduces how it was rendered, not today's default."""
        data = {name: dict(section) if isinstance(section, Mapping) else section for name, section in inputs.items()}
        for (section, key), value in _ID_NEUTRAL_DEFAULTS.items():
            if isinstance(data.get(section), dict):
                data[section].setdefault(key, value)
        return _scene_from_dict(data)

    @classmethod
    def from_toml(cls, path: str | Path) -> "Scene":
        data = read_toml(path, "scene file")
        try:
            return cls.from_dict(data.get("inputs", data))
        except ConfigError as exc:
            raise ConfigError(f"scene file {str(path)!r}: {exc}") from None


# ---------------------------------------------------------------------------------------
# Dict / TOML round trip
# ---------------------------------------------------------------------------------------


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _table(value: Any, where: str) -> Mapping[str, Any]:
    """``value`` if it is a TOML table; a one-line :class:`ConfigError` naming ``where`` otherwise."""
    if isinstance(value, Mapping):
        return value
    if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        got = f"an array of {len(value)} tables ([[{where}]])"
    else:
        got = repr(value)
    raise ConfigError(f"[{where}] must be a table (a [{where}] header with key = value lines), got {got}")


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    data = _table(data, where)
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"[{where}] has unknown key {unknown[0]!r}; allowed: {', '.join(known)}")
    kwargs = {}
    for key, value in data.items():
        default = _field_default(known[key])
        if dataclasses.is_dataclass(default):
            value = _table(value, f"{where}.{key}")
            kwargs[key] = _build(type(default), {**dataclasses.asdict(default), **value}, f"{where}.{key}")
        elif isinstance(default, tuple):
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{where}.{key}={value!r} must be a list of strings, e.g. {list(default)!r}")
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = _coerce(value, default, f"{where}.{key}")
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a required field missing
        raise ConfigError(f"[{where}] {exc}") from None


def _coerce(value: Any, default: Any, where: str) -> Any:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if (default is None or isinstance(default, float)) and number:
        try:
            return float(value)
        except OverflowError:  # a TOML integer of hundreds of digits
            raise ConfigError(f"{where}={show_value(value)} is too large for a number") from None
    if isinstance(default, bool) and isinstance(value, bool):
        return value
    if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, int) and number:
        return value
    if isinstance(default, str) and isinstance(value, str):
        return value
    kind = {None: "a number", float: "a number", bool: "true or false", int: "an integer", str: "a string"}
    raise ConfigError(f"{where}={show_value(value)} must be {kind.get(type(default) if default is not None else None, 'a ' + type(default).__name__)}")


def _scene_from_dict(data: Mapping[str, Any]) -> Scene:
    data = _table(data, "inputs")
    sections = {"geometry": Geometry, "particles": Particles, "wall": Material, "motion": Motion,
                "fill": Fill, "numerics": Numerics, "output": Output, "heat": Heat}
    unknown = sorted(set(data) - set(sections) - {"rpm"})
    if unknown:
        raise ConfigError(f"scene has unknown section {unknown[0]!r}; allowed: {', '.join(sections)}")
    kwargs: dict[str, Any] = {}
    for key, cls in sections.items():
        if key not in data:
            continue
        section = dict(_table(data[key], key))
        if key == "wall":
            kwargs[key] = _build(Material, {**dataclasses.asdict(PLEXIGLASS), **section}, key)
        elif key == "geometry" and "config" in section and "ratio" not in section:
            cfg = section["config"]
            if not isinstance(cfg, str) or cfg not in CONFIGS:
                raise ConfigError(f"geometry.config {cfg!r} is unknown; allowed: {', '.join(CONFIGS)}, or give ratio")
            kwargs[key] = _build(cls, {**section, "ratio": CONFIGS[cfg]}, key)
        elif key == "motion" and "rpm" in section:
            rpm = _coerce(section.pop("rpm"), None, "motion.rpm")
            if section:
                raise ConfigError("[motion] give either froude or rpm, not both")
            drum = kwargs.get("geometry", Geometry()).drum_radius
            kwargs[key] = Motion.from_rpm(rpm, drum)
        else:
            kwargs[key] = _build(cls, section, key)
    return Scene(**kwargs)


def environment_versions() -> dict[str, str]:
    """Versions recorded beside every render."""
    return {"drumlig": __version__, "python": sys.version.split()[0], "numpy": np.__version__}


def small_scene(**overrides: Any) -> Scene:
    """A few-hundred-particle scene that runs in seconds: Rd 5 cm, three diameters long.

    The demo and the engine tests use it; ``overrides`` replace whole sections (and
    :meth:`Scene.updated` single fields). Two choices keep it cheap, both measured on it
    (``bench/small_scene.py``, docs/engine.md): the walls have 24 facets around each circle
    (the default 48 made 3.1 x the triangles and a rotation step about 1.4 x dearer; the
    facets sag 0.1 bead radius), and the pour stops one diameter above h0 instead of two (the
    last pours of a 12-diameter drum add three to eight beads each: at beta 0.5, 8 or 9 pours
    instead of 14 to 21, the bed's count within 6 beads).
    """
    base = Scene(
        geometry=Geometry(drum_radius=0.05, drum_length=0.024, config="C0", ratio=CONFIGS["C0"]),
        motion=Motion(froude=0.134),
        fill=Fill(beta=0.5, overfill=1.0),
        numerics=Numerics(mesh_size=0.016, min_segments=24, settle_time=0.2, revolutions=1.0,
                          transient_revolutions=0.0),
    )
    return base.replace(**overrides)
