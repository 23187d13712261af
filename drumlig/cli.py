"""The ``drumlig`` command: parsing and printing only; each command calls one library function.

Every :class:`~drumlig.errors.DrumligError` and every bad option becomes one line on stderr
and exit code 1, never a traceback.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import click

from drumlig.analyse.fields.packing import DEFAULT_PACKING_METHOD, PACKING_METHODS
from drumlig.bars import CampaignView, ProgressBar, RunBar, human_seconds
from drumlig.errors import ConfigError, DrumligError
from drumlig.layout import (
    BED_BEHAVIOUR_FILE,
    FIGURES_DIR,
    STABILITY_MD,
    SUMMARY_FILE,
    find_runs,
    is_run_folder,
)
from drumlig.render import grid
from drumlig.render.build import NUMERICS_OPTIONS, scene_from_options
from drumlig.render.contact import MIXING_RULES
from drumlig.render.fidelity import DEFAULT_FIDELITY, FIDELITIES, fidelity_of, get_fidelity, measured_worst_case
from drumlig.render.folder import holds_same_deck, render_run
from drumlig.render.record import RunRecord, write_dump_columns
from drumlig.render.scene import CONFIGS, DUMP_EXTENSIONS, ENDS, Scene

# The run and analysis floors are imported inside the commands that use them: they bring
# pandas (the dump reader) and matplotlib, 1-4 s of start-up on a loaded 2-core machine
# (python -X importtime -m drumlig --version), which --help and render need not pay.

FIDELITY_HELP = ("Fidelity preset, applied over --scene/--small and under the explicit options: "
                 + "; ".join(f"{f.name}: {f.summary}" for f in FIDELITIES.values())
                 + " (measured error and cost: docs/fidelity.md).")


#: Exit codes: a runtime failure (bad value in a scene, engine error, ...) and, click's
#: convention, a command line that does not parse (unknown option, value not among the choices).
EXIT_FAILURE, EXIT_USAGE = 1, 2


def _fail(message: str, code: int = EXIT_FAILURE) -> None:
    click.echo(f"drumlig: error: {message}", err=True)
    sys.exit(code)


# ---------------------------------------------------------------------------------------
# scene options, declared once for render and sweep
# ---------------------------------------------------------------------------------------

#: The axes sweep takes as lists or ranges (render takes one number or name each).
_AXES = {
    "fr": ("Froude number Rd omega^2 / g (0 < Fr < 1)", float),
    "rpm": ("Drum speed in rpm (instead of --fr)", float),
    "beta": ("Fill height h0 / Rp above the drum centre", float),
    "cfg": (f"Pipe configuration: {', '.join(f'{k} (Rd/Rp {v:.3g})' for k, v in CONFIGS.items())}",
            click.Choice(tuple(CONFIGS), case_sensitive=False)),
    "ratio": ("Explicit Rd/Rp instead of --cfg", float),
}
_FIXED = (
    ("--drum-radius", float, "Drum radius Rd, m (paper 0.2)."),
    ("--drum-length", float, "Drum length P, m (paper 0.16)."),
    ("--radius", float, "Mean particle radius, m (paper 0.004)."),
    ("--spread", float, "Relative half-width of the uniform radius spread (paper 0.1)."),
    ("--ends", click.Choice(ENDS), "Drum ends: plates, or a periodic slab."),
)
_NUMERICS = (
    ("--dt-fraction", float, "Time step as a fraction of the smallest contact time (default 0.1)."),
    ("--stiffness-scale", float, "Factor on both Young's moduli (default 1)."),
    ("--mixing-rule", click.Choice(MIXING_RULES), "Friction mixing: the paper's mean, or Yade's min_angle."),
    ("--rolling-friction", float, "Rolling resistance coefficient (default 0: none)."),
    ("--revolutions", float, "Drum revolutions to simulate (default 4)."),
    ("--settle-time", float, "Settling time after the trim, s (default 0.3)."),
    ("--mesh-size", float, "Wall facet size, m (default 0.02)."),
    ("--seed", int, "Random seed root (default 10007)."),
)


def scene_options(grid_axes: bool = False):
    """The scene options of ``render`` (one value per axis) or, with ``grid_axes``, of ``sweep``
    (lists and inclusive ``start:stop:step`` ranges), in one place.  The command receives them
    as keyword arguments; :func:`_scene_kwargs` sorts them for :func:`scene_from_options`."""
    opts = [click.option("--scene", "scene_file", type=click.Path(dir_okay=False),
                         help="Scene TOML; the options below override it."),
            click.option("--small", is_flag=True,
                         help="Start from the small test scene (Rd 5 cm, ~200 beads) instead of the paper's.")]
    for name, (text, kind) in _AXES.items():
        if grid_axes:
            what = ("comma-separated" if isinstance(kind, click.Choice)
                    else "a list (0.1,0.2) or an inclusive range start:stop:step")
            opts.append(click.option(f"--{name}", type=str, help=f"{text}: {what}."))
        else:
            opts.append(click.option(f"--{name}", type=kind, help=f"{text}."))
    opts += [click.option(flag, type=kind, help=text) for flag, kind, text in _FIXED]
    opts.append(click.option("--fidelity", type=click.Choice(tuple(FIDELITIES)),
                             default=DEFAULT_FIDELITY if grid_axes else None,
                             show_default=grid_axes, help=FIDELITY_HELP))
    opts += [click.option(flag, type=kind, help=text) for flag, kind, text in _NUMERICS]
    opts.append(click.option("--dump-format", type=click.Choice(tuple(DUMP_EXTENSIONS)),
                             help="Dumps as LAMMPS binary frames (default) or text, for LPP/pizza."))

    def decorate(command):
        for option in reversed(opts):
            command = option(command)
        return command

    return decorate


def _scene_kwargs(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a command's keyword arguments into the scene's fixed options (for
    :func:`scene_from_options`, numerics gathered) and the rest."""
    fixed = {k: options.pop(k) for k in ("scene_file", "small", "drum_radius", "drum_length", "radius",
                                         "spread", "ends", "fidelity", "dump_format")}
    fixed["numerics"] = {k: options.pop(k) for k in NUMERICS_OPTIONS}
    return fixed, options


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="drumlig")
def cli() -> None:
    """LIGGGHTS studies of a rotating drum around a fixed coaxial pipe."""


