"""The demo: the small scene rendered, run and analysed in one call (README's first command)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from drumlig.analyse.options import AnalysisOptions
from drumlig.analyse.per_run import RunAnalysis, analyse_run
from drumlig.layout import is_run_folder
from drumlig.render.folder import render_run
from drumlig.render.record import RunRecord
from drumlig.render.scene import small_scene
from drumlig.run.local import LocalRunner, ProgressCallback
from drumlig.run.state import run_state

DEMO_NAME = "demo"
#: Revolutions the demo turns, and how many of them the analysis and the stability check skip:
#: the first is the bed's spin-up from rest (its kinetic energy 10-17 % below the next one's at
#: three seeds), the other two give the regime call a spread between revolutions. With two and
#: none skipped, the check compared the spin-up with the second and warned at two seeds of three.
DEMO_REVOLUTIONS = 3.0
DEMO_TRANSIENT_REVOLUTIONS = 1.0

#: The stability warnings the demo is known to give, and why (one line each, for the CLI).
#: The paper's materials are soft on purpose (E = 1e6 Pa beads, 1e5 Pa walls, for a long time
#: step), and the paper's 1 % overlap criterion fails with them at every point of the map that
#: drumlig's stability study ran: 2.9-13.8 % of a diameter at dt 0.1 t_c (docs/fidelity.md).
EXPECTED_WARNINGS = {
    "overlap": "overlaps above 1 % of a diameter are expected with the paper's soft materials "
               "(E = 1e6 Pa beads, 1e5 Pa walls): 2.9-13.8 % at every corner of the map at dt 0.1 t_c "
               "(docs/fidelity.md, stability)",
}


def demo_scene():
    """The small scene turned for three revolutions, the first skipped as the spin-up: two
    analysed revolutions give the regime call a revolution-to-revolution spread, hence margins."""
    return small_scene().updated(numerics={"revolutions": DEMO_REVOLUTIONS,
                                           "transient_revolutions": DEMO_TRANSIENT_REVOLUTIONS})


def expected_warnings(warnings: list[str]) -> tuple[list[str], dict[str, str]]:
    """Split a run's stability warnings into those the demo does not expect, and the
    explanations (by kind, from :data:`EXPECTED_WARNINGS`) of those it does."""
    unexpected, explained = [], {}
    for warning in warnings:
        kind = next((k for k in EXPECTED_WARNINGS if k in warning), None)
        if kind is None:
            unexpected.append(warning)
        else:
            explained[kind] = EXPECTED_WARNINGS[kind]
    return unexpected, explained


def run_demo(
    out_dir: str | Path = "runs",
    np: int = 1,
    progress: ProgressCallback | None = None,
    analysis_progress: Callable | None = None,
) -> RunAnalysis:
    """Render the small scene into ``out_dir/demo`` (once), run it to the end, analyse it.

    A demo folder left by an earlier call is resumed or reused, never rendered over.
    """
    run_dir = Path(out_dir) / DEMO_NAME
    scene = demo_scene()
    if not is_run_folder(run_dir):
        render_run(scene, out_dir, name=DEMO_NAME)
    elif RunRecord.load(run_dir).id != scene.id:
        render_run(scene, out_dir, name=DEMO_NAME, force=True)  # refuses if it holds results
    state = run_state(run_dir).state
    if state != "done":
        LocalRunner().run(run_dir, np=np, resume=state != "pending", progress=progress)
    return analyse_run(run_dir, AnalysisOptions(), progress=analysis_progress)
