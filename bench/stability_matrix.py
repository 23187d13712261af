"""Numerical stability at the corners of the paper's space, against the time-step fraction.

Renders the small scene (Rd 5 cm, C0) at the corners Fr in {0.0224, 0.357} x beta in {-1, 2}
for several dt / t_c fractions, runs each with drumlig's runner (its guards stop a blow-up
early) and prints one row per run: state, why, atoms lost, largest overlaps / d, kinetic
energy against the rigid rotation, centres inside the pipe, and whether the kinetic energy
is steady. Resumable: finished runs are read back, not rerun.

    python bench/stability_matrix.py [--out /tmp/drumlig-stability] [--csv docs/stability_matrix.csv]

The small drum is used because the matrix is about the integrator and the contact law at
their limits, which do not depend on the drum size; C3 is left out here because its pipe
(Rd/15 = 3.3 mm) is smaller than a bead in a 5 cm drum.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import pandas as pd

from drumlig.errors import DrumligError
from drumlig.runner import LocalRunner, read_status, run_state
from drumlig.scene import Fill, Motion, Numerics, small_scene
from drumlig.stability import stability_report
from drumlig.workspace import SCENE_FILE, render_run

FROUDE = (0.0224, 0.357)
BETA = (-1.0, 2.0)
DT_FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)


def scene_for(froude: float, beta: float, dt_fraction: float):
    numerics = Numerics(dt_fraction=dt_fraction, mesh_size=0.008, settle_time=0.2, revolutions=2.0,
                        transient_revolutions=1.0)
    return small_scene(motion=Motion(froude=froude), fill=Fill(beta=beta), numerics=numerics)


def run_one(out: Path, froude: float, beta: float, dt_fraction: float) -> dict:
    name = f"fr{froude:g}_b{beta:g}_dt{dt_fraction:g}"
    run_dir = out / name
    if not (run_dir / SCENE_FILE).is_file():
        render_run(scene_for(froude, beta, dt_fraction), out, name=name, force=True)
    reason = None
    if run_state(run_dir).state not in ("done", "failed"):
        try:
            LocalRunner().run(run_dir, resume=True)
        except DrumligError as exc:
            reason = str(exc)
    status = read_status(run_dir) or {}
    row = {"froude": froude, "beta": beta, "dt_fraction": dt_fraction, "state": status.get("state"),
           "reason": reason or status.get("reason"), "wall_s": status.get("wall_time_s")}
    try:
        report = stability_report(run_dir)
    except DrumligError as exc:
        row["report_error"] = str(exc)
        return row
    ov, at, ke = report.get("overlaps", {}), report.get("atoms", {}), report.get("kinetic_energy", {})
    row.update(
        atoms=at.get("at_rotation_start"), lost=at.get("lost"),
        pair_overlap=ov.get("pair_max_fraction"), drum_overlap=ov.get("drum_max_fraction"),
        pipe_overlap=ov.get("pipe_max_fraction"), inside_pipe=ov.get("inside_pipe"),
        ke_max_over_rigid=ke.get("last_max_over_rigid"), ke_drift=ke.get("drift"), steady=ke.get("steady"),
    )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/drumlig-stability"))
    parser.add_argument("--csv", type=Path)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [run_one(args.out, fr, beta, dt) for dt, fr, beta in itertools.product(DT_FRACTIONS, FROUDE, BETA)]
    table = pd.DataFrame(rows)
    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.max_colwidth", 60):
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    if args.csv:
        table.to_csv(args.csv, index=False)


if __name__ == "__main__":
    main()
