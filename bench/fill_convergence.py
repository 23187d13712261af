"""How the bed is made: bead count, packing and ring profile against the fill preparation.

Issue 11: an independent full-drum deck of the same scene held 10 % fewer beads under the same
settled height and gave zone II ~30 % faster. This script varies the modelling choices that
could carry that, one at a time, on reduced scenes (the paper's beads and drum radius, a 5 d
drum with plates): the pour (``fill.pour_layer``: how far the beads fall; 0 = the whole empty
drum, drumlig <= 0.2), the trim (``fill.trim``: cut at h0, or keep ``bed_packing`` x the bed
volume, the default since this study), ``fill.insert_fraction``, the size classes of the +-10 % spread and the
time step. ``packed`` fills the bed region in place (the independent deck's way, template
``bench/templates/packed``). ``fill`` variants stop after the settle (bulk and effective packing, beads for the
target h0, from ``stability.json``); ``turn`` variants then turn the drum (ring profile).

Only the ``drumlig`` command line is used (render, run, analyse) and only the run folders'
files are read, so the script survives a restructuring of the package.

Usage::

    python bench/fill_convergence.py run   RUNS_DIR [--only NAME,...]
    python bench/fill_convergence.py table RUNS_DIR [--csv OUT.csv]

``run`` renders what is missing and runs what is not done, one engine at a time at one rank,
recording each attempt's CPU time in ``RUNS_DIR/cpu.json``; it can be stopped and restarted.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
import struct
import tomllib
from pathlib import Path

import numpy as np

DRUMLIG = [sys.executable, "-m", "drumlig"]
#: The reduced scene: paper beads, drum radius and contact law, C2, 20 rpm, a 5 d drum with plates.
BASE_OPTIONS = ["--cfg", "C2", "--rpm", "20", "--drum-length", "0.04"]
FILL_ONLY = {"numerics": {"revolutions": 0.02, "transient_revolutions": 0.0}}
TURN = {"numerics": {"revolutions": 3.0, "transient_revolutions": 1.0, "dt_fraction": 0.2}}


def _variant(kind: str, beta: float, seed: int, templates: str | None = None, **sections: dict) -> dict:
    base = FILL_ONLY if kind == "fill" else TURN
    merged = {k: dict(v) for k, v in base.items()}
    for section, values in sections.items():
        merged.setdefault(section, {}).update(values)
    merged.setdefault("numerics", {})["seed"] = seed
    return {"kind": kind, "beta": beta, "sections": merged, "templates": templates}


def _variants() -> dict[str, dict]:
    """Every variant by name: ``<kind>_<what>_s<seed>``, in the order ``run`` takes them.

    The ``turn`` variants run at dt 0.2 t_c, the ``fill`` ones at 0.1 (0.05 for ``dt0.05``):
    their settled beds give the time step's effect on the fill as well.
    """
    whole = {"pour_layer": 0.0, "trim": "height"}  # drumlig <= 0.2: pour the whole drum, cut at h0
    layered = {"pour_layer": 4.0, "max_pours": 80, "trim": "height"}
    out: dict[str, dict] = {
        "fill_L0_s10007": _variant("fill", 0.5, 10007, fill=whole),
        "fill_L4_s10007": _variant("fill", 0.5, 10007, fill=layered),
    }
    for seed in (10007, 20011):
        out[f"turn_L0_s{seed}"] = _variant("turn", 0.5, seed, fill=whole)
        out[f"turn_L4_s{seed}"] = _variant("turn", 0.5, seed, fill=layered)
    out["fill_L0_if0.10_s10007"] = _variant("fill", 0.5, 10007, fill={**whole, "insert_fraction": 0.10})
    out["fill_L0_classes15_s10007"] = _variant("fill", 0.5, 10007, fill=whole, particles={"size_classes": 15})
    out["fill_L2_s10007"] = _variant("fill", 0.5, 10007, fill={**layered, "pour_layer": 2.0, "max_pours": 120})
    out["fill_packed_s10007"] = _variant("fill", 0.5, 10007, templates="packed", fill={"trim": "height"})
    for seed in (10007, 20011):
        out[f"turn_packed_s{seed}"] = _variant("turn", 0.5, seed, templates="packed", fill={"trim": "height"})
        # the new default: the whole-drum pour trimmed to bed_packing 0.55 x the bed volume
        out[f"turn_count_s{seed}"] = _variant("turn", 0.5, seed, fill={"trim": "count", "bed_packing": 0.55})
    # the new default with the layered pour: same count, another still packing
    out["turn_L4count_s10007"] = _variant("turn", 0.5, 10007, fill={"pour_layer": 4.0, "max_pours": 80,
                                                                    "trim": "count", "bed_packing": 0.55})
    out["fill_packed2_s10007"] = _variant("fill", 0.5, 10007, templates="packed", fill={"trim": "height"})
    out["fill_L0_dt0.05_s10007"] = _variant("fill", 0.5, 10007, fill=whole, numerics={"dt_fraction": 0.05})
    return out


VARIANTS = _variants()


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def write_scene_file(path: Path, sections: dict) -> None:
    """A partial scene TOML (``[section] key = value``) that ``drumlig render --scene`` reads."""
    lines = []
    for section, values in sections.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n")


def render(root: Path, name: str) -> Path:
    """Render the variant's run folder unless it exists."""
    folder = root / "runs" / name
    if (folder / "scene.toml").is_file():
        return folder
    v = VARIANTS[name]
    scene_file = root / "scenes" / f"{name}.toml"
    scene_file.parent.mkdir(parents=True, exist_ok=True)
    write_scene_file(scene_file, v["sections"])
    cmd = DRUMLIG + ["render", "--scene", str(scene_file), *BASE_OPTIONS, "--beta", str(v["beta"]),
                     "--out", str(root / "runs"), "--name", name]
    if v["templates"]:
        cmd += ["--templates", str(Path(__file__).resolve().parent / "templates" / v["templates"])]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return folder


