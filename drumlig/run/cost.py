"""What a run costs in CPU time, before it runs.

:func:`run_cost` / :func:`estimate_cost`: CPU time from particle-steps (particles x (rotation
steps + an estimate of the fill's steps, :func:`estimate_fill`)) and constants measured on a
2-core machine (:data:`DEFAULT_COST_MODEL`, provenance in :data:`MEASUREMENTS`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from drumlig.errors import DrumligError
from drumlig.render.record import RunRecord
from drumlig.render.scene import Scene, bed_area
from drumlig.run.state import read_status

__all__ = ["DEFAULT_COST_MODEL", "DT_EXPONENT", "MEASUREMENTS", "CostEstimate", "CostModel", "FillEstimate",
           "CostCheck", "RunCost", "bed_particles", "calibrate", "check_cost", "estimate_cost", "estimate_fill", "loop_samples", "measured_cpu",
           "run_cost", "unrecorded_cpu"]


@dataclass(frozen=True)
class CostModel:
    """CPU seconds of a run = sum over its phases of ``steps * step_overhead +
    particle_steps / throughput``, per core (CPU time, not wall time).

    The two phases differ: while filling, the walls stand still; while rotating, the drum
    and plate meshes move every step and the deck dumps frames.

    Provenance (LIGGGHTS-PUBLIC 3.8.0, Debian, this 2-core VM, one rank, measured by
    :func:`loop_samples` on the engine's ``Loop time of T on 1 procs for S steps with N
    atoms`` lines, each scaled by the run's CPU/wall ratio from ``getrusage`` because other
    jobs shared the machine): see :data:`MEASUREMENTS`.  docs/engine.md quotes about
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
docs/engine.md's ~3e6 particle-steps/s/core for a 20k drum agrees with the rotation
fit.  Whole-run check: run_cost(small_scene()) = 9.8 s against 8.9 s measured.
Re-measure: run scenes, then fit loop_samples() of their log.liggghts the same way.
"""

DEFAULT_COST_MODEL = CostModel(
    fill_throughput=3.59e6,
    fill_step_overhead=3.4e-5,
    rotation_throughput=2.95e6,
    rotation_step_overhead=1.57e-4,
    provenance="measured 2026-12-12 on this 2-core VM, 1 rank; see drumlig.run.cost.MEASUREMENTS",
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
    a pour found no room for a bead, or ``max_pours`` were poured (the deck's four exits).  ``derived``: ``scene.derive()``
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
        band_top = bottom + d.pour_layer
        region = (above(outer, inner, bottom) - above(outer, inner, band_top)) * length
        centres = above(outer - r, inner + r, bottom + r) - above(outer - r, inner + r, band_top - r)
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
    if scene.fill.trim == "count":  # the deck keeps exactly this many
        return d.n_particles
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


def measured_cpu(run_dir: str | Path) -> float | None:
    """CPU seconds a finished run took over all its engine sessions (``status.json``:
    ``cpu_time_s`` of the last session and of every earlier one in ``history``), or ``None``
    for a run that is not done or recorded no CPU time."""
    record = read_status(run_dir) or {}
    if record.get("state") != "done" or record.get("cpu_time_s") is None:
        return None
    return float(sum(float(s.get("cpu_time_s") or 0.0) for s in _sessions(record)))


def unrecorded_cpu(record: dict[str, Any] | None) -> float:
    """Core-seconds of the engine sessions in a ``status.json`` record that recorded no CPU time,
    estimated as their wall time times their ranks (a rank of this engine keeps its core busy).

    A session's CPU time comes from its runner's rusage, so a runner killed with the machine
    leaves none. The current session of a run still going has none yet either, and is not
    counted. Kept apart from :func:`measured_cpu`, which sums what was measured."""
    if not record:
        return 0.0
    sessions = _sessions(record)[1:] if record.get("state") == "running" else _sessions(record)
    total = 0.0
    for s in sessions:
        if not isinstance(s, dict) or s.get("cpu_time_s") is not None:
            continue
        wall, ranks = _float(s.get("wall_time_s")), _float(s.get("np"))
        if math.isfinite(wall):
            total += wall * (int(ranks) if math.isfinite(ranks) and ranks >= 1 else 1)
    return total


def _sessions(record: dict[str, Any]) -> list[Any]:
    """A status record's engine sessions: the last one (the record itself), then its history."""
    return [record] + list(record.get("history") or [])


def _float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


@dataclass(frozen=True)
class CostCheck:
    """The CPU finished runs took against what a model predicts for their scenes."""

    n_runs: int
    measured: float   # CPU-s, all sessions of every run
    predicted: float  # CPU-s, the model's

    @property
    def factor(self) -> float:
        """measured / predicted (NaN without a run)."""
        return self.measured / self.predicted if self.n_runs and self.predicted > 0 else math.nan


def check_cost(run_dirs: Iterable[str | Path], model: CostModel = DEFAULT_COST_MODEL) -> CostCheck:
    """Measured against predicted CPU over the finished runs among ``run_dirs`` (the others,
    and folders of another drumlig version, are left out)."""
    measured = predicted = 0.0
    n = 0
    for run_dir in run_dirs:
        cpu = measured_cpu(run_dir)
        if cpu is None or cpu <= 0:
            continue
        try:
            cost = run_cost(RunRecord.load(run_dir).scene, model).cpu_seconds
        except DrumligError:
            continue
        measured, predicted, n = measured + cpu, predicted + cost, n + 1
    return CostCheck(n, measured, predicted)


def calibrate(run_dirs: Iterable[str | Path], model: CostModel = DEFAULT_COST_MODEL) -> CostModel:
    """``model`` scaled to this machine by the user's own finished runs.

    The factor is the CPU the finished runs among ``run_dirs`` took over what ``model``
    predicts for their scenes (:func:`check_cost`; one factor for both phases: what changes
    from one machine to another is the speed of a core).  Without a finished run ``model``
    comes back as it is; its ``provenance`` says which it is.
    """
    check = check_cost(run_dirs, model)
    if not math.isfinite(check.factor):
        return model
    factor, n, measured, modelled = check.factor, check.n_runs, check.measured, check.predicted
    return replace(
        model,
        fill_throughput=model.fill_throughput / factor,
        fill_step_overhead=model.fill_step_overhead * factor,
        rotation_throughput=model.rotation_throughput / factor,
        rotation_step_overhead=model.rotation_step_overhead * factor,
        provenance=(f"calibrated on {n} finished run(s) here: {measured:.0f} CPU-s measured against "
                    f"{modelled:.0f} predicted, x{factor:.3g} the built-in model"),
    )
