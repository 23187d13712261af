"""The ``drumlig`` command: parsing and printing only; each command calls one library function.

Every :class:`~drumlig.errors.DrumligError` and every bad option becomes one line on stderr
and exit code 1, never a traceback.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from .errors import ConfigError, DrumligError
from .fidelity import DEFAULT_FIDELITY, FIDELITIES, apply_fidelity, get_fidelity
from .scene import CONFIGS, ENDS, Geometry, Motion, Scene, small_scene

FIDELITY_HELP = ("Fidelity preset, applied over --scene/--small and under the explicit options: "
                 + "; ".join(f"{f.name}: {f.summary}" for f in FIDELITIES.values())
                 + " (measured error and cost: docs/fidelity.md).")


def _fail(message: str) -> None:
    click.echo(f"drumlig: error: {message}", err=True)
    sys.exit(1)


# ---------------------------------------------------------------------------------------
# Scene options shared by render (and sweep)
# ---------------------------------------------------------------------------------------


def scene_from_options(
    scene_file: str | None = None,
    small: bool = False,
    fr: float | None = None,
    rpm: float | None = None,
    beta: float | None = None,
    cfg: str | None = None,
    ratio: float | None = None,
    drum_radius: float | None = None,
    drum_length: float | None = None,
    radius: float | None = None,
    spread: float | None = None,
    ends: str | None = None,
    numerics: dict[str, Any] | None = None,
    fidelity: str | None = None,
) -> Scene:
    """A scene from a file (or the defaults, or the small scene), then the fidelity preset, then
    the explicit options."""
    if fr is not None and rpm is not None:
        raise ConfigError("give either --fr or --rpm, not both")
    if cfg is not None and ratio is not None:
        raise ConfigError("give either --cfg or --ratio, not both")
    scene = Scene.from_toml(scene_file) if scene_file else (small_scene() if small else Scene())
    # the preset sizes the drum in bead diameters: it must see the beads asked for
    p = replace(scene.particles, **{k: v for k, v in {"radius": radius, "spread": spread}.items() if v is not None})
    scene = scene.replace(particles=p)
    if fidelity is not None:
        scene = apply_fidelity(scene, fidelity)
    g = scene.geometry
    if cfg is not None:
        g = Geometry.from_config(cfg, drum_radius=g.drum_radius, drum_length=g.drum_length, ends=g.ends)
    if ratio is not None:
        g = replace(g, config="custom", ratio=ratio)
    g = replace(
        g,
        **{k: v for k, v in {"drum_radius": drum_radius, "drum_length": drum_length, "ends": ends}.items() if v is not None},
    )
    motion = scene.motion
    if fr is not None:
        motion = Motion(froude=fr)
    elif rpm is not None:
        motion = Motion.from_rpm(rpm, g.drum_radius)
    fill = replace(scene.fill, beta=beta) if beta is not None else scene.fill
    num = replace(scene.numerics, **{k: v for k, v in (numerics or {}).items() if v is not None})
    return scene.replace(geometry=g, particles=p, motion=motion, fill=fill, numerics=num)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="drumlig")
def cli() -> None:
    """LIGGGHTS studies of a rotating drum around a fixed coaxial pipe."""


@cli.command()
@click.option("--scene", "scene_file", type=click.Path(dir_okay=False), help="Scene TOML; options below override it.")
@click.option("--small", is_flag=True, help="Start from the small test scene (Rd 5 cm, ~200 beads) instead of the paper's.")
@click.option("--fr", type=float, help="Froude number Rd omega^2 / g (0 < Fr < 1).")
@click.option("--rpm", type=float, help="Drum speed in rpm (instead of --fr).")
@click.option("--beta", type=float, help="Fill height h0 / Rp above the drum centre.")
@click.option("--cfg", type=str, help=f"Pipe configuration: {', '.join(f'{k} (Rd/Rp {v:.3g})' for k, v in CONFIGS.items())}.")
@click.option("--ratio", type=float, help="Explicit Rd/Rp instead of --cfg.")
@click.option("--drum-radius", type=float, help="Drum radius Rd, m (paper 0.2).")
@click.option("--drum-length", type=float, help="Drum length P, m (paper 0.16).")
@click.option("--radius", type=float, help="Mean particle radius, m (paper 0.004).")
@click.option("--spread", type=float, help="Relative half-width of the uniform radius spread (paper 0.1).")
@click.option("--ends", type=str, help=f"Drum ends: {' or '.join(ENDS)}.")
@click.option("--fidelity", type=str, help=FIDELITY_HELP)
@click.option("--dt-fraction", type=float, help="Time step as a fraction of the smallest contact time (default 0.1).")
@click.option("--stiffness-scale", type=float, help="Factor on both Young's moduli (default 1).")
@click.option("--mixing-rule", type=str, help="Friction mixing: mean (paper) or min_angle (Yade's code).")
@click.option("--rolling-friction", type=float, help="Rolling resistance coefficient (default 0: none).")
@click.option("--revolutions", type=float, help="Drum revolutions to simulate (default 4).")
@click.option("--settle-time", type=float, help="Settling time after the trim, s (default 0.3).")
@click.option("--mesh-size", type=float, help="Wall facet size, m (default 0.02).")
@click.option("--seed", type=int, help="Random seed root (default 10007).")
@click.option("--out", default="runs", show_default=True, type=click.Path(file_okay=False), help="Folder of run folders.")
@click.option("--name", type=str, help="Run folder name (default from cfg, Fr and beta).")
@click.option("--templates", type=click.Path(file_okay=False), help="User template folder overriding the package's.")
@click.option("--force", is_flag=True, help="Replace an existing run folder without results; admit an unsafe time step.")
def render(scene_file, small, fr, rpm, beta, cfg, ratio, drum_radius, drum_length, radius, spread, ends,
           fidelity, dt_fraction, stiffness_scale, mixing_rule, rolling_friction, revolutions, settle_time, mesh_size,
           seed, out, name, templates, force) -> None:
    """Write a run folder: deck, resume deck, meshes and scene.toml with every derived number."""
    from .workspace import render_run

    scene = scene_from_options(
        scene_file, small, fr, rpm, beta, cfg, ratio, drum_radius, drum_length, radius, spread, ends,
        numerics={"dt_fraction": dt_fraction, "stiffness_scale": stiffness_scale, "mixing_rule": mixing_rule,
                  "rolling_friction": rolling_friction, "revolutions": revolutions, "settle_time": settle_time,
                  "mesh_size": mesh_size, "seed": seed},
        fidelity=fidelity,
    )
    path = render_run(scene, out, name=name, force=force, templates=templates)
    d = scene.derive()
    click.echo(
        f"{path}  id {scene.id}  Fr {d.froude:.4g} ({d.rpm:.3g} rpm)  beta {scene.fill.beta:g}  "
        f"N~{d.n_particles}  dt {d.dt:.3g} s ({scene.numerics.dt_fraction:g} t_c)  "
        f"{d.steps_per_revolution} steps/rev, {d.steps_total} rotation steps"
    )


# ---------------------------------------------------------------------------------------
# analyse
# ---------------------------------------------------------------------------------------

_LENGTH_UNITS = {"mm": 1e-3, "m": 1.0}


def parse_length(text: str, option: str = "--voxel") -> float:
    """A length with its unit (``0.4mm``, ``8e-4 m``) in metres; ConfigError otherwise."""
    import re

    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(mm|m)\s*", str(text))
    if m is None:
        raise ConfigError(f"{option} {text!r}: expected a positive length with a unit, mm or m (e.g. 0.4mm)")
    value = float(m.group(1)) * _LENGTH_UNITS[m.group(2)]
    if not value > 0:
        raise ConfigError(f"{option} {text!r}: the length must be > 0")
    return value


class _ProgressBar:
    """A ``(done, total)`` callback drawing a tqdm bar on stderr, opened at the first call."""

    def __init__(self, quiet: bool, unit: str):
        self.quiet, self.unit, self.bar = quiet, unit, None

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit=self.unit, file=sys.stderr, leave=False, dynamic_ncols=True)
        self.bar.total = total
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _echo_run(result) -> None:
    z = result.zones
    call = result.regime
    click.echo(f"{result.run_dir}: {call.reason if call is not None else 'no regime call: ' + str(result.regime_error)}")
    if call is not None and "rev_agreement" in call.evidence:
        click.echo(f"  per revolution: {call.evidence.get('regime_per_rev')} (agreement {call.evidence['rev_agreement']:.0%})")
    z3 = f" ({z.zone3_start:g}..{z.zone3_end:g})" if z.zone3_extent > 0 else ""
    click.echo(f"  zone I peak {z.zone1_peak:.3g} at {z.zone1_angle:g} deg; zone II peak {z.zone2_peak:.3g} at "
               f"{z.zone2_angle:g} deg; zone III {z.zone3_extent:g} deg{z3}  (speeds / sqrt(2 g Rd))")
    angle = result.repose.get("angle")
    res = result.record["resolved"]
    click.echo(f"  {result.n_revolutions} revolution(s), {result.n_frames} ring frames, voxel {1e3 * res['voxel_size']:.3g} mm, "
               f"angle of repose {'n/a' if angle is None else f'{angle:.1f} deg'}; "
               f"results in {result.folder}{' (cached)' if result.from_cache else ''}")


def _echo_study(root: Path, table) -> None:
    cols = ["run", "froude", "beta", "ratio", "regime", "zone1_peak", "zone1_angle", "zone2_peak", "zone2_angle",
            "zone3_extent", "under_share", "n_revolutions", "status"]
    click.echo(table[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}", na_rep="-"))
    for _, row in table[table["status"].isin(["skipped", "failed"])].iterrows():
        click.echo(f"  {row['run']}: {row['status']}: {row['reason']}")
    figures = table.attrs.get("figures", [])
    click.echo(f"summary: {root / 'summary.csv'}; {len(figures)} figure(s)"
               + (f" in {root / 'figures'} and {root / 'bed_behaviour.png'}" if figures else " (fewer than 2 runs analysed)"))


@cli.command()
@click.argument("path", type=click.Path(file_okay=False))
@click.option("--voxel", type=str, help="Voxel edge of the packing with its unit, e.g. 0.4mm (default 0.2 r_mean).")
@click.option("--packing-every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Voxel packing on every k-th ring frame only (the voxels are most of the cost).")
@click.option("--packing-method", type=click.Choice(["polar", "chords", "voxels"]), default="polar", show_default=True,
              help="Ring packing on rays per bin (exact across the ring), on square columns, or on 3D voxels.")
@click.option("--revolutions", type=click.IntRange(min=1), help="Most revolutions to average (default: all complete ones).")
@click.option("--skip", type=click.FloatRange(min=0), help="Transient revolutions to skip (default: the run's own).")
@click.option("--jobs", type=click.IntRange(min=1), help="Runs analysed in parallel (default: the number of cores).")
@click.option("--force", is_flag=True, help="Recompute even where cached results exist.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def analyse(path, voxel, packing_every, packing_method, revolutions, skip, jobs, force, quiet) -> None:
    """Analyse a run folder (ring profile, zones, regime) or every run in a folder of runs."""
    from .analysis import AnalysisOptions, analyse_run, analyse_runs
    from .workspace import SCENE_FILE

    options = AnalysisOptions(voxel_size=parse_length(voxel) if voxel is not None else None,
                              packing_every=packing_every, packing_method=packing_method,
                              revolutions=revolutions, skip=skip)
    root = Path(path)
    single = (root / SCENE_FILE).is_file()
    bar = _ProgressBar(quiet, "frame" if single else "run")
    try:
        result = analyse_run(root, options, bar, force=force) if single else analyse_runs(root, options, jobs, bar, force=force)
    finally:
        bar.close()
    if single:
        _echo_run(result)
    else:
        _echo_study(root, result)


# ---------------------------------------------------------------------------------------
# sweep, run (a folder of runs: campaign.run_many), submit (SLURM)
# ---------------------------------------------------------------------------------------


def _human_seconds(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


@cli.command()
@click.option("--grid", "grid_file", type=click.Path(dir_okay=False), help="TOML file with a list of [[scene]] tables, instead of the axes.")
@click.option("--scene", "scene_file", type=click.Path(dir_okay=False), help="Base scene TOML; the options below override it.")
@click.option("--small", is_flag=True, help="Start from the small test scene (Rd 5 cm) instead of the paper's.")
@click.option("--fr", type=str, help="Froude numbers: a list (0.1,0.2) or an inclusive range start:stop:step.")
@click.option("--rpm", type=str, help="Drum speeds in rpm (instead of --fr): list or range, e.g. 10,20,30,40.")
@click.option("--beta", type=str, help="Fill heights h0/Rp: list or range, e.g. -1:2:0.5.")
@click.option("--cfg", type=str, help=f"Pipe configurations, comma-separated: {', '.join(CONFIGS)}.")
@click.option("--ratio", type=str, help="Explicit Rd/Rp values instead of --cfg: list or range.")
@click.option("--drum-radius", type=float, help="Drum radius Rd, m.")
@click.option("--drum-length", type=float, help="Drum length P, m.")
@click.option("--radius", type=float, help="Mean particle radius, m.")
@click.option("--spread", type=float, help="Relative half-width of the radius spread.")
@click.option("--ends", type=str, help=f"Drum ends: {' or '.join(ENDS)}.")
@click.option("--fidelity", default=DEFAULT_FIDELITY, show_default=True, help=FIDELITY_HELP)
@click.option("--dt-fraction", type=float, help="Time step as a fraction of the smallest contact time.")
@click.option("--stiffness-scale", type=float, help="Factor on both Young's moduli.")
@click.option("--mixing-rule", type=str, help="Friction mixing: mean or min_angle.")
@click.option("--rolling-friction", type=float, help="Rolling resistance coefficient.")
@click.option("--revolutions", type=float, help="Drum revolutions to simulate.")
@click.option("--settle-time", type=float, help="Settling time after the trim, s.")
@click.option("--mesh-size", type=float, help="Wall facet size, m.")
@click.option("--seed", type=int, help="Random seed root.")
@click.option("--out", default="runs", show_default=True, type=click.Path(file_okay=False), help="Folder of run folders.")
@click.option("--templates", type=click.Path(file_okay=False), help="User template folder overriding the package's.")
@click.option("--dry-run", is_flag=True, help="Render nothing: list what would be rendered and estimate the cost.")
@click.option("--quiet", is_flag=True, help="Only the summary, not one line per rendered run.")
def sweep(grid_file, scene_file, small, fr, rpm, beta, cfg, ratio, drum_radius, drum_length, radius, spread, ends,
          fidelity, dt_fraction, stiffness_scale, mixing_rule, rolling_friction, revolutions, settle_time, mesh_size,
          seed, out, templates, dry_run, quiet) -> None:
    """Render the run folders of a parameter grid (cartesian product of the axes, or --grid).

    Invalid combinations are skipped with their reason; runs already rendered with the same
    scene id are skipped; a folder holding a different scene is refused and left alone.
    Prints the counts and an estimate of the CPU time the runs need.
    """
    from . import campaign

    numerics = {
        "dt_fraction": dt_fraction, "stiffness_scale": stiffness_scale, "mixing_rule": mixing_rule,
        "rolling_friction": rolling_friction, "revolutions": revolutions, "settle_time": settle_time,
        "mesh_size": mesh_size, "seed": seed}
    get_fidelity(fidelity)  # an unknown name is one error, not one skip per point
    fixed = dict(scene_file=scene_file, small=small, drum_radius=drum_radius, drum_length=drum_length,
                 radius=radius, spread=spread, ends=ends, numerics=numerics, fidelity=fidelity)
    axes = {"cfg": campaign.parse_names(cfg, "--cfg", CONFIGS) if cfg else None,
            "ratio": campaign.parse_values(ratio, "--ratio") if ratio else None,
            "fr": campaign.parse_values(fr, "--fr") if fr else None,
            "rpm": campaign.parse_values(rpm, "--rpm") if rpm else None,
            "beta": campaign.parse_values(beta, "--beta") if beta else None}
    if grid_file:
        if any(v is not None for v in axes.values()):
            raise ConfigError("give either --grid or the axes (--cfg/--ratio/--fr/--rpm/--beta), not both")
        points = campaign.grid_from_toml(grid_file)
    else:
        if fr and rpm:
            raise ConfigError("give either --fr or --rpm, not both")
        if cfg and ratio:
            raise ConfigError("give either --cfg or --ratio, not both")
        points = campaign.cartesian_grid(axes)
    if scene_file:
        Scene.from_toml(scene_file)  # a bad base file is one error, not one skip per point

    def build(options):
        return scene_from_options(**fixed, **options)

    report = campaign.sweep(points, build, out, templates=templates, dry_run=dry_run)
    for e in report.entries:
        if e.status in ("rendered", "would render"):
            if not quiet:
                click.echo(f"{e.status}: {e.path}  id {e.scene_id}  ({e.point.label})")
        else:
            click.echo(f"skipped ({e.status}): {e.point.label}: {e.reason}")
    counts = report.counts()
    made = counts.get("rendered", 0) + counts.get("would render", 0)
    skipped = sum(v for k, v in counts.items() if k not in ("rendered", "would render"))
    detail = ", ".join(f"{v} {k}" for k, v in counts.items() if k not in ("rendered", "would render"))
    click.echo(f"{'would render' if dry_run else 'rendered'} {made}, skipped {skipped}" + (f" ({detail})" if detail else "")
               + f" of {len(points)} grid point(s) in {out}")
    est, todo = report.estimate, report.pending_estimate
    if est.n_runs:
        click.echo(
            f"CPU estimate: {_human_seconds(est.cpu_seconds)} core time for the {est.n_runs} run(s) of the grid "
            f"({est.particle_steps:.3g} particle-steps; {_human_seconds(todo.cpu_seconds)} for the {todo.n_runs} not done), "
            f"one rank each; model {campaign.DEFAULT_COST_MODEL.rotation_throughput:.3g} particle-steps/s/core "
            f"rotating, {campaign.DEFAULT_COST_MODEL.fill_throughput:.3g} filling ({campaign.DEFAULT_COST_MODEL.provenance})"
        )


class _CampaignView:
    """The combined progress of ``run_many``: a total bar and one bar per active run (tqdm,
    stderr); finished runs are announced above the bars.  Callbacks come from worker threads."""

    def __init__(self, quiet: bool) -> None:
        import threading

        self.quiet = quiet
        self.lock = threading.Lock()
        self.total = None
        self.bars: dict = {}
        self.free: list[int] = []
        self.next_pos = 1

    def _write(self, text: str) -> None:
        from tqdm import tqdm

        tqdm.write(text, file=sys.stderr)

    def __call__(self, event) -> None:
        if self.quiet:
            return
        from tqdm import tqdm

        with self.lock:
            if event.kind == "plan":
                self.total = tqdm(total=len(event.todo), desc="campaign", unit="run", position=0,
                                  file=sys.stderr, dynamic_ncols=True, leave=True)
            elif event.kind == "start":
                pos = self.free.pop(0) if self.free else self.next_pos
                self.next_pos = max(self.next_pos, pos + 1)
                self.bars[event.run_dir] = (pos, tqdm(total=1, desc=f"{event.run_dir.name} ({event.action})",
                                                      unit="step", position=pos, file=sys.stderr,
                                                      dynamic_ncols=True, leave=False))
            elif event.kind == "progress" and event.run_dir in self.bars:
                _, bar = self.bars[event.run_dir]
                p = event.progress
                if p.phase == "rotating":
                    bar.total = p.steps_total
                    bar.set_description_str(f"{event.run_dir.name} rotating", refresh=False)
                    bar.update(max(0, p.step - bar.n))
                else:
                    bar.set_description_str(f"{event.run_dir.name} filling ({p.atoms} beads)")
            elif event.kind == "finish":
                if event.run_dir in self.bars:
                    pos, bar = self.bars.pop(event.run_dir)
                    bar.close()
                    self.free.append(pos)
                o = event.outcome
                self._write(f"{o.run_dir.name}: {o.status}" + (f" in {_human_seconds(o.wall_time)}" if o.status == "done" else "")
                            + (f": {o.reason}" if o.reason and o.status != "done" else ""))
                if self.total is not None:
                    self.total.update(1)

    def close(self) -> None:
        with self.lock:
            for _, bar in self.bars.values():
                bar.close()
            if self.total is not None:
                self.total.close()


def run_campaign_command(path, jobs: int, np: int, force_cores: bool, retry_failed: bool, quiet: bool) -> None:
    """``drumlig run <folder of runs>``: every pending/resumable run, at most ``jobs`` at once."""
    from .campaign import run_many

    view = _CampaignView(quiet)
    try:
        result = run_many(path, jobs=jobs, np=np, force_cores=force_cores, retry_failed=retry_failed, progress=view)
    finally:
        view.close()
    counts: dict[str, int] = {}
    for o in result.outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    click.echo(f"campaign {path}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    for o in result.outcomes:
        if o.status == "skipped" and not quiet and o.reason != "already done":
            click.echo(f"  skipped {o.run_dir.name}: {o.reason}")
    if result.failures:
        click.echo(f"{len(result.failures)} failure(s):")
        for o in result.failures:
            click.echo(f"  {o.run_dir}: {o.reason}")
    if result.interrupted or result.with_status("interrupted"):
        _fail("campaign interrupted; run the same command again to resume it")
    if result.failures:
        sys.exit(1)


@cli.command()
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--np", "np_", default=1, show_default=True, type=click.IntRange(min=1), help="MPI ranks per run (mpirun; 1: none).")
@click.option("--jobs", default=1, show_default=True, type=click.IntRange(min=1), help="Runs at once, for a folder of runs.")
@click.option("--force-cores", is_flag=True, help="Allow jobs x np above the machine's cores.")
@click.option("--retry-failed", is_flag=True, help="For a folder of runs: run the ones that failed earlier again (resumed).")
@click.option("--resume", is_flag=True, help="For one run folder: continue an interrupted run from its last complete restart.")
@click.option("--force", is_flag=True, help="For one run folder: start over, discarding dumps and restarts.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def run(path, np_, jobs, force_cores, retry_failed, resume, force, quiet) -> None:
    """Run a run folder, or every pending/resumable run of a folder of runs (--jobs at once).

    A folder of runs resumes as a whole: done runs are skipped, interrupted ones resumed;
    one failure does not stop the others and all are listed at the end."""
    from .workspace import SCENE_FILE

    if not (Path(path) / SCENE_FILE).is_file():
        if resume or force:
            raise ConfigError("--resume/--force apply to one run folder; a folder of runs resumes on its own")
        run_campaign_command(path, jobs, np_, force_cores, retry_failed, quiet)
        return
    from .campaign import check_cores
    from .runner import LocalRunner

    check_cores(1, np_, force_cores)
    with _RunBar(quiet) as bar:
        result = LocalRunner().run(path, np=np_, resume=resume, force=force, progress=bar.update)
    _echo_run_result(result)


class _RunBar:
    """A tqdm bar over one run's steps (filling, then rotating); nothing when quiet."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar = None

    def update(self, p) -> None:
        if self.quiet:
            return
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=p.steps_total, unit="step", file=sys.stderr, dynamic_ncols=True, leave=False)
        if p.phase == "rotating":
            self.bar.set_description_str("rotating", refresh=False)
            self.bar.update(max(0, p.step - self.bar.n))
        else:
            self.bar.set_description_str(f"filling ({p.atoms} beads)")

    def __enter__(self) -> "_RunBar":
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()


