"""Where along the drum do the end plates move the flux balance? The under share and call of
finished runs with end plates, from the whole length and from central parts of it.

Run as ``python bench/end_band.py RUN [RUN ...] [--bands 0,0.02,0.04,0.06]``. Each ``RUN`` is a
finished run folder with end plates. For each band b (m) it analyses the ring over the drum
length less b next to each plate (``AnalysisOptions.end_band``), on a linked copy of the run in
a temporary folder, so the run's own ``analysis/`` is left as it was. It prints one row per
(run, band): the ring's axial length, the under share s = F_under / (F_over + F_under) with its
revolution spread, the call, and the zone peaks. On a 0.16 m drum, a band of 0.06 m leaves the
central 0.04 m, the thickness of the draft's periodic slab, which ``--slab RUN`` can set beside it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drumlig.analyse.options import AnalysisOptions  # noqa: E402
from drumlig.analyse.per_run import analyse_run  # noqa: E402
from drumlig.render.record import RunRecord  # noqa: E402

#: what a run folder holds that an analysis reads; everything else (``analysis/``) is left behind
RUN_PARTS = ("scene.toml", "status.json", "dumps", "meshes", "deck.lmp", "log.liggghts")


def linked_copy(run: Path, into: Path) -> Path:
    """A folder in ``into`` whose parts are symbolic links to ``run``'s (no analysis of its own)."""
    copy = into / run.name
    copy.mkdir()
    for part in RUN_PARTS:
        if (run / part).exists():
            (copy / part).symlink_to((run / part).resolve())
    return copy


def band_row(run: Path, band: float) -> dict:
    """The ring's under share, call and zone peaks of ``run`` with ``band`` m left out at each end."""
    with tempfile.TemporaryDirectory() as tmp:
        a = analyse_run(linked_copy(run, Path(tmp)), AnalysisOptions(end_band=band), paraview=False)
        ev = a.regime.evidence if a.regime is not None else {}
        length = float(RunRecord.load(run).inputs["geometry"]["drum_length"])
        return {"run": run.name, "band_m": band, "ring_length_m": length - 2 * band,
                "s": ev.get("under_share", float("nan")), "s_rev_std": ev.get("under_share_rev_std", float("nan")),
                "call": a.regime.regime if a.regime is not None else "-",
                "uncertain": a.regime.uncertain if a.regime is not None else None,
                "zone1_peak": a.zones.zone1_peak, "zone2_peak": a.zones.zone2_peak}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished run folders with end plates")
    parser.add_argument("--bands", default="0,0.02,0.04,0.06", help="bands left out at each end, m (comma list)")
    parser.add_argument("--slab", type=Path, help="a finished periodic slab of the same scene, for comparison")
    args = parser.parse_args(argv)
    bands = [float(b) for b in args.bands.split(",")]
    rows = [band_row(run, b) for run in args.runs for b in bands
            if b * 2 < float(RunRecord.load(run).inputs["geometry"]["drum_length"])]
    if args.slab is not None:
        rows.append(band_row(args.slab, 0.0) | {"run": f"{args.slab.name} (periodic slab)"})
    print("| run | band at each end (m) | ring length (m) | s | call | zone I peak | zone II peak |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        call = r["call"] + (" (uncertain)" if r["uncertain"] else "")
        print(f"| {r['run']} | {r['band_m']:g} | {r['ring_length_m']:.2f} | {r['s']:.3f} ± {r['s_rev_std']:.3f} | "
              f"{call} | {r['zone1_peak']:.3f} | {r['zone2_peak']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