def state(folder: Path) -> str:
    path = folder / "status.json"
    return json.loads(path.read_text()).get("state", "pending") if path.is_file() else "pending"


def run_one(root: Path, name: str) -> str:
    """Run (or resume) one variant at one rank; its CPU time goes to ``cpu.json``."""
    folder = render(root, name)
    before = state(folder)
    if before == "done":
        _analyse(folder, name)
        return "done"
    cmd = DRUMLIG + ["run", str(folder), "--np", "1", "--quiet"] + ([] if before == "pending" else ["--resume"])
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    ledger_path = root / "cpu.json"
    ledger = json.loads(ledger_path.read_text()) if ledger_path.is_file() else {}
    ledger.setdefault(name, []).append({"cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
                                        "wall_s": round(time.monotonic() - t0, 2),
                                        "exit": os.waitstatus_to_exitcode(status), "state_before": before})
    ledger_path.write_text(json.dumps(ledger, indent=1))
    _analyse(folder, name)
    return state(folder)


def _analyse(folder: Path, name: str) -> None:
    """``drumlig analyse`` a finished ``turn`` variant that is not analysed yet."""
    if VARIANTS[name]["kind"] == "turn" and state(folder) == "done" and not (folder / "analysis" / "zones.json").is_file():
        subprocess.run(DRUMLIG + ["analyse", str(folder), "--quiet", "--jobs", "1"], stdout=subprocess.DEVNULL)


def read_binary_frame(path: Path, columns: list[str]) -> tuple[int, dict[str, np.ndarray]]:
    """The first frame of a LIGGGHTS binary ``dump custom`` file (layout: docs/engine.md, "Dumps").

    Returns the timestep and one array per column.
    """
    data = path.read_bytes()
    step, natoms, triclinic = struct.unpack_from("<qqi", data, 0)
    offset = 20 + 24 + 48 + (24 if triclinic else 0)
    nvals, nchunks = struct.unpack_from("<ii", data, offset)
    offset += 8
    chunks = []
    for _ in range(nchunks):
        (n,) = struct.unpack_from("<i", data, offset)
        chunks.append(np.frombuffer(data, "<f8", n, offset + 4))
        offset += 4 + 8 * n
    table = np.concatenate(chunks).reshape(natoms, nvals)
    return step, {c: table[:, i] for i, c in enumerate(columns)}


def _cap_solid(y: np.ndarray, r: np.ndarray, lo: float, hi: float) -> float:
    """Solid volume of spheres (centres ``y``, radii ``r``) between the planes y = lo < hi, m^3."""
    a = np.clip(lo - y, -r, r)
    b = np.clip(hi - y, -r, r)
    return float(np.sum(np.pi * (r**2 * (b - a) - (b**3 - a**3) / 3)))


def cap_packing(frame: dict[str, np.ndarray], drum_radius: float, length: float, depth: float) -> float:
    """Solid fraction of the drum's bottom cap, below y = -drum_radius + ``depth``.

    The cap lies below the surface of a still bed and below the flowing layer of a turning one
    (for the fills studied), so the same number measures both.
    """
    top = -drum_radius + depth
    half = math.sqrt(max(drum_radius**2 - top**2, 0.0))
    area = drum_radius**2 * math.acos(-top / drum_radius) - (-top) * half  # circular segment
    return _cap_solid(frame["y"], frame["radius"], -drum_radius, top) / (area * length)


#: The deep box, m: the rising passive bed of the C2 beta 0.5 scene, away from walls and surface.
DEEP_BOX = (0.0, 0.12, -0.14, -0.04)


