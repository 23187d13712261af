"""What switching heat on costs: the same small run with and without ``[heat]``, CPU time against CPU time.

Run as ``python bench/heat_cost.py [--revolutions R] [--out DIR]``.  Renders the small scene
(Rd 5 cm, a few hundred beads) twice, identical but for ``[heat]`` (glass and steel defaults,
area correction on, heat columns in every dump and the heat log), runs each with one engine
process, one after the other, and prints a table: the engine's loop time of the rotation (the
last ``run`` of the deck, where the heat fix and its outputs act on the turning bed), the
whole run's CPU time (fill and settle included: the heat fix runs there too) and the ratios.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drumlig.render.folder import render_run  # noqa: E402
from drumlig.render.heat import Heat  # noqa: E402
from drumlig.render.scene import Numerics, small_scene  # noqa: E402
from engine_run import LOOP, run_deck  # noqa: E402  (bench/engine_run.py, beside this script)



def run_once(run: Path, engine: str) -> dict[str, float]:
    """Run ``run/deck.lmp``; its child CPU time (s) and the last loop's time, steps and atoms."""
    cpu, screen = run_deck(run, engine)
    loop, steps, atoms = LOOP.findall(screen)[-1]
    return {"cpu": cpu, "loop": float(loop), "steps": int(steps), "atoms": int(atoms)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--revolutions", type=float, default=0.5, help="drum revolutions of each run (default 0.5)")
    parser.add_argument("--out", type=Path, default=None, help="keep the two run folders here (default: a temporary folder)")
    args = parser.parse_args(argv)
    engine = shutil.which("liggghts") or shutil.which("lmp_liggghts")
    if engine is None:
        raise SystemExit("LIGGGHTS is not installed")
    out = args.out or Path(tempfile.mkdtemp(prefix="heat_cost_"))
    numerics = Numerics(mesh_size=0.008, settle_time=0.2, revolutions=args.revolutions, transient_revolutions=0.0)
    rows = {}
    for label, heat in (("no heat", None), ("heat", Heat())):
        scene = small_scene(numerics=numerics, heat=heat)
        run = render_run(scene, out, name=label.replace(" ", "_"), force=True, mesh_cache=out / "mesh_cache")
        rows[label] = run_once(run, engine)
    base = rows["no heat"]
    print(f"small scene, {args.revolutions:g} revolution(s), one engine process; folders in {out}")
    print(f"{'run':<8} {'beads':>6} {'rotation steps':>15} {'rotation loop (s)':>18} {'whole run CPU (s)':>18} "
          f"{'loop ratio':>11} {'CPU ratio':>10}")
    for label, r in rows.items():
        print(f"{label:<8} {r['atoms']:>6} {r['steps']:>15} {r['loop']:>18.2f} {r['cpu']:>18.2f} "
              f"{r['loop'] / base['loop']:>11.3f} {r['cpu'] / base['cpu']:>10.3f}")


if __name__ == "__main__":
    main()