def _echo_run_result(result) -> None:
    from .runner import read_status

    click.echo(f"{result.run_dir}: {'already done' if result.skipped else 'done'} at step {result.last_step}"
               + ("" if result.skipped else f" in {_human_seconds(result.wall_time)}"))
    for warning in (read_status(result.run_dir) or {}).get("stability_warnings", []):
        click.echo(f"  warning: {warning}")
    if not result.skipped:
        click.echo(f"  stability report: {Path(result.run_dir) / 'stability.md'}")


@cli.command()
@click.option("--out", default="runs", show_default=True, type=click.Path(file_okay=False), help="Folder of run folders.")
@click.option("--np", "np_", default=1, show_default=True, type=click.IntRange(min=1), help="MPI ranks.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def demo(out, np_, quiet) -> None:
    """Render, run and analyse the small scene (Rd 5 cm, ~200 beads, one revolution) in OUT/demo."""
    from .demo import run_demo

    with _RunBar(quiet) as bar:
        result = run_demo(out, np=np_, progress=bar.update)
    from .runner import read_status

    for warning in (read_status(result.run_dir) or {}).get("stability_warnings", []):
        click.echo(f"  stability warning: {warning}")
    _echo_run(result)


@cli.command()
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--slurm", is_flag=True, required=True, help="Submit to SLURM (the only batch system so far).")
@click.option("--np", "np_", default=1, show_default=True, type=click.IntRange(min=1), help="MPI ranks per run (--ntasks).")
@click.option("--partition", type=str, help="SLURM partition (default: the cluster's).")
@click.option("--time", "time_", default="02:00:00", show_default=True, help="Time limit per run (--time).")
@click.option("--account", type=str, help="SLURM account.")
@click.option("--job-name", default="drumlig", show_default=True, help="SLURM job name.")
@click.option("--max-parallel", type=click.IntRange(min=1), help="Most array tasks running at once (--array=...%N).")
@click.option("--sbatch-option", "sbatch_options", multiple=True, help="Extra #SBATCH word, e.g. --sbatch-option=--mem=4G (repeatable).")
@click.option("--templates", type=click.Path(file_okay=False), help="User template folder (its slurm.sbatch.j2 wins).")
@click.option("--retry-failed", is_flag=True, help="Also submit runs that failed earlier.")
@click.option("--dry-run", is_flag=True, help="Write the script and list file, do not call sbatch.")
def submit(path, slurm, np_, partition, time_, account, job_name, max_parallel, sbatch_options, templates,
           retry_failed, dry_run) -> None:
    """Submit the pending runs of a folder of runs as one SLURM job array (one task per run)."""
    from . import slurm as slurm_mod

    options = slurm_mod.SlurmOptions(np=np_, time=time_, partition=partition, account=account, job_name=job_name,
                                     max_parallel=max_parallel, sbatch_options=tuple(sbatch_options),
                                     templates=templates, retry_failed=retry_failed)
    sub = slurm_mod.prepare(path, options) if dry_run else slurm_mod.submit(path, options)
    for p, why in sub.left:
        click.echo(f"not submitted: {p.name}: {why}")
    what = f"job {sub.job_id}" if sub.job_id else "not submitted (--dry-run)"
    click.echo(f"{len(sub.runs)} run(s) in a job array, {what}: {sub.script}")


# ---------------------------------------------------------------------------------------
# status (drumlig.runner.run_state; the SLURM state through drumlig.slurm.slurm_state)
# ---------------------------------------------------------------------------------------


@cli.command()
@click.argument("paths", nargs=-1, type=click.Path(exists=True, file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="One JSON object per run instead of one line.")
def status(paths, as_json) -> None:
    """State of run folders, derived from their files: pending, running, done, failed,
    interrupted or killed (the last two resumable with `drumlig run --resume`), with the
    step reached, the reason and the SLURM job state of submitted runs.

    PATHS are run folders or folders of runs (default: runs)."""
    import json

    from .runner import run_state
    from .workspace import find_runs

    try:
        from .slurm import slurm_state
    except ImportError:  # pragma: no cover - slurm support is optional
        slurm_state = None
    runs = [run for root in (paths or ("runs",)) for run in find_runs(root)]
    if not runs:
        click.echo("no run folders")
        return
    for run_dir in runs:
        try:
            st = run_state(run_dir)
        except DrumligError as exc:
            click.echo(f"{run_dir.name}  unreadable: {exc}")
            continue
        job = None
        if slurm_state is not None:
            try:
                job = slurm_state(run_dir)
            except (DrumligError, OSError):
                job = None
        if as_json:
            click.echo(json.dumps({"run": str(run_dir), "state": st.state, "resumable": st.resumable,
                                   "last_step": st.last_step, "steps_total": st.steps_total,
                                   "fraction": st.fraction, "restarts": list(st.restarts),
                                   "reason": st.reason, "slurm": job}))
            continue
        step = "-" if st.last_step is None else str(st.last_step)
        line = f"{run_dir.name}  {st.state}{' (resumable)' if st.resumable else ''}  step {step}/{st.steps_total}"
        if st.fraction is not None:
            line += f" ({100 * st.fraction:.0f} %)"
        if job:
            line += f"  slurm {job}"
        if st.reason:
            line += f"  {st.reason.splitlines()[0]}"
        click.echo(line)


# click >= 8.2 signals "no arguments: show help" with an exception of its own.
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the CLI, turning drumlig and usage errors into one line and exit 1."""
    try:
        cli.main(args=argv, prog_name="drumlig", standalone_mode=False)
    except DrumligError as exc:
        _fail(str(exc))
    except _NO_ARGS_IS_HELP as exc:
        click.echo(exc.format_message())
    except click.UsageError as exc:
        _fail(exc.format_message())
    except click.ClickException as exc:
        _fail(exc.format_message())
    except click.exceptions.Abort:
        _fail("aborted")
    except KeyboardInterrupt:
        _fail("interrupted")


if __name__ == "__main__":  # pragma: no cover
    main()