def box_packing(frame: dict[str, np.ndarray], length: float, box: tuple[float, float, float, float] = DEEP_BOX) -> float:
    """Volume of the beads whose centres lie in the box ``(x0, x1, y0, y1)`` over its volume.

    Counting whole beads by their centres is unbiased on average for a box much larger than a
    bead (here 15 x 12 diameters), not bead by bead.
    """
    x0, x1, y0, y1 = box
    x, y, r = frame["x"], frame["y"], frame["radius"]
    inside = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    return float(np.sum(4 / 3 * np.pi * r[inside] ** 3)) / ((x1 - x0) * (y1 - y0) * length)


def rotating_packing(folder: Path, depth: float) -> dict[str, float]:
    """Cap packing of the settled bed and of the turning bed (full dumps after the transient)."""
    with open(folder / "scene.toml", "rb") as fh:
        rec = tomllib.load(fh)
    columns = list(rec["output"]["dump_columns"])
    rd, length = rec["inputs"]["geometry"]["drum_radius"], rec["inputs"]["geometry"]["drum_length"]
    settled = sorted(folder.glob("dumps/settled_*.bin"))
    still = read_binary_frame(settled[-1], columns)[1] if settled else None
    out = {"cap_still": cap_packing(still, rd, length, depth) if settled else math.nan,
           "box_still": box_packing(still, length) if settled else math.nan}
    skip = rec["inputs"]["numerics"]["transient_revolutions"] * rec["derived"]["steps_per_revolution"]
    turning, boxes = [], []
    for f in sorted(folder.glob("dumps/full_*.bin")):
        step, frame = read_binary_frame(f, columns)
        if step >= skip:
            turning.append(cap_packing(frame, rd, length, depth))
            boxes.append(box_packing(frame, length))
    for key, values in (("cap_turning", turning), ("box_turning", boxes)):
        out[key] = float(np.mean(values)) if values else math.nan
        out[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else math.nan
    return out


#: Depth of the bottom cap whose packing is compared between the still and the turning bed, m
#: (the bottom 0.08 m of the 0.2 m drum lies below the turning surface of a beta 0.5 C2 bed).
CAP_DEPTH = 0.08


def facts(root: Path, name: str) -> dict:
    """One table row from the run folder's files."""
    folder = root / "runs" / name
    row = {"variant": name, "kind": VARIANTS[name]["kind"], "state": state(folder)}
    ledger_path = root / "cpu.json"
    ledger = json.loads(ledger_path.read_text()) if ledger_path.is_file() else {}
    row["cpu_s"] = round(sum(e["cpu_s"] for e in ledger.get(name, [])), 1)
    stab = folder / "stability.json"
    if stab.is_file():
        st = json.loads(stab.read_text()).get("settling", {})
        row.update({k: st.get(k) for k in ("n_particles", "surface", "h0", "bulk_packing", "effective_packing")})
    with open(folder / "scene.toml", "rb") as fh:
        inputs = tomllib.load(fh)["inputs"]
    row.update(trim=inputs["fill"].get("trim", "height"), pour_layer=inputs["fill"].get("pour_layer", 0.0),
               insert_fraction=inputs["fill"]["insert_fraction"],
               size_classes=inputs["particles"]["size_classes"], dt_fraction=inputs["numerics"]["dt_fraction"],
               seed=inputs["numerics"]["seed"])
    if row["state"] == "done":
        row.update(rotating_packing(folder, CAP_DEPTH))
        if row["kind"] == "fill":  # its only "full" dump is the still bed at rotation start
            for key in ("cap_turning", "cap_turning_std", "box_turning", "box_turning_std"):
                row.pop(key)
    zones = folder / "analysis" / "zones.json"
    if zones.is_file():
        z = json.loads(zones.read_text())
        row.update({k: z.get(k) for k in ("zone1_peak", "zone1_angle", "zone2_peak", "zone2_angle", "zone3_extent")})
    return row


def cmd_run(args: argparse.Namespace) -> None:
    names = args.only.split(",") if args.only else list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; allowed: {', '.join(VARIANTS)}")
    for name in names:
        print(f"{time.strftime('%H:%M:%S')} {name}: {run_one(args.root, name)}", flush=True)


def cmd_table(args: argparse.Namespace) -> None:
    rows = [facts(args.root, n) for n in VARIANTS if (args.root / "runs" / n / "scene.toml").is_file()]
    cols = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
    for r in rows:
        print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) and math.isfinite(v) else f"{k}={v}"
                        for k, v in r.items()))
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run")
    p_run.add_argument("root", type=Path)
    p_run.add_argument("--only", default="")
    p_run.set_defaults(func=cmd_run)
    p_table = sub.add_parser("table")
    p_table.add_argument("root", type=Path)
    p_table.add_argument("--csv", type=Path)
    p_table.set_defaults(func=cmd_table)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
