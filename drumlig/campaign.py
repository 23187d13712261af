"""Campaigns: a sweep grid rendered into a folder of runs, many runs at once, and their cost.

* **Grid** -- :func:`parse_values` / :func:`parse_names` read CLI axis values (``10,20,30``,
  ``-1:2:0.5`` ranges inclusive of the end within rounding, or both mixed:
  ``0,0.5:1.5:0.5``); :func:`cartesian_grid` makes the product of the axes;
  :func:`grid_from_toml` reads a file holding a list of scene tables instead.
* **Sweep** -- :func:`sweep` turns every grid point into a :class:`~drumlig.scene.Scene`
  (through a ``build`` callable the caller supplies, e.g. the CLI's ``scene_from_options``),
  renders the valid ones with :func:`drumlig.workspace.render_run` and reports the rest:
  invalid for the geometry (``ConfigError``, with its reason), already rendered with the
  same scene id (skipped), a folder of that name holding a *different* scene (refused),
  duplicates of an earlier point.  It never aborts on one point.
* **Cost** -- :func:`run_cost` / :func:`estimate_cost`: CPU time from particle-steps
  (particles x (rotation steps + an estimate of the fill's steps)) and constants measured on
  this machine (:data:`DEFAULT_COST_MODEL`, provenance in :class:`CostModel`).
* **Many runs** -- :func:`run_many` runs every pending or resumable run of a folder with at
  most ``jobs`` at once, each through :class:`drumlig.runner.LocalRunner`; done runs are
  skipped and interrupted/killed ones resumed, so a killed campaign picks up where it
  stopped; one failure does not stop the others, and every failure is returned with its
  reason.  Progress goes to a callback (the CLI draws it); nothing here prints.

Fidelity presets (``--fidelity``) live in :mod:`drumlig.fidelity`; the ``build`` callable applies
them.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .files import read_toml, tomllib
from .errors import ConfigError, DrumligError, RunFolderError
from .scene import Scene, bed_area

__all__ = [
    "DEFAULT_COST_MODEL",
    "MEASUREMENTS",
    "CampaignEvent",
    "CampaignStop",
    "CampaignResult",
    "CostEstimate",
    "CostModel",
    "FillEstimate",
    "GridPoint",
    "RunCost",
    "RunOutcome",
    "SweepEntry",
    "SweepReport",
    "bed_particles",
    "cartesian_grid",
    "check_cores",
    "estimate_cost",
    "estimate_fill",
    "grid_from_toml",
    "loop_samples",
    "parse_names",
    "parse_values",
    "plan_many",
    "run_cost",
    "run_many",
    "scene_from_table",
    "sweep",
]

# ---------------------------------------------------------------------------------------
# Grid
# ---------------------------------------------------------------------------------------

_RANGE_ROUND = 12  # significant digits kept on range values (0.1 + 0.2 -> 0.3)


def _number(text: str, option: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{option}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{option}: {text!r} is not a finite number")
    return value


def _tidy(value: float) -> float:
    """Round away float noise: 12 significant digits, -0.0 -> 0.0."""
    if value == 0:
        return 0.0
    digits = _RANGE_ROUND - 1 - int(math.floor(math.log10(abs(value))))
    return round(value, digits) + 0.0


def parse_values(text: str | Sequence[float], option: str = "value") -> list[float]:
    """Numbers from a list (``10,20,30``), an inclusive range ``a:b:step`` (``-1:2:0.5`` gives
    -1, -0.5, ..., 2; ``b`` counts when it lies within 1e-9 steps of the grid), or a mix.

    Duplicates are dropped (first kept).  Raises :class:`ConfigError` naming ``option``."""
    if not isinstance(text, str):
        return list(dict.fromkeys(_tidy(float(v)) for v in text))
    values: list[float] = []
    items = [item.strip() for item in text.split(",")]
    if not any(items):
        raise ConfigError(f"{option}: no values given")
    for item in items:
        if not item:
            raise ConfigError(f"{option}: empty item in {text!r}")
        if ":" in item:
            parts = item.split(":")
            if len(parts) != 3:
                raise ConfigError(f"{option}: range {item!r} must be start:stop:step (inclusive of stop)")
            a, b, step = (_number(p, option) for p in parts)
            if step == 0:
                raise ConfigError(f"{option}: range {item!r} has step 0")
            if (b - a) * step < 0:
                raise ConfigError(f"{option}: range {item!r} never reaches {parts[1]} with step {parts[2]}")
            n = int(math.floor((b - a) / step + 1e-9)) + 1
            if n > 100_000:
                raise ConfigError(f"{option}: range {item!r} has {n} values; that is surely a typo")
            values += [_tidy(a + i * step) for i in range(n)]
        else:
            values.append(_tidy(_number(item, option)))
    return list(dict.fromkeys(values))


def parse_names(text: str | Sequence[str], option: str = "name", allowed: Iterable[str] | None = None) -> list[str]:
    """Names from a comma-separated list (``C0,C1``), checked against ``allowed`` if given."""
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else [str(n) for n in text]
    if not names or not all(names):
        raise ConfigError(f"{option}: empty name in {text!r}")
    if allowed is not None:
        allowed = list(allowed)
        for n in names:
            if n not in allowed:
                raise ConfigError(f"{option} {n!r} is unknown; allowed: {', '.join(allowed)}")
    return list(dict.fromkeys(names))


@dataclass(frozen=True)
class GridPoint:
    """One point of a sweep: option values (``cfg``, ``rpm``, ``beta``, ... as the CLI names
    them) and/or a scene table (from a grid file) laid over the base scene, and an optional
    run-folder name."""

    options: Mapping[str, Any] = field(default_factory=dict)
    table: Mapping[str, Any] | None = None
    name: str | None = None
    index: int = 0

    @property
    def label(self) -> str:
        if self.table is not None:
            text = _flat_label(self.table)
            return f"#{self.index} {text}" if text else f"#{self.index}"
        return " ".join(f"{k}={_fmt(v)}" for k, v in self.options.items())


def _fmt(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _flat_label(table: Mapping[str, Any], prefix: str = "") -> str:
    words = []
    for k, v in table.items():
        if isinstance(v, Mapping):
            words.append(_flat_label(v, f"{k}."))
        else:
            words.append(f"{prefix}{k}={_fmt(v)}")
    return " ".join(w for w in words if w)


def cartesian_grid(axes: Mapping[str, Sequence[Any] | None]) -> list[GridPoint]:
    """The product of the axes, in the order given (the last axis varies fastest).

    Axes that are ``None`` or empty are left out (the base scene's value then applies)."""
    used = {k: list(v) for k, v in axes.items() if v is not None and len(v) > 0}
    if not used:
        return [GridPoint({}, index=0)]
    keys = list(used)
    return [GridPoint(dict(zip(keys, combo)), index=i) for i, combo in enumerate(itertools.product(*used.values()))]


def grid_from_toml(path: str | Path) -> list[GridPoint]:
    """Grid points from a TOML file holding a list of scene tables::

        [[scene]]
        name = "C1_slow"              # optional run-folder name
        geometry = { config = "C1" }
        motion = { rpm = 10 }         # or froude = ...
        fill = { beta = 0.5 }

    Each table uses the sections of ``scene.toml``'s ``[inputs]`` and is laid over the base
    scene (the CLI's other options): what a table leaves out keeps the base value."""
    path = Path(path)
    data = read_toml(path, "grid file")
    key = "scene" if "scene" in data else "scenes" if "scenes" in data else None
    if key is None or not isinstance(data[key], list) or not data[key]:
        raise ConfigError(f"grid file {str(path)!r} must hold a list of scene tables ([[scene]] ...)")
    extra = sorted(set(data) - {key})
    if extra:
        raise ConfigError(f"grid file {str(path)!r}: unknown top-level key {extra[0]!r} (only [[scene]] tables)")
    points = []
    for i, table in enumerate(data[key]):
        if not isinstance(table, Mapping):
            raise ConfigError(f"grid file {str(path)!r}: entry {i} is not a table")
        table = dict(table)
        name = table.pop("name", None)
        if name is not None and (not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.+-]+", name)):
            raise ConfigError(f"grid file {str(path)!r}: entry {i} name {name!r} must be a plain folder name")
        points.append(GridPoint({}, table=table, name=name, index=i))
    return points


def scene_from_table(base: Scene, table: Mapping[str, Any]) -> Scene:
    """``base`` with the sections of ``table`` laid over it (a grid-file entry).

    A table's ``geometry.config`` without ``ratio`` sets the ratio of that configuration;
    a table's ``motion.rpm`` replaces the base Froude number."""
    merged = base.to_dict()
    for section, values in table.items():
        if not isinstance(values, Mapping):
            raise ConfigError(f"[{section}] must be a table of values, got {values!r}")
        values = dict(values)
        if section not in merged:
            merged[section] = values  # Scene.from_dict names the unknown section
            continue
        current = dict(merged[section])
        if section == "geometry" and "config" in values and "ratio" not in values:
            current.pop("ratio", None)
        if section == "motion" and "rpm" in values:
            current.pop("froude", None)
        current.update(values)
        merged[section] = current
    return Scene.from_dict(merged)


# ---------------------------------------------------------------------------------------
# Cost model
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CostModel:
    """CPU seconds of a run = sum over its phases of ``steps * step_overhead +
    particle_steps / throughput``, per core (CPU time, not wall time).

    The two phases differ: while filling, the walls stand still; while rotating, the drum
    and plate meshes move every step and the deck dumps frames.

    Provenance (LIGGGHTS-PUBLIC 3.8.0, Debian, this 2-core VM, one rank, measured by
    :func:`loop_samples` on the engine's ``Loop time of T on 1 procs for S steps with N
    atoms`` lines, each scaled by the run's CPU/wall ratio from ``getrusage`` because other
    jobs shared the machine): see :data:`MEASUREMENTS`.  LIGGGHTS-NOTES.md quotes about
    3e6 particle-steps/s/core for a 20k-particle rotating drum, which the rotating
    throughput below agrees with to within the spread between runs.
    """

    fill_throughput: float
    fill_step_overhead: float
    rotation_throughput: float
    rotation_step_overhead: float
    provenance: str = ""
    #: A particle-step costs ``(dt_fraction / 0.1) ** dt_exponent`` times one at 0.1 t_c: longer
    #: steps move beads further, so the neighbour lists are rebuilt more often (docs/fidelity.md).
    dt_exponent: float = 0.0
    reference_dt_fraction: float = 0.1

    def seconds(self, phase: str, steps: float, particle_steps: float, dt_fraction: float | None = None) -> float:
        overhead, throughput = ((self.fill_step_overhead, self.fill_throughput) if phase == "fill"
                                else (self.rotation_step_overhead, self.rotation_throughput))
        # the per-step overhead (moving meshes, output) does not depend on the step's length
        factor = 1.0 if dt_fraction is None else (dt_fraction / self.reference_dt_fraction) ** self.dt_exponent
        return steps * overhead + factor * particle_steps / throughput


#: Cost of a step against the time-step fraction, fitted to the fidelity study's paper-scale runs
#: (the same 23k-bead scene at dt 0.05, 0.1 and 0.2 t_c; docs/fidelity.md).
DT_EXPONENT = 0.43

#: The measurements behind :data:`DEFAULT_COST_MODEL`.
MEASUREMENTS = """\
Measured 2026-12-12 on this machine (2 vCPUs, Debian 12, LIGGGHTS-PUBLIC 3.8.0, 1 rank,
other engineers' jobs sharing it: load ~3, so CPU time from getrusage(RUSAGE_CHILDREN) of
the engine, not wall time).  Each engine `run` chunk ("Loop time of T on 1 procs for S
steps with N atoms", read by loop_samples) scaled by its run's CPU/loop-wall ratio
(0.64-0.68), then fitted per phase as cpu = S * overhead + S * N / throughput
(least squares on relative error):

  scene (C0, beta 0.5, Fr 0.134)             atoms  CPU s  fill chunks  rotation steps
  small_scene() (Rd 0.05, L 0.024, 1 rev)      182    8.9       14          15270
  Rd 0.1, L 0.08, 0.5 rev, settle 0.1 s       2078   16.0        4          10797
  Rd 0.1, L 0.24, 0.3 rev, settle 0.1 s       7038   43.2        4           6479

  fill:     throughput 3.59e6 particle-steps/s, overhead 3.4e-5 s/step (22 chunks,
            residuals within +-20 %, mostly +-10 %)
  rotation: throughput 2.95e6 particle-steps/s, overhead 1.57e-4 s/step (3 runs, residuals
            1 %, 4 %, 4 %); per-particle rates 0.83, 2.53, 2.66 M/s: the fixed cost of the
            moving meshes dominates a few-hundred-bead drum
LIGGGHTS-NOTES.md's ~3e6 particle-steps/s/core for a 20k drum agrees with the rotation
fit.  Whole-run check: run_cost(small_scene()) = 9.8 s against 8.9 s measured.
Re-measure: run scenes, then fit loop_samples() of their log.liggghts the same way.
"""

DEFAULT_COST_MODEL = CostModel(
    fill_throughput=3.59e6,
    fill_step_overhead=3.4e-5,
    rotation_throughput=2.95e6,
    rotation_step_overhead=1.57e-4,
    provenance="measured 2026-12-12 on this 2-core VM, 1 rank; see drumlig.campaign.MEASUREMENTS",
    dt_exponent=DT_EXPONENT,
)

# Random sequential addition: jamming coverage of equal disks in a plane (0.547) -- the most
# a single layer poured by insert/pack (overlapcheck yes) reaches.
_RSA_DISKS = 0.547


@dataclass(frozen=True)
class FillEstimate:
    """The deck's fill (pour stages, settle, trim, settle) replayed geometrically.

    ``stages`` pours of ``pour_stage_steps`` each, then two settles; ``particle_steps``
    counts the particles present during each of those steps."""

    stages: int
    steps: int
    particle_steps: float
    peak_particles: int


def estimate_fill(scene: Scene, derived: Any = None) -> FillEstimate:
    """How long the deck's pour loop runs, replayed without the engine.

    Each pour fills the empty part of the fill region above the highest particle (plus a
    gap) to ``insert_fraction`` by volume -- or to as many beads as random sequential
    addition can place there when the region is only a few layers thick (as in the small
    scene) -- and the poured beads settle at ``packing_guess``.  Pours stop when the bed's
    top passes ``pour_top_target``, the next pour region would lie above the fill ceiling,
    or ``max_pours`` were poured (the deck's three exits).  ``derived``: ``scene.derive()``
    if the caller has it."""
    d = derived if derived is not None else scene.derive()
    g, p, f = scene.geometry, scene.particles, scene.fill
    r, r_max, v = p.radius, p.radius_max, p.mean_volume
    margin = 1.2 * r_max
    outer, inner = g.drum_radius - margin, g.pipe_radius + margin
    ceiling = outer - 2 * r_max
    length = g.drum_length - (2 * margin if g.ends == "plates" else 0.0)
    z_centres = max(length - 2 * r, 0.0)
    layers = 1.0 + z_centres / (2 * r)  # layers of centres (staggered when under two)
    packing = f.packing_guess * _plate_factor(scene)

    def above(r_out: float, r_in: float, y: float) -> float:
        return max(math.pi * (r_out**2 - r_in**2) - bed_area(r_out, r_in, y), 0.0)

    bottom, top = d.pour_first_bottom, -g.drum_radius
    solid, n_total, stages, psteps = 0.0, 0, 0, 0.0
    while stages < f.max_pours and bottom <= ceiling:
        region = above(outer, inner, bottom) * length
        centres = above(outer - r, inner + r, bottom + r)
        n_new = min(f.insert_fraction * region / v, layers * _RSA_DISKS * centres / (math.pi * r**2))
        n_new = max(int(n_new), 0)
        stages += 1
        n_total += n_new
        psteps += n_total * d.pour_stage_steps
        solid += n_new * v
        # settled height: the bed's cross-section below `top` holds the solid at packing_guess
        top = _height_for_area(g.drum_radius, g.pipe_radius, solid / (packing * g.drum_length))
        if top > d.pour_top_target or n_new == 0:
            break
        bottom = top + d.pour_gap
    n_bed = bed_particles(scene, d)
    peak = max(n_total, n_bed)
    psteps += d.settle_steps * (peak + n_bed)
    return FillEstimate(stages, stages * d.pour_stage_steps + 2 * d.settle_steps, psteps, peak)


#: Loss of packing next to each end plate, in diameters of bed length (the ordered, looser
#: first layer).  Fitted to the small scene (3 diameters long): 182 beads below h0 where
#: packing_guess predicts 218, i.e. a factor 1 - 0.5 d / L.
PLATE_PACKING_LOSS = 0.5


def _plate_factor(scene: Scene) -> float:
    if scene.geometry.ends != "plates":
        return 1.0
    d_over_l = 2 * scene.particles.radius / scene.geometry.drum_length
    return max(0.3, 1.0 - PLATE_PACKING_LOSS * d_over_l)


def bed_particles(scene: Scene, derived: Any = None) -> int:
    """Expected beads in the trimmed bed: ``derived.n_particles`` (packing_guess) less the
    end plates' looser layers (:data:`PLATE_PACKING_LOSS`)."""
    d = derived if derived is not None else scene.derive()
    return int(round(d.n_particles * _plate_factor(scene)))


def _height_for_area(rd: float, rp: float, area: float) -> float:
    """The surface height y whose annulus cross-section below it is ``area`` (bisection)."""
    lo, hi = -rd, rd
    if area <= 0:
        return lo
    if area >= bed_area(rd, rp, rd):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if bed_area(rd, rp, mid) < area:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class RunCost:
    """Cost of one run: particle count, step counts, particle-steps, CPU seconds (one core)."""

    name: str
    n_particles: int
    fill_steps: int
    rotation_steps: int
    particle_steps: float
    cpu_seconds: float


@dataclass(frozen=True)
class CostEstimate:
    """Sum over runs; ``cpu_seconds`` is core-seconds (wall time x cores if perfectly parallel)."""

    runs: tuple[RunCost, ...]
    model: CostModel

    @property
    def n_runs(self) -> int:
        return len(self.runs)

    @property
    def particle_steps(self) -> float:
        return sum(r.particle_steps for r in self.runs)

    @property
    def cpu_seconds(self) -> float:
        return sum(r.cpu_seconds for r in self.runs)

    @property
    def cpu_hours(self) -> float:
        return self.cpu_seconds / 3600.0

    def wall_seconds(self, cores: int, efficiency: float = 1.0) -> float:
        """Wall time on ``cores`` cores at parallel ``efficiency`` (1: perfect)."""
        return self.cpu_seconds / max(cores, 1) / efficiency


def run_cost(scene: Scene, model: CostModel = DEFAULT_COST_MODEL) -> RunCost:
    """Particle-steps and CPU seconds of one run of ``scene`` (validates it)."""
    d = scene.derive()
    fill = estimate_fill(scene, d)
    n = bed_particles(scene, d)
    rot_psteps = float(n) * d.rotation_steps
    f = scene.numerics.dt_fraction
    cpu = (model.seconds("fill", fill.steps, fill.particle_steps, f)
           + model.seconds("rotation", d.rotation_steps, rot_psteps, f))
    return RunCost(scene.name, n, fill.steps, d.rotation_steps, fill.particle_steps + rot_psteps, cpu)


def estimate_cost(scenes: Iterable[Scene | RunCost], model: CostModel = DEFAULT_COST_MODEL) -> CostEstimate:
    """The summed cost of running every scene once (a :class:`RunCost` is taken as it is)."""
    return CostEstimate(tuple(s if isinstance(s, RunCost) else run_cost(s, model) for s in scenes), model)


_LOOP_RE = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def loop_samples(log_text: str) -> list[tuple[float, int, int, int]]:
    """``(wall_seconds, procs, steps, atoms)`` of every ``run`` in a LIGGGHTS log: the data a
    :class:`CostModel` is fitted to (each line is one phase chunk: a pour, a settle, the
    rotation)."""
    return [(float(t), int(p), int(s), int(a)) for t, p, s, a in _LOOP_RE.findall(log_text) if int(s) > 0]


# ---------------------------------------------------------------------------------------
# Sweep
# ---------------------------------------------------------------------------------------

SWEEP_STATUSES = ("rendered", "would render", "exists", "invalid", "conflict", "duplicate")


@dataclass(frozen=True)
class SweepEntry:
    """What became of one grid point."""

    point: GridPoint
    status: str  # one of SWEEP_STATUSES
    path: Path | None = None
    scene_id: str | None = None
    reason: str = ""
    scene: Scene | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class SweepReport:
    entries: tuple[SweepEntry, ...]
    estimate: CostEstimate      # every valid run of the grid (rendered and existing)
    pending_estimate: CostEstimate  # those of them not done yet

    def with_status(self, *statuses: str) -> list[SweepEntry]:
        return [e for e in self.entries if e.status in statuses]

    @property
    def rendered(self) -> list[SweepEntry]:
        return self.with_status("rendered", "would render")

    @property
    def skipped(self) -> list[SweepEntry]:
        return self.with_status("exists", "invalid", "conflict", "duplicate")

    def counts(self) -> dict[str, int]:
        return {s: n for s in SWEEP_STATUSES if (n := len(self.with_status(s)))}


SceneBuilder = Callable[[Mapping[str, Any]], Scene]


def _existing_id(path: Path) -> str | None:
    from .workspace import RunRecord

    try:
        return RunRecord.load(path).id
    except (DrumligError, KeyError, OSError, tomllib.TOMLDecodeError):
        return None


def sweep(
    points: Sequence[GridPoint],
    build: SceneBuilder,
    out_dir: str | Path = "runs",
    *,
    templates: str | Path | None = None,
    mesh_cache: str | Path | None = None,
    dry_run: bool = False,
    cost_model: CostModel = DEFAULT_COST_MODEL,
) -> SweepReport:
    """Render the run folder of every valid grid point under ``out_dir``.

    ``build(options)`` makes a point's scene from its option values (``build({})`` the base
    scene a grid-file table is laid over).  A point whose scene is invalid
    (:class:`ConfigError`: e.g. beta too large for its configuration) is reported
    ``invalid`` with the reason; a folder that already holds the same scene id ``exists``
    (skipped); a folder of that name holding another id, or no readable ``scene.toml``, is a
    ``conflict`` (refused, left untouched); a point repeating an earlier one's scene is a
    ``duplicate``.  Two different scenes of this sweep that would share a default folder name
    are told apart by the scene id (``<name>_<id8>``).  ``dry_run`` renders nothing
    (``would render``).  Template errors and other failures of the renderer itself are
    raised: they would hit every point alike."""
    out_dir = Path(out_dir)
    entries: list[SweepEntry] = []
    seen_ids: dict[str, str] = {}
    claimed: dict[str, str] = {}  # folder name -> scene id claimed by this sweep
    base: Scene | None = None
    valid: list[tuple[Scene, Path]] = []
    for point in points:
        try:
            if point.table is not None:
                if base is None:
                    base = build({})
                scene = scene_from_table(base, point.table)
            else:
                scene = build(point.options)
            scene.validate()
        except ConfigError as exc:
            entries.append(SweepEntry(point, "invalid", reason=str(exc)))
            continue
        sid = scene.id
        if sid in seen_ids:
            entries.append(SweepEntry(point, "duplicate", scene_id=sid, reason=f"same scene as {seen_ids[sid]}", scene=scene))
            continue
        seen_ids[sid] = point.label
        name = point.name or scene.name
        if name in claimed and claimed[name] != sid:
            if point.name:
                entries.append(SweepEntry(point, "conflict", out_dir / name, sid,
                                          f"name {name!r} is given to another scene of this grid", scene))
                continue
            name = f"{name}_{sid[:8]}"
        claimed[name] = sid
        target = out_dir / name
        if target.exists():
            other = _existing_id(target)
            if other == sid:
                entries.append(SweepEntry(point, "exists", target, sid, "already rendered (same scene id)", scene))
                valid.append((scene, target))
            elif other is None:
                entries.append(SweepEntry(point, "conflict", target, sid, f"{target} exists and is not a run folder"
                                          " (no readable scene.toml); left untouched", scene))
            else:
                entries.append(SweepEntry(point, "conflict", target, sid, f"{target} holds scene {other}, not {sid};"
                                          " left untouched (remove it or render elsewhere)", scene))
            continue
        if dry_run:
            entries.append(SweepEntry(point, "would render", target, sid, scene=scene))
        else:
            from .workspace import render_run

            try:
                path = render_run(scene, out_dir, name=name, templates=templates, mesh_cache=mesh_cache)
            except RunFolderError as exc:  # appeared meanwhile (another sweep)
                entries.append(SweepEntry(point, "conflict", target, sid, str(exc), scene))
                continue
            entries.append(SweepEntry(point, "rendered", path, sid, scene=scene))
        valid.append((scene, target))
    costs = [(run_cost(s, cost_model), path) for s, path in valid]
    return SweepReport(
        tuple(entries),
        estimate_cost((c for c, _ in costs), cost_model),
        estimate_cost((c for c, path in costs if not _is_done(path)), cost_model),
    )


def _is_done(path: Path) -> bool:
    from .runner import run_state

    try:
        return path.exists() and run_state(path).state == "done"
    except DrumligError:
        return False


# ---------------------------------------------------------------------------------------
# Many runs
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunOutcome:
    """What :func:`run_many` did with one run folder.

    ``status``: ``done`` (ran to completion now), ``skipped`` (was done already, or failed
    earlier and ``retry_failed`` was off, or is being run by another process), ``failed``
    (with ``reason``), ``interrupted`` (the campaign was stopped; run it again to resume)."""

    run_dir: Path
    status: str
    reason: str = ""
    action: str = ""  # fresh, resume, or "" when nothing ran
    wall_time: float = 0.0


@dataclass(frozen=True)
class CampaignEvent:
    """Sent to the progress callback: ``kind`` is ``plan`` (``outcomes`` lists the runs
    that will not run, ``todo`` those that will), ``start``, ``progress`` (``progress`` is a
    :class:`drumlig.runner.Progress`) or ``finish`` (``outcome`` set)."""

    kind: str
    run_dir: Path | None = None
    action: str = ""
    progress: Any = None
    outcome: RunOutcome | None = None
    todo: tuple[Path, ...] = ()
    outcomes: tuple[RunOutcome, ...] = ()


@dataclass(frozen=True)
class CampaignResult:
    outcomes: tuple[RunOutcome, ...]
    interrupted: bool = False

    def with_status(self, status: str) -> list[RunOutcome]:
        return [o for o in self.outcomes if o.status == status]

    @property
    def failures(self) -> list[RunOutcome]:
        return self.with_status("failed")

    @property
    def ok(self) -> bool:
        return not self.interrupted and not self.failures and not self.with_status("interrupted")


class CampaignStop(Exception):
    """Raised from a run's progress callback to make the runner stop its engine (the
    runner records the run ``interrupted``, with this message)."""


def _signame(signalled: list[int]) -> str:
    if not signalled:
        return "a stop request"
    try:
        return signal.Signals(signalled[0]).name
    except ValueError:
        return f"signal {signalled[0]}"


def check_cores(jobs: int, np: int, force_cores: bool = False) -> None:
    """Refuse ``jobs * np`` above ``os.cpu_count()`` unless ``force_cores``."""
    if jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    if np < 1:
        raise ConfigError(f"--np must be >= 1, got {np}")
    cores = os.cpu_count() or 1
    if jobs * np > cores and not force_cores:
        raise ConfigError(
            f"--jobs {jobs} x --np {np} = {jobs * np} cores, but this machine has {cores}; "
            "lower them or pass --force-cores"
        )


def _terminate_engine(run_dir: Path) -> None:
    """SIGTERM the process group of the engine ``status.json`` names, if it is still that
    process (same start time) -- the runner then records the run ``killed``."""
    from .runner import read_status

    rec = read_status(run_dir) or {}
    pid, start = rec.get("engine_pid"), rec.get("engine_pid_start")
    if not pid or rec.get("state") != "running":
        return
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        if start is not None and int(stat.rsplit(")", 1)[1].split()[19]) != int(start):
            return  # pid reused
        os.killpg(int(pid), signal.SIGTERM)
    except (OSError, ValueError, IndexError):
        pass


def plan_many(root: str | Path, retry_failed: bool = False) -> tuple[list[tuple[Path, bool]], list[RunOutcome]]:
    """Which runs of ``root`` :func:`run_many` would run: ``([(run_dir, resume), ...],
    [outcomes of the runs it leaves alone])``.  Pending runs start fresh; interrupted and
    killed ones resume; failed ones are left (listed with their reason) unless
    ``retry_failed``; done ones, runs another process is running and runs a SLURM job
    still holds (:mod:`drumlig.slurm`) are skipped."""
    from .runner import run_state

    from .workspace import find_runs

    todo: list[tuple[Path, bool]] = []
    left: list[RunOutcome] = []
    for run_dir in find_runs(root):
        try:
            st = run_state(run_dir)
        except DrumligError as exc:
            left.append(RunOutcome(run_dir, "failed", f"cannot read its state: {exc}"))
            continue
        if st.state == "done":
            left.append(RunOutcome(run_dir, "skipped", "already done"))
        elif st.state == "running":
            left.append(RunOutcome(run_dir, "skipped", f"running elsewhere ({st.reason or 'pid ' + str(st.record.get('pid'))})"))
        elif st.state == "failed" and not retry_failed:
            left.append(RunOutcome(run_dir, "failed", f"failed earlier: {st.reason or 'no reason recorded'}"
                                   " (--retry-failed runs it again)"))
        elif (queued := _queued_in_slurm(run_dir)) is not None:
            left.append(RunOutcome(run_dir, "skipped", queued))
        else:
            todo.append((run_dir, st.state != "pending" or bool(st.restarts)))
    return todo, left


def _queued_in_slurm(run_dir: Path) -> str | None:
    """Why not to run ``run_dir`` here: SLURM still holds a task for it; else ``None``."""
    from .slurm import ACTIVE_STATES, SLURM_FILE, slurm_job_state

    if not (run_dir / SLURM_FILE).is_file():
        return None
    st = slurm_job_state(run_dir)
    if st is not None and st.state in ACTIVE_STATES:
        return f"already queued: SLURM job {st.task_id} {st.state}"
    return None


def run_many(
    root: str | Path,
    *,
    jobs: int = 1,
    np: int = 1,
    force_cores: bool = False,
    retry_failed: bool = False,
    runner: Any = None,
    progress: Callable[[CampaignEvent], None] | None = None,
    handle_signals: bool = True,
    stop_grace: float = 15.0,
) -> CampaignResult:
    """Run every pending or resumable run under ``root`` with at most ``jobs`` at once, each
    on ``np`` ranks, through ``runner`` (default :class:`drumlig.runner.LocalRunner`).

    Resumable as a whole: the plan comes from the folders' files (:func:`plan_many`), so
    calling it again after a crash or a kill skips the done runs and resumes the others.
    A run that fails is recorded (its ``status.json`` says why) and the others go on; the
    result lists every failure with its reason.  On SIGINT/SIGTERM (when called from the
    main thread with ``handle_signals``) no new run starts, the running engines are stopped
    at their next thermo row and recorded ``interrupted`` (one still silent after
    ``stop_grace`` seconds gets SIGTERM and is recorded ``killed``: resumable as well), and
    the result has ``interrupted=True``.

    Raises :class:`ConfigError` when ``jobs * np`` exceeds the machine's cores (unless
    ``force_cores``), :class:`RunFolderError` when ``root`` holds no runs."""
    check_cores(jobs, np, force_cores)
    todo, left = plan_many(root, retry_failed)
    if not todo and not left:
        raise RunFolderError(f"{str(root)!r} holds no run folders")
    if runner is None:
        from .runner import LocalRunner

        runner = LocalRunner(handle_signals=False)
    emit = progress or (lambda event: None)
    emit(CampaignEvent("plan", todo=tuple(p for p, _ in todo), outcomes=tuple(left)))

    stop = threading.Event()
    outcomes: dict[Path, RunOutcome] = {o.run_dir: o for o in left}

    def one(run_dir: Path, resume: bool) -> RunOutcome:
        action = "resume" if resume else "fresh"
        if stop.is_set():
            return RunOutcome(run_dir, "interrupted", "campaign stopped before it started", "")
        emit(CampaignEvent("start", run_dir, action=action))

        def on_progress(p: Any) -> None:
            if stop.is_set():
                raise CampaignStop(f"the campaign got {_signame(signalled)}; run it again to resume")
            emit(CampaignEvent("progress", run_dir, action=action, progress=p))

        t0 = time.monotonic()
        try:
            result = runner.run(run_dir, np=np, resume=resume, progress=on_progress)
        except CampaignStop:
            return RunOutcome(run_dir, "interrupted", "campaign stopped; run again to resume", action,
                              time.monotonic() - t0)
        except KeyboardInterrupt as exc:  # RunInterrupted from a runner that handles signals
            return RunOutcome(run_dir, "interrupted", str(exc), action, time.monotonic() - t0)
        except DrumligError as exc:
            return RunOutcome(run_dir, "failed", str(exc), action, time.monotonic() - t0)
        except Exception as exc:  # a bug must not take the other runs down
            return RunOutcome(run_dir, "failed", f"{type(exc).__name__}: {exc}", action, time.monotonic() - t0)
        if getattr(result, "skipped", False):
            return RunOutcome(run_dir, "skipped", getattr(result, "note", "") or "already done", action)
        if stop.is_set() and getattr(result, "state", "done") != "done":
            return RunOutcome(run_dir, "interrupted", "campaign stopped", action, time.monotonic() - t0)
        return RunOutcome(run_dir, "done", "", action, getattr(result, "wall_time", time.monotonic() - t0))

    old_handlers: dict[int, Any] = {}
    signalled: list[int] = []

    def on_signal(signum: int, frame: Any) -> None:
        signalled.append(signum)
        stop.set()

    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, on_signal)
    try:
        stopped_at: float | None = None
        escalated = False
        with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="drumlig-run") as pool:
            queue = list(todo)
            running: dict[Future, Path] = {}
            while queue or running:
                while queue and len(running) < jobs and not stop.is_set():
                    run_dir, resume = queue.pop(0)
                    running[pool.submit(one, run_dir, resume)] = run_dir
                if stop.is_set():
                    for run_dir, _ in queue:
                        outcomes[run_dir] = RunOutcome(run_dir, "interrupted", "campaign stopped before it started")
                    queue.clear()
                if not running:
                    break
                if stop.is_set():
                    if stopped_at is None:
                        stopped_at = time.monotonic()
                    elif time.monotonic() - stopped_at > stop_grace and not escalated:
                        # an engine printing no thermo row would not see the stop: signal it
                        escalated = True
                        for run_dir in running.values():
                            _terminate_engine(run_dir)
                done, _ = wait(running, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in done:
                    run_dir = running.pop(fut)
                    outcome = fut.result()
                    outcomes[run_dir] = outcome
                    emit(CampaignEvent("finish", run_dir, action=outcome.action, outcome=outcome))
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    return CampaignResult(tuple(outcomes[p] for p in sorted(outcomes)), interrupted=bool(signalled))