@cli.command()
@scene_options()
@click.option("--out", default="runs", show_default=True, type=click.Path(file_okay=False), help="Folder of run folders.")
@click.option("--name", type=str, help="Run folder name (default from cfg, Fr and beta).")
@click.option("--templates", type=click.Path(file_okay=False), help="User template folder overriding the package's.")
@click.option("--force", is_flag=True, help="Replace an existing run folder without results; admit an unsafe time step.")
def render(**options) -> None:
    """Write a run folder: deck, resume deck, meshes and scene.toml with every derived number."""
    fixed, rest = _scene_kwargs(options)
    scene = scene_from_options(**fixed, **{k: rest.pop(k) for k in _AXES})
    target = Path(rest["out"]) / (rest["name"] or scene.name)
    if not rest["force"] and target.is_dir() and holds_same_deck(target, scene, rest["templates"]):
        click.echo(f"{target}: already rendered from this scene (deck {RunRecord.load(target).deck_id}); nothing to do")
        return
    path = render_run(scene, rest["out"], name=rest["name"], force=rest["force"], templates=rest["templates"])
    from drumlig.run.cost import run_cost

    d = scene.derive()
    model = _cost_model(rest["out"])
    click.echo(
        f"{path}  id {scene.id}  deck {RunRecord.load(path).deck_id}  Fr {d.froude:.4g} ({d.rpm:.3g} rpm)  beta {scene.fill.beta:g}  "
        f"N~{d.n_particles}  dt {d.dt:.3g} s ({scene.numerics.dt_fraction:g} t_c)  "
        f"{d.steps_per_revolution} steps/rev, {d.steps_total} rotation steps"
    )
    click.echo(f"  CPU estimate: {human_seconds(run_cost(scene, model).cpu_seconds)} on one core ({model.provenance})")
    click.echo(f"  {measured_worst_case(fidelity_of(scene))}")


# ---------------------------------------------------------------------------------------
# analyse
# ---------------------------------------------------------------------------------------

_LENGTH_UNITS = {"mm": 1e-3, "m": 1.0}


