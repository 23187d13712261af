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
from .scene import CONFIGS, ENDS, Geometry, Motion, Scene, small_scene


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
) -> Scene:
    """A scene from a file (or the defaults, or the small scene) with the options applied."""
    if fr is not None and rpm is not None:
        raise ConfigError("give either --fr or --rpm, not both")
    if cfg is not None and ratio is not None:
        raise ConfigError("give either --cfg or --ratio, not both")
    scene = Scene.from_toml(scene_file) if scene_file else (small_scene() if small else Scene())
    g = scene.geometry
    if cfg is not None:
        g = Geometry.from_config(cfg, drum_radius=g.drum_radius, drum_length=g.drum_length, ends=g.ends)
    if ratio is not None:
        g = replace(g, config="custom", ratio=ratio)
    g = replace(
        g,
        **{k: v for k, v in {"drum_radius": drum_radius, "drum_length": drum_length, "ends": ends}.items() if v is not None},
    )
    p = replace(scene.particles, **{k: v for k, v in {"radius": radius, "spread": spread}.items() if v is not None})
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
           dt_fraction, stiffness_scale, mixing_rule, rolling_friction, revolutions, settle_time, mesh_size,
           seed, out, name, templates, force) -> None:
    """Write a run folder: deck, resume deck, meshes and scene.toml with every derived number."""
    from .workspace import render_run

    scene = scene_from_options(
        scene_file, small, fr, rpm, beta, cfg, ratio, drum_radius, drum_length, radius, spread, ends,
        numerics={"dt_fraction": dt_fraction, "stiffness_scale": stiffness_scale, "mixing_rule": mixing_rule,
                  "rolling_friction": rolling_friction, "revolutions": revolutions, "settle_time": settle_time,
                  "mesh_size": mesh_size, "seed": seed},
    )
    path = render_run(scene, out, name=name, force=force, templates=templates)
    d = scene.derive()
    click.echo(
        f"{path}  id {scene.id}  Fr {d.froude:.4g} ({d.rpm:.3g} rpm)  beta {scene.fill.beta:g}  "
        f"N~{d.n_particles}  dt {d.dt:.3g} s ({scene.numerics.dt_fraction:g} t_c)  "
        f"{d.steps_per_revolution} steps/rev, {d.steps_total} rotation steps"
    )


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
