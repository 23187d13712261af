"""The library's face: one function per verb of the command line.

``render`` writes a run folder, ``run`` runs one (or every pending run of a folder of runs),
``analyse`` analyses one (or every run of a folder of runs).  Each takes and returns the same
objects as the floor it calls (:mod:`drumlig.render`, :mod:`drumlig.run`,
:mod:`drumlig.analyse`), so a script does what the command line does::

    from drumlig.api import analyse, render, run
    from drumlig.render.scene import small_scene

    folder = render(small_scene(), "runs")
    run(folder)
    result = analyse(folder)
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from drumlig.analyse.options import AnalysisOptions
from drumlig.analyse.per_run import Progress, RunAnalysis, analyse_run
from drumlig.analyse.study import analyse_runs
from drumlig.engine import ENGINE_ENV, engine_version, find_engine
from drumlig.errors import ConfigError, EngineError
from drumlig.layout import default_mesh_cache, is_run_folder
from drumlig.render.fidelity import FIDELITIES, measured_worst_case
from drumlig.render.folder import render_run
from drumlig.render.scene import environment_versions
from drumlig.run.campaign import CampaignResult, check_cores, run_many
from drumlig.run.local import LocalRunner, RunResult

__all__ = ["analyse", "describe_environment", "render", "run"]

#: :func:`drumlig.render.folder.render_run` under the verb's name.
render = render_run


def run(
    path: str | Path,
    *,
    np: int = 1,
    jobs: int = 1,
    resume: bool = False,
    force: bool = False,
    force_cores: bool = False,
    retry_failed: bool = False,
    engine: str | None = None,
    progress: Callable[[Any], None] | None = None,
) -> RunResult | CampaignResult:
    """Run one run folder, or every pending and resumable run of a folder of runs.

    One run folder: :meth:`~drumlig.run.local.LocalRunner.run` (``resume``, ``force``;
    ``progress`` receives :class:`~drumlig.run.monitor.Progress` reports) and a
    :class:`~drumlig.run.local.RunResult`.  A folder of runs:
    :func:`~drumlig.run.campaign.run_many` with at most ``jobs`` at once (``retry_failed``;
    ``progress`` receives :class:`~drumlig.run.campaign.CampaignEvent` s) and a
    :class:`~drumlig.run.campaign.CampaignResult`.  Each run uses ``np`` MPI ranks; more than
    the machine's cores in all is refused unless ``force_cores``.  ``engine``: the LIGGGHTS
    binary (default: :func:`~drumlig.engine.find_engine`'s choice).
    """
    if is_run_folder(path):
        check_cores(1, np, force_cores)
        return LocalRunner(find_engine(engine)).run(path, np=np, resume=resume, force=force, progress=progress)
    if resume or force:
        raise ConfigError("--resume/--force apply to one run folder; a folder of runs resumes on its own")
    runner = LocalRunner(find_engine(engine), handle_signals=False)
    return run_many(path, jobs=jobs, np=np, force_cores=force_cores, retry_failed=retry_failed, runner=runner,
                    progress=progress)


def describe_environment() -> dict[str, Any]:
    """What ``drumlig info`` prints: versions, the engine and how it was chosen, the MPI
    launcher, the cores, the mesh cache and the fidelity presets."""
    try:
        engine = find_engine()
        engine_text = f"{engine}  ({engine_version(engine)})"
    except EngineError as exc:
        engine_text = f"not found: {exc}"
    chosen = ("$" + ENGINE_ENV) if os.environ.get(ENGINE_ENV, "").strip() else "PATH"
    mpirun = shutil.which("mpirun")
    cache = default_mesh_cache()
    return {
        "drumlig": environment_versions(),
        "engine": engine_text,
        "engine chosen by": f"--engine on run, else {chosen}",
        "mpirun": mpirun or "not found (runs with --np 1 only)",
        "cores": os.cpu_count() or 1,
        "mesh cache": f"{cache} ({len(list(cache.glob('*.stl'))) if cache.is_dir() else 0} meshes)",
        "fidelity presets": {f.name: f"{f.summary}; {measured_worst_case(f.name).removeprefix(f'fidelity {f.name}: ')}" for f in FIDELITIES.values()},
    }


def analyse(
    path: str | Path,
    options: AnalysisOptions | None = None,
    *,
    jobs: int | None = None,
    progress: Progress | None = None,
    force: bool = False,
) -> RunAnalysis | pd.DataFrame:
    """Analyse one run folder (:func:`~drumlig.analyse.per_run.analyse_run`, a
    :class:`~drumlig.analyse.per_run.RunAnalysis`) or every run of a folder of runs
    (:func:`~drumlig.analyse.study.analyse_runs`, the summary table), with the same ``options``.

    ``progress`` counts frames for one run and runs for a folder; ``jobs`` (processes)
    applies to a folder only; ``force`` recomputes cached results.
    """
    if is_run_folder(path):
        return analyse_run(path, options, progress, force=force)
    return analyse_runs(path, options, jobs, progress, force=force)