def parse_length(text: str, option: str = "--voxel") -> float:
    """A length with its unit (``0.4mm``, ``8e-4 m``) in metres; ConfigError otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(mm|m)\s*", str(text))
    if m is None:
        raise ConfigError(f"{option} {text!r}: expected a positive length with a unit, mm or m (e.g. 0.4mm)")
    value = float(m.group(1)) * _LENGTH_UNITS[m.group(2)]
    if not value > 0:
        raise ConfigError(f"{option} {text!r}: the length must be > 0")
    return value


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
    layer = result.layer
    if layer is not None and math.isfinite(layer.zero_depth):
        depth = "n/a" if not math.isfinite(layer.depth) else f"{1e3 * layer.depth:.0f} mm"
        click.echo(f"  flowing layer {depth} deep; downhill flow to {1e3 * layer.zero_depth:.0f} mm, the pipe's bottom "
                   f"at {1e3 * layer.pipe_bottom_depth:.0f} mm below the surface (reach {layer.reach:.2f}, docs/outputs.md)")
    shape = result.surface
    if shape is not None:
        click.echo(f"  free surface: S {1e3 * shape.s:+.1f} mm, bow {1e3 * shape.bow:+.1f} mm, "
                   f"{1e3 * shape.residual:.1f} mm rms from its line over {shape.n_columns} columns")
    outline = result.outline or {}
    if outline.get("angle") is not None:
        click.echo(f"  outline of the flow (at {outline['threshold_fraction']:g} of the bulk): {outline['angle']:.1f} deg, "
                   f"{1e3 * outline['residual']:.1f} mm rms from its line over {outline['n_columns']} columns")
    regions = result.regions
    if regions is not None and regions.material_area > 0:
        click.echo(f"  central zone (mean velocity below {regions.speed_fraction:g} omega Rd): {1e4 * regions.slow_area:.0f} "
                   f"cm^2 of {1e4 * regions.material_area:.0f} cm^2 of material; the plug turning with the drum "
                   f"{1e4 * regions.plug_area:.0f} cm^2")
    renewal = result.renewal_summary or {}
    if renewal.get("available"):
        ring, pipe = renewal["ring"], renewal["pipe"]
        click.echo(f"  contact renewal: mean ring residence {ring['residence_mean']:.3g} s at dt {ring['dt']:.3g} s; "
                   f"penetration h {pipe['h_pipe']:.3g} W/(m^2 K) (bin renewals), {pipe['h_pipe_age']:.3g} "
                   f"(ring renewals, by contact age): upper bounds, docs/renewal.md")
    elif renewal:
        click.echo(f"  contact renewal: none ({renewal.get('reason')})")


def _echo_study(root: Path, table) -> None:
    cols = ["run", "froude", "beta", "ratio", "regime", "uncertain", "zone1_peak", "zone1_angle", "zone2_peak", "zone2_angle",
            "zone3_extent", "under_share", "n_revolutions", "status"]
    click.echo(table[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}", na_rep="-"))
    for _, row in table[table["status"].isin(["skipped", "failed"])].iterrows():
        click.echo(f"  {row['run']}: {row['status']}: {row['reason']}")
    figures = table.attrs.get("figures", [])
    click.echo(f"summary: {root / SUMMARY_FILE}; {len(figures)} figure(s)"
               + (f" in {root / FIGURES_DIR} and {root / BED_BEHAVIOUR_FILE}" if figures else " (fewer than 2 runs analysed)"))


@cli.command()
@click.argument("path", type=click.Path(file_okay=False))
@click.option("--voxel", type=str, help="Voxel edge of the packing with its unit, e.g. 0.4mm (default 0.2 r_mean).")
@click.option("--packing-every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Voxel packing on every k-th ring frame only (the voxels are most of the cost).")
@click.option("--packing-method", type=click.Choice(PACKING_METHODS), default=DEFAULT_PACKING_METHOD, show_default=True,
              help="Ring packing on rays per bin (exact across the ring), on square columns, or on 3D voxels.")
@click.option("--revolutions", type=click.IntRange(min=1), help="Most revolutions to average (default: all complete ones).")
@click.option("--skip", type=click.FloatRange(min=0), help="Transient revolutions to skip (default: the run's own).")
@click.option("--jobs", type=click.IntRange(min=1), help="Runs analysed in parallel (default: the number of cores).")
@click.option("--allow-gaps", is_flag=True, help="Analyse runs whose planned frames are not all there (refused by default, naming them).")
@click.option("--skip-bad-frames", is_flag=True, help="Skip and count frames that fail the check on read, instead of stopping.")
@click.option("--force", is_flag=True, help="Recompute even where cached results exist.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def analyse(path, voxel, packing_every, packing_method, revolutions, skip, jobs, allow_gaps, skip_bad_frames, force, quiet) -> None:
    """Analyse a run folder (ring profile, zones, regime) or every run in a folder of runs."""
    from drumlig.analyse.options import AnalysisOptions
    from drumlig.api import analyse as analyse_path

    options = AnalysisOptions(voxel_size=parse_length(voxel) if voxel is not None else None,
                              packing_every=packing_every, packing_method=packing_method,
                              revolutions=revolutions, skip=skip, allow_gaps=allow_gaps,
                              skip_bad_frames=skip_bad_frames)
    root = Path(path)
    single = is_run_folder(root)
    bar = ProgressBar(quiet, "frame" if single else "run")
    try:
        result = analyse_path(root, options, jobs=jobs, progress=bar, force=force)
    finally:
        bar.close()
    if single:
        _echo_run(result)
    else:
        _echo_study(root, result)


@cli.command("export")
@click.argument("run", type=click.Path(exists=True, file_okay=False))
@click.option("--out", type=click.Path(file_okay=False), help="Folder of the series (default RUN/analysis/paraview).")
@click.option("--skip-bad-frames", is_flag=True, help="Leave out full frames that fail the check on read, instead of stopping.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def export_run(run, out, skip_bad_frames, quiet) -> None:
    """ParaView time series of a run folder: one run.pvd over every full frame, with the
    particles, the drum, plates and pipe at their rotated positions, and the ring and section
    fields of its analysis (docs/outputs.md). Prints the path of the .pvd."""
    from drumlig.analyse.series import export_series

    bar = ProgressBar(quiet, "frame")
    try:
        pvd = export_series(run, out, progress=bar, skip_bad=skip_bad_frames)
    finally:
        bar.close()
    write_dump_columns(run)  # dumps/columns.txt, also for runs started before it was written
    click.echo(str(pvd))


# ---------------------------------------------------------------------------------------
# sweep, run (a folder of runs: campaign.run_many), submit (SLURM)
# ---------------------------------------------------------------------------------------


@cli.command()
@click.option("--grid", "grid_file", type=click.Path(dir_okay=False), help="TOML file with a list of [[scene]] tables, instead of the axes.")
@scene_options(grid_axes=True)
@click.option("--out", default="runs", show_default=True, type=click.Path(file_okay=False), help="Folder of run folders.")
@click.option("--templates", type=click.Path(file_okay=False), help="User template folder overriding the package's.")
@click.option("--dry-run", is_flag=True, help="Render nothing: list what would be rendered and estimate the cost.")
@click.option("--quiet", is_flag=True, help="Only the summary, not one line per rendered run.")
def sweep(**options) -> None:
    """Render the run folders of a parameter grid (cartesian product of the axes, or --grid).

    Invalid combinations are skipped with their reason; runs already rendered with the same
    scene id are skipped; a folder holding a different scene is refused and left alone.
    Prints the counts and an estimate of the CPU time the runs need.
    """
    from drumlig.run import campaign

    fixed, rest = _scene_kwargs(options)
    get_fidelity(fixed["fidelity"])  # an unknown name is one error, not one skip per point
    points = _grid_points(rest)
    if fixed["scene_file"]:
        Scene.from_toml(fixed["scene_file"])  # a bad base file is one error, not one skip per point

    def build(point_options):
        return scene_from_options(**fixed, **point_options)

    out, dry_run = rest["out"], rest["dry_run"]
    model = _cost_model(out)
    report = campaign.sweep(points, build, out, templates=rest["templates"], dry_run=dry_run, cost_model=model)
    for e in report.entries:
        if e.status in ("rendered", "would render"):
            if not rest["quiet"]:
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
            f"CPU estimate: {human_seconds(est.cpu_seconds)} core time for the {est.n_runs} run(s) of the grid "
            f"({est.particle_steps:.3g} particle-steps; {human_seconds(todo.cpu_seconds)} for the {todo.n_runs} not done), "
            f"one rank each; model {model.rotation_throughput:.3g} particle-steps/s/core "
            f"rotating, {model.fill_throughput:.3g} filling ({model.provenance})"
        )


def _cost_model(out):
    """The cost model calibrated on the finished runs already in ``out`` (the built-in one
    when there are none)."""
    from drumlig.run.cost import calibrate

    return calibrate(find_runs(out) if Path(out).is_dir() else [])


def _grid_points(options: dict[str, Any]) -> list[grid.GridPoint]:
    """The grid of ``sweep``: from ``--grid`` or from the axis options (lists and ranges)."""
    fr, rpm, cfg, ratio = (options.get(k) for k in ("fr", "rpm", "cfg", "ratio"))
    axes = {"cfg": grid.parse_names(cfg, "--cfg", CONFIGS) if cfg else None,
            "ratio": grid.parse_values(ratio, "--ratio") if ratio else None,
            "fr": grid.parse_values(fr, "--fr") if fr else None,
            "rpm": grid.parse_values(rpm, "--rpm") if rpm else None,
            "beta": grid.parse_values(options["beta"], "--beta") if options.get("beta") else None}
    if options.get("grid_file"):
        if any(v is not None for v in axes.values()):
            raise ConfigError("give either --grid or the axes (--cfg/--ratio/--fr/--rpm/--beta), not both")
        return grid.grid_from_toml(options["grid_file"])
    if fr and rpm:
        raise ConfigError("give either --fr or --rpm, not both")
    if cfg and ratio:
        raise ConfigError("give either --cfg or --ratio, not both")
    return grid.cartesian_grid(axes)


def _echo_cost_check(run_dirs) -> None:
    """The CPU the runs took against what the built-in cost model predicted for them."""
    from drumlig.run.cost import check_cost

    check = check_cost(run_dirs)
    if check.n_runs:
        click.echo(f"  CPU: {human_seconds(check.measured)} for {check.n_runs} run(s), estimated "
                   f"{human_seconds(check.predicted)} by the built-in model (x{check.factor:.2g}; later "
                   "estimates in this folder use the measured)")


def _echo_campaign(path, result, quiet: bool) -> None:
    """Counts, skips and failures of ``drumlig run <folder of runs>``; exit 1 when any failed
    or the campaign was interrupted."""
    counts: dict[str, int] = {}
    for o in result.outcomes:
        counts[o.status] = counts.get(o.status, 0) + 1
    click.echo(f"campaign {path}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    for o in result.outcomes:
        if o.status == "skipped" and not quiet and o.reason != "already done":
            click.echo(f"  skipped {o.run_dir.name}: {o.reason}")
    _echo_cost_check([o.run_dir for o in result.outcomes if o.status == "done"])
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
@click.option("--engine", type=str, help="LIGGGHTS binary (default: $DRUMLIG_LIGGGHTS, else lmp_liggghts or liggghts on PATH).")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def run(path, np_, jobs, force_cores, retry_failed, resume, force, engine, quiet) -> None:
    """Run a run folder, or every pending/resumable run of a folder of runs (--jobs at once).

    A folder of runs resumes as a whole: done runs are skipped, interrupted ones resumed;
    one failure does not stop the others and all are listed at the end."""
    from drumlig.api import run as run_path

    single = is_run_folder(path)
    view = RunBar(quiet) if single else CampaignView(quiet)
    try:
        result = run_path(path, np=np_, jobs=jobs, resume=resume, force=force, force_cores=force_cores,
                          retry_failed=retry_failed, engine=engine, progress=view.update if single else view)
    finally:
        view.close()
    if single:
        _echo_run_result(result)
    else:
        _echo_campaign(path, result, quiet)


def _echo_run_result(result) -> None:
    from drumlig.run.state import read_status

    click.echo(f"{result.run_dir}: {'already done' if result.skipped else 'done'} at step {result.last_step}"
               + ("" if result.skipped else f" in {human_seconds(result.wall_time)}"))
    for warning in (read_status(result.run_dir) or {}).get("stability_warnings", []):
        click.echo(f"  warning: {warning}")
    if not result.skipped:
        click.echo(f"  stability report: {Path(result.run_dir) / STABILITY_MD}")


@cli.command()
@click.option("--out", default="runs", show_default=True, type=click.Path(file_okay=False), help="Folder of run folders.")
@click.option("--np", "np_", default=1, show_default=True, type=click.IntRange(min=1), help="MPI ranks.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def demo(out, np_, quiet) -> None:
    """Render, run and analyse the small scene (Rd 5 cm, ~200 beads, three revolutions, the first skipped as the spin-up) in OUT/demo."""
    from drumlig.demo import expected_warnings, run_demo
    from drumlig.run.state import read_status

    with RunBar(quiet) as bar:
        result = run_demo(out, np=np_, progress=bar.update)
    warnings = (read_status(result.run_dir) or {}).get("stability_warnings", [])
    unexpected, explained = expected_warnings(warnings)
    for warning in unexpected:
        click.echo(f"  stability warning: {warning}")
    for note in explained.values():
        click.echo(f"  note: {note}")
    _echo_run(result)


@cli.command()
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--slurm", "use_slurm", is_flag=True, required=True, help="Submit to SLURM (the only batch system so far).")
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
def submit(path, use_slurm, np_, partition, time_, account, job_name, max_parallel, sbatch_options, templates,
           retry_failed, dry_run) -> None:
    """Submit the pending runs of a folder of runs as one SLURM job array (one task per run)."""
    from drumlig.run import slurm

    options = slurm.SlurmOptions(np=np_, time=time_, partition=partition, account=account, job_name=job_name,
                                     max_parallel=max_parallel, sbatch_options=tuple(sbatch_options),
                                     templates=templates, retry_failed=retry_failed)
    sub = slurm.prepare(path, options) if dry_run else slurm.submit(path, options)
    for p, why in sub.left:
        click.echo(f"not submitted: {p.name}: {why}")
    what = f"job {sub.job_id}" if sub.job_id else "not submitted (--dry-run)"
    click.echo(f"{len(sub.runs)} run(s) in a job array, {what}: {sub.script}")


# ---------------------------------------------------------------------------------------
# info, status
# ---------------------------------------------------------------------------------------


@cli.command()
def info() -> None:
    """The engine drumlig would run (and why), MPI, cores, the mesh cache, the fidelity presets."""
    from drumlig.api import describe_environment

    for key, value in describe_environment().items():
        if isinstance(value, dict):
            click.echo(f"{key}:")
            for k, v in value.items():
                click.echo(f"  {k}: {v}")
        else:
            click.echo(f"{key}: {value}")


@cli.command()
@click.argument("paths", nargs=-1, type=click.Path(exists=True, file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="One JSON object per run instead of one line.")
def status(paths, as_json) -> None:
    """State of run folders, derived from their files: pending, running, done, failed,
    interrupted or killed (the last two resumable with `drumlig run --resume`), with the
    step reached, the reason and the SLURM job state of submitted runs.

    PATHS are run folders or folders of runs (default: runs)."""
    from drumlig.run.status import folder_statuses

    rows = folder_statuses(paths or ("runs",))
    if not rows:
        click.echo("no run folders")
    for row in rows:
        st = row.state
        if st is None:
            click.echo(f"{row.run_dir.name}  unreadable: {row.error}")
        elif as_json:
            click.echo(json.dumps(row.as_dict()))
        else:
            click.echo(_status_line(row))


def _status_line(row) -> str:
    st = row.state
    step = "-" if st.last_step is None else str(st.last_step)
    line = f"{row.run_dir.name}  {st.state}{' (resumable)' if st.resumable else ''}  step {step}/{st.steps_total}"
    if st.fraction is not None:
        line += f" ({100 * st.fraction:.0f} %)"
    if row.slurm:
        line += f"  slurm {row.slurm}"
    if st.reason:
        line += f"  {st.reason.splitlines()[0]}"
    return line


# click >= 8.2 signals "no arguments: show help" with an exception of its own.
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the CLI, turning every error into one line on stderr: exit 1 for a
    failure (:class:`DrumligError`, an OS error), 2 for a command line that does not parse."""
    try:
        cli.main(args=argv, prog_name="drumlig", standalone_mode=False)
    except DrumligError as exc:
        _fail(str(exc))
    except _NO_ARGS_IS_HELP as exc:
        click.echo(exc.format_message())
    except click.UsageError as exc:
        _fail(exc.format_message(), EXIT_USAGE)
    except click.ClickException as exc:
        _fail(exc.format_message())
    except OSError as exc:  # the disk or the file system: which path, and why
        _fail(f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else str(exc))
    except click.exceptions.Abort as exc:  # click turns a KeyboardInterrupt into Abort
        _fail(_interrupted_text(exc.__cause__) if exc.__cause__ is not None else "aborted")
    except KeyboardInterrupt as exc:
        _fail(_interrupted_text(exc))


def _interrupted_text(exc: BaseException) -> str:
    """Why a command stopped on a signal, with the command that resumes the run it stopped."""
    how = getattr(exc, "how_to_resume", None)
    return f"{exc}; {how}" if how else "interrupted"


if __name__ == "__main__":  # pragma: no cover
    main()
