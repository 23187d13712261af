"""The fidelity presets held to the map: validation points x presets x seeds.

Issue 11. At every validation point the reference is the ``standard`` preset (full drum with end
plates, dt 0.1 t_c, 4 revolutions); ``draft`` and ``fast`` are judged against it. Seeds are independent fills
(``--seed``): two of the draft at every point and of the reference at two points, so that every
error comes with its seed-to-seed spread; one ``paper`` run (dt 0.05 t_c) checks dt 0.1 against
0.05 at a point other than the earlier study's.

The validation points (besides the earlier study's C2, 20 rpm, beta 0.5), and why:

* ``C2_rpm20_b-1.0``: low beta on C2, chosen as Monoflow-down (the draft campaign's MD point
  on C2); its reference came out Biflow next to the boundary (under share 0.857 against the
  MD threshold 0.9), so it is the point just above the low-side boundary;
* ``C1_rpm20_b-1.0``: Monoflow-down for certain (the draft campaign's under share 1.0 on C1):
  the top bins empty, the flow under the pipe only -- the low side of the boundary;
* ``C1_rpm20_b1.5``: just below Monoflow-up at high beta (C1 goes MU at beta 2 in the draft
  campaign): the weak flow under the pipe that the draft may lose;
* ``C2_rpm10_b0.5`` and ``C2_rpm40_b0.5``: the slowest and fastest speeds (Fr 0.022 and 0.357):
  rolling resistance and wall slip matter most at the ends of the speed range;
* ``C0_rpm20_b0.5`` and ``C3_rpm20_b0.5``: the biggest and smallest pipes (Rd/Rp 10/3 and 15):
  a slab 5 diameters thick against a pipe 30 beads or 6 beads across;
* ``C2_rpm20_b3.0``: a fill well above the pipe (beta 3 >= 2), where the draft slab lost the
  fast flow over the pipe and the shadow behind it.

Only the ``drumlig`` command line is used (``render``, ``run``, ``analyse``) and only the run
folders' files are read (``scene.toml``, ``status.json``, ``stability.json``, ``analysis/``):
the package's Python internals are being restructured. Profile errors reuse
``bench/compare_profiles.py`` (it reads the same files): the relative L2 error over the bins
where the reference holds at least one bead per frame, as in ``bench/fidelity_study.py``.

Usage::

    python bench/fidelity_map.py run    RUNS_DIR [--jobs 1] [--np 1] [--only PATTERN]
    python bench/fidelity_map.py table  RUNS_DIR [--docs docs/fidelity-map]
    python bench/fidelity_map.py figure RUNS_DIR [--docs docs/fidelity-map]
    python bench/fidelity_map.py plan   [RUNS_DIR]

The reference profile of a point is the bin-wise mean over its reference seeds; the
``standard`` rows give each seed's error against that mean, ``ref_seed_*_err`` the error of one
reference seed against the other and ``ref_rev_*_spread`` the reference's revolution-to-revolution
spread (the floors: an error below either, or below the preset's own seed spread or revolution
spread, is "no measurable difference", column ``*_measurable``). ``table`` writes ``runs.csv``
(one row per run) and ``map.csv`` (one row per point and preset: means over seeds and their
sample standard deviations, CPU ratio to the reference, regime agreement), and archives every
finished run's small results under ``docs/fidelity-map/archive/`` (``bench/archive.py``: the
scene, record, stability report, profiles, zones, regime and CPU, about 50 kB a run), from
which ``table`` and ``figure`` read the runs whose folders are gone.

``run`` takes the jobs in the order of :func:`plan` (point by point: two draft seeds and the
reference, and the second reference seed or the dt check where there is one; ``fast`` last), renders what is missing, runs what is not done
(resuming interrupted runs), analyses what is not analysed and skips the rest, so it can be
stopped and started again. Every attempt's CPU time (``wait4`` of ``drumlig run`` and of
``drumlig analyse``, children included) goes to ``RUNS_DIR/ledger.json``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import fnmatch
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ledger import append_ledger, read_ledger  # bench/ledger.py, beside this script

HERE = Path(__file__).resolve().parent
DRUMLIG = [sys.executable, "-m", "drumlig"]
SEEDS = (10007, 20011)
REFERENCE = "standard"
#: Bins compared: those the reference fills with at least this many beads per frame on average
#: (bench/fidelity_study.py: a bin visited now and then has a mean speed that is noise).
MIN_COUNT = 1.0


@dataclass(frozen=True)
class Point:
    """One validation point of the map."""

    cfg: str
    rpm: float
    beta: float
    why: str

    @property
    def name(self) -> str:
        return f"{self.cfg}_rpm{self.rpm:g}_b{self.beta:.1f}"


POINTS = (
    Point("C2", 20, 0.5, "the earlier study's point (Biflow)"),
    Point("C2", 20, -1.0, "low beta, next to the MD boundary (reference BF, under share 0.857)"),
    Point("C1", 20, -1.0, "Monoflow-down at low beta (draft campaign: under share 1.0)"),
    Point("C1", 20, 1.5, "just below Monoflow-up at high beta"),
    Point("C2", 40, 0.5, "fastest speed, Fr 0.357"),
    Point("C0", 20, 0.5, "biggest pipe, Rd/Rp 10/3"),
    Point("C3", 20, 0.5, "smallest pipe, Rd/Rp 15"),
    Point("C2", 20, 3.0, "fill well above the pipe, beta 3"),
    # last: twice the steps of 20 rpm, the dearest point (its reference about 40 core-minutes)
    Point("C2", 10, 0.5, "slowest speed, Fr 0.022"),
)
POINTS_BY_NAME = {p.name: p for p in POINTS}
#: Points whose reference is run with two seeds; the point whose dt 0.1 is checked against 0.05.
REFERENCE_SEED_POINTS = ("C2_rpm20_b0.5", "C2_rpm20_b-1.0")
DT_CHECK_POINT = "C2_rpm40_b0.5"


@dataclass(frozen=True)
class Job:
    point: Point
    preset: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.point.name}__{self.preset}__s{self.seed}"


def plan() -> list[Job]:
    """Every run of the study, most needed first: point by point, both draft seeds and the
    reference (so that each finished point gives an error with its seed spread, and a study cut
    short still has whole points); the second reference seeds and the dt check as soon as their
    point is whole (the floor of every error and the two-seed check of the count-trimmed fill;
    dt 0.05 against 0.1); then ``fast`` (the full drum at the draft's step) at every point, one
    seed."""
    jobs = []
    for p in POINTS:
        jobs += [Job(p, "draft", s) for s in SEEDS] + [Job(p, REFERENCE, SEEDS[0])]
        if p.name in REFERENCE_SEED_POINTS:
            jobs.append(Job(p, REFERENCE, SEEDS[1]))
        if p.name == DT_CHECK_POINT:
            jobs.append(Job(p, "paper", SEEDS[0]))
    jobs += [Job(p, "fast", SEEDS[0]) for p in POINTS]
    return jobs


# -- ledger ------------------------------------------------------------------------------------

#: The CPU ledger, beside the runs (bench/ledger.py).
LEDGER = "ledger.json"


def cpu_of(root: Path, name: str, step: str) -> float:
    """Core-seconds spent on ``step`` ("run" or "analyse") of a job, summed over attempts."""
    return sum(e["cpu_s"] for e in read_ledger(root / LEDGER).get(name, []) if e.get("step") == step)


def engine_cpu(folder: Path) -> float:
    """Core-seconds of a run's engine sessions by its own record (``status.json``): each
    session's CPU time, or for a session killed before it could record one, its wall time x
    ranks (an upper bound on a machine not oversubscribed).

    The ledger misses the sessions of a runner that outlived this script (the script stopped,
    its ``drumlig run`` finished the run on its own): a resumed reference once read 12.5 s."""
    path = folder / "status.json"
    record = json.loads(path.read_text()) if path.is_file() else {}
    total = 0.0
    for session in [record] + list(record.get("history") or []):
        cpu = session.get("cpu_time_s")
        if cpu is None:
            cpu = float(session.get("wall_time_s") or 0.0) * int(session.get("np") or record.get("np") or 1)
        total += float(cpu)
    return total


# -- one job -------------------------------------------------------------------------------------

def folder_of(root: Path, job: Job) -> Path:
    return root / "runs" / job.name


def run_state(folder: Path) -> str:
    """The run's state as ``status.json`` records it (``pending`` before the first run)."""
    path = folder / "status.json"
    if not path.is_file():
        return "pending"
    return json.loads(path.read_text()).get("state") or "pending"


def is_analysed(folder: Path) -> bool:
    return all((folder / "analysis" / f).is_file() for f in ("ring_profile.csv", "zones.json", "regime.json"))


def _timed(cmd: list[str], log: Path) -> tuple[int, float, float, str]:
    """Run ``cmd``; exit code, CPU core-seconds (children included), wall seconds, stderr tail."""
    t0 = time.monotonic()
    with open(log, "w+b") as errfile:  # a pipe could fill and block
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=errfile)
        _, status, usage = os.wait4(proc.pid, 0)
        errfile.seek(0)
        err = errfile.read().decode(errors="replace").strip()
    return (os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime, time.monotonic() - t0, err[-500:])


#: The scene every job starts from: the count-trimmed fill (docs/deck.md, "Fill").
BASE_SCENE = Path(__file__).with_name("fidelity_map_scene.toml")


def render(root: Path, job: Job) -> Path:
    """Render the job's run folder with ``drumlig render`` unless it exists."""
    folder = folder_of(root, job)
    if (folder / "scene.toml").is_file():
        return folder
    p = job.point
    cmd = DRUMLIG + ["render", "--scene", str(BASE_SCENE), "--fidelity", job.preset, "--cfg", p.cfg, "--rpm", f"{p.rpm:g}",
                     "--beta", f"{p.beta:g}", "--seed", str(job.seed), "--out", str(root / "runs"),
                     "--name", job.name]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"render {job.name}: {done.stderr.strip()}")
    return folder


def is_archived(job: Job) -> bool:
    """Whether ``table`` archived the job's finished run (it is then done, folder or not)."""
    return (ARCHIVE / job.name / CPU_FILE).is_file()


def do_job(root: Path, job: Job, np: int) -> str:
    """Render, run (or resume) and analyse one job; what is done already is skipped, and so is
    a job whose finished run the archive holds (its folder lost with a disk)."""
    if not folder_of(root, job).exists() and is_archived(job):
        return "done (archived)"
    folder = render(root, job)
    state = run_state(folder)
    if state == "failed":
        return "failed earlier (see status.json; not retried)"
    if state != "done":
        cmd = DRUMLIG + ["run", str(folder), "--np", str(np), "--quiet"]
        if state != "pending":
            cmd.append("--resume")
        rc, cpu, wall, err = _timed(cmd, folder / "map-run.stderr")
        append_ledger(root / LEDGER, job.name, {"step": "run", "cpu_s": round(cpu, 2), "wall_s": round(wall, 2),
                                       "np": np, "exit": rc, "state_before": state, "stderr": err,
                                       "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        state = run_state(folder)
        if state != "done":
            return f"{state} (exit {rc}): {err.splitlines()[-1] if err else ''}"
    if not is_analysed(folder):
        cmd = DRUMLIG + ["analyse", str(folder), "--quiet", "--jobs", "1"]
        rc, cpu, wall, err = _timed(cmd, folder / "map-analyse.stderr")
        append_ledger(root / LEDGER, job.name, {"step": "analyse", "cpu_s": round(cpu, 2), "wall_s": round(wall, 2),
                                       "exit": rc, "stderr": err})
        if rc != 0:
            return f"analysis failed (exit {rc}): {err.splitlines()[-1] if err else ''}"
    return "done"


def selected(pattern: str) -> list[Job]:
    jobs = plan()
    if not pattern:
        return jobs
    chosen = [j for j in jobs if any(fnmatch.fnmatch(j.name, p) for p in pattern.split(","))]
    if not chosen:
        raise SystemExit(f"--only {pattern!r} matches no job; jobs are named like {jobs[0].name}")
    return chosen


def cmd_run(args: argparse.Namespace) -> None:
    args.root.mkdir(parents=True, exist_ok=True)
    jobs = selected(args.only)
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(do_job, args.root, j, args.np): j for j in jobs}
        for fut in concurrent.futures.as_completed(futures):
            try:
                outcome = fut.result()
            except Exception as exc:  # one job failing must not stop the others
                outcome = f"error {exc}"
            print(f"{time.strftime('%H:%M:%S')} {futures[fut].name}: {outcome}", flush=True)


def cmd_plan(args: argparse.Namespace) -> None:
    """The jobs in run order; with a study folder, each job's state (run folder, else archive)."""
    for j in plan():
        state = ""
        if args.root is not None:
            folder = folder_of(args.root, j)
            state = run_state(folder) if folder.exists() else "pending"
            if state != "done" and is_archived(j):
                state = "done (archived)"
        print(f"{j.name:40s} {state:16s} {j.point.why}")


# -- the table -----------------------------------------------------------------------------------

def _compare_profiles():
    sys.path.insert(0, str(HERE))
    import compare_profiles

    return compare_profiles


#: Where ``table`` keeps the results of every finished run (bench/archive.py), and where it reads
#: them back for runs whose folders are gone: references cost hours, and disks get lost.
ARCHIVE = HERE.parent / "docs" / "fidelity-map" / "archive"
#: The CPU of an archived run (core-seconds of its engine sessions and of its analysis).
CPU_FILE = "cpu.json"


def load_run(root: Path, job: Job, archive: Path | None = ARCHIVE, keep: bool = False) -> dict | None:
    """The analysed files of a finished job, or ``None``.

    Read from the run folder when it is there (and then, with ``keep``, archived), else from
    its archive under ``archive``."""
    folder = folder_of(root, job)
    if run_state(folder) == "done" and is_analysed(folder):
        data = _compare_profiles().load(folder)
        data["cpu_run"] = max(cpu_of(root, job.name, "run"), engine_cpu(folder))
        data["cpu_analyse"] = cpu_of(root, job.name, "analyse")
        if keep and archive is not None:
            cpu = {"run": round(data["cpu_run"], 1), "analyse": round(data["cpu_analyse"], 1)}
            _archive().archive_run(folder, archive, {CPU_FILE: json.dumps(cpu) + "\n"})
    elif archive is not None and (archive / job.name / CPU_FILE).is_file() and is_analysed(archive / job.name):
        data = _compare_profiles().load(archive / job.name)
        cpu = json.loads((archive / job.name / CPU_FILE).read_text())
        data["cpu_run"], data["cpu_analyse"] = float(cpu["run"]), float(cpu["analyse"])
    else:
        return None
    data["scene"] = data.get("scene") or {}
    return data


def _archive():
    sys.path.insert(0, str(HERE))
    import archive

    return archive


def mean_profile(runs: list[dict]):
    """The bin-wise mean of the runs' ring profiles (the reference when it has several seeds)."""
    if len(runs) == 1:
        return runs[0]["profile"]
    frames = [r["profile"] for r in runs]
    mean = frames[0].copy()
    for col in ("speed_scaled", "packing", "count"):
        mean[col] = sum(f[col] for f in frames) / len(frames)
    for col in ("speed_scaled_std", "packing_std"):  # the revolutions' spread of the mean
        mean[col] = (sum(f[col] ** 2 for f in frames) / len(frames)) ** 0.5
    return mean


def _settling(data: dict) -> dict:
    return data["stability"].get("settling", {}) if data.get("stability") else {}


def run_row(point: Point, job: Job, data: dict, ref_profile, ref_cpu: float) -> dict:
    """One row per run: errors against the point's reference and the zone values."""
    cp = _compare_profiles()
    sp = cp.rel_l2(data["profile"], ref_profile, "speed_scaled", MIN_COUNT)
    pk = cp.rel_l2(data["profile"], ref_profile, "packing", MIN_COUNT)
    z, r, st = data["zones"], data["regime"], _settling(data)
    cpu = data["cpu_run"] + data["cpu_analyse"]
    return {
        "point": point.name, "preset": job.preset, "seed": job.seed,
        "cpu_s": round(cpu, 1), "cpu_ratio": round(ref_cpu / cpu, 2) if cpu > 0 and ref_cpu > 0 else math.nan,
        "speed_err": sp["err"], "speed_rev_spread": sp["run_spread"],
        "packing_err": pk["err"], "packing_rev_spread": pk["run_spread"],
        "zone1_peak": z.get("zone1_peak"), "zone1_angle": z.get("zone1_angle"),
        "zone2_peak": z.get("zone2_peak"), "zone2_angle": z.get("zone2_angle"),
        "zone3_extent": z.get("zone3_extent"),
        "regime": r.get("regime", ""), "under_share": (r.get("evidence") or {}).get("under_share"),
        "n_atoms": (data["stability"].get("atoms") or {}).get("at_rotation_start"),
        "bulk_packing": st.get("bulk_packing"), "surface": st.get("surface"),
        "fidelity_recorded": data["scene"].get("run", {}).get("fidelity", ""),
    }


def _mean_spread(values: list[float]) -> tuple[float, float]:
    """Mean and seed-to-seed spread (sample standard deviation; NaN for one seed)."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return math.nan, math.nan
    m = sum(vals) / len(vals)
    if len(vals) < 2:
        return m, math.nan
    return m, math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1))


SUMMED = ("cpu_s", "speed_err", "packing_err", "speed_rev_spread", "packing_rev_spread", "zone1_peak",
          "zone1_angle", "zone2_peak", "zone2_angle", "zone3_extent", "under_share", "n_atoms", "bulk_packing")


def summary_row(rows: list[dict], ref_cpu: float, ref_regime: str, floor: dict) -> dict:
    """One row per point and preset: means over seeds with their spreads."""
    out = {"point": rows[0]["point"], "preset": rows[0]["preset"], "seeds": len(rows),
           "regime": "/".join(sorted({r["regime"] for r in rows})), "ref_regime": ref_regime}
    for key in SUMMED:
        m, s = _mean_spread([r[key] for r in rows])
        out[key], out[f"{key}_spread"] = m, s
    out["cpu_ratio"] = ref_cpu / out["cpu_s"] if out["cpu_s"] and ref_cpu else math.nan
    out["regime_agrees"] = all(r["regime"] == ref_regime for r in rows)
    out.update(floor)
    for key in ("speed", "packing"):
        # the largest of the preset's own seed spread and revolution spread, the reference's
        # seed difference and its revolution spread, where known: a difference either run's
        # own revolutions show is no difference between the two
        floors = [v for v in (out[f"{key}_err_spread"], out[f"{key}_rev_spread"],
                              floor.get(f"ref_seed_{key}_err", math.nan),
                              floor.get(f"ref_rev_{key}_spread", math.nan)) if math.isfinite(v)]
        err = out[f"{key}_err"]
        out[f"{key}_measurable"] = bool(err > max(floors)) if floors else ""
    return out


def table(root: Path, archive: Path | None = ARCHIVE, keep: bool = False) -> tuple[list[dict], list[dict]]:
    """Per-run rows and per-(point, preset) rows of every point whose reference is done (from
    the run folders under ``root``, or from ``archive`` for runs no longer there; ``keep``
    archives what was read from a folder)."""
    cp = _compare_profiles()
    runs, summary = [], []
    for point in POINTS:
        # each finished job read (and archived) once
        loaded = {j: d for j in plan() if j.point == point for d in [load_run(root, j, archive, keep)] if d is not None}
        refs = [(j, d) for j, d in loaded.items() if j.preset == REFERENCE]
        if not refs:
            print(f"{point.name}: no reference yet, left out", file=sys.stderr)
            continue
        ref_profile = mean_profile([d for _, d in refs])
        ref_cpu = sum(d["cpu_run"] + d["cpu_analyse"] for _, d in refs) / len(refs)
        ref_regime = refs[0][1]["regime"].get("regime", "")
        # the reference's own revolution-to-revolution spread, mean over its seeds
        floor = {f"ref_rev_{key}_spread": sum(cp.rel_l2(d["profile"], ref_profile, col, MIN_COUNT)["run_spread"]
                                              for _, d in refs) / len(refs)
                 for key, col in (("speed", "speed_scaled"), ("packing", "packing"))}
        if len(refs) >= 2:  # the seed-to-seed difference of the reference itself
            a, b = refs[0][1]["profile"], refs[1][1]["profile"]
            floor.update({"ref_seed_speed_err": cp.rel_l2(b, a, "speed_scaled", MIN_COUNT)["err"],
                          "ref_seed_packing_err": cp.rel_l2(b, a, "packing", MIN_COUNT)["err"]})
        presets: dict[str, list[dict]] = {}
        for job, data in loaded.items():
            row = run_row(point, job, data, ref_profile, ref_cpu)
            runs.append(row)
            presets.setdefault(job.preset, []).append(row)
        for preset_rows in presets.values():
            summary.append(summary_row(preset_rows, ref_cpu, ref_regime, floor))
    return runs, summary


RUN_COLUMNS = ["point", "preset", "seed", "cpu_s", "cpu_ratio", "speed_err", "speed_rev_spread",
               "packing_err", "packing_rev_spread", "zone1_peak", "zone1_angle", "zone2_peak",
               "zone2_angle", "zone3_extent", "regime", "under_share", "n_atoms", "bulk_packing",
               "surface", "fidelity_recorded"]
SUMMARY_COLUMNS = (["point", "preset", "seeds", "cpu_ratio"]
                   + [c for k in SUMMED for c in (k, f"{k}_spread")]
                   + ["ref_seed_speed_err", "ref_seed_packing_err", "ref_rev_speed_spread", "ref_rev_packing_spread",
                      "speed_measurable", "packing_measurable",
                      "regime", "ref_regime", "regime_agrees"])


def _write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else
                            ("" if isinstance(v, float) else v)) for k, v in r.items()})


def worst_cases(summary: list[dict]) -> list[str]:
    """One line per preset: its worst speed and packing errors over the map."""
    lines = []
    for preset in sorted({r["preset"] for r in summary}):
        rows = [r for r in summary if r["preset"] == preset]
        ws = max(rows, key=lambda r: r["speed_err"] if math.isfinite(r["speed_err"]) else -1)
        wp = max(rows, key=lambda r: r["packing_err"] if math.isfinite(r["packing_err"]) else -1)
        lines.append(f"{preset}: worst speed error {ws['speed_err']:.3g} (+-{ws['speed_err_spread']:.2g}) at "
                     f"{ws['point']}, worst packing error {wp['packing_err']:.3g} (+-{wp['packing_err_spread']:.2g}) at "
                     f"{wp['point']}, over {len(rows)} point(s); regime agrees at "
                     f"{sum(bool(r['regime_agrees']) for r in rows)}/{len(rows)}")
    return lines


def _pct(value: float, spread: float) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{100 * value:.1f} %" + (f" +- {100 * spread:.1f}" if math.isfinite(spread) else "")


def _peak(r: dict, zone: str) -> str:
    value, angle = r[f"{zone}_peak"], r[f"{zone}_angle"]
    return f"{value:.3f} ({angle:.0f})" if math.isfinite(value) and math.isfinite(angle) else "-"


def markdown(summary: list[dict]) -> str:
    """The map as a Markdown table: one row per point and preset (``docs/fidelity-map/map.md``).

    Errors are seed means +- their seed-to-seed spread, in per cent, with the runs' own
    revolution-to-revolution spread beside them; "not measurable" marks an error below a floor:
    its own seed or revolution spread, the reference's seed difference or revolution spread."""
    head = ("| point | preset | seeds | CPU core-s | x less CPU | speed error (rev. spread) | packing error (rev. spread) "
            "| zone I peak (deg) | zone II peak (deg) | zone III deg | call (reference's) |\n|" + "---|" * 11 + "\n")
    lines = []
    for r in summary:
        def err(key):
            rev = _pct(r[f"{key}_rev_spread"], math.nan)
            if r["preset"] == REFERENCE:  # its own floors: the seeds' difference, the revolutions' spread
                seeds = r.get(f"ref_seed_{key}_err", math.nan)
                return f"seeds {_pct(seeds, math.nan)} apart ({rev})" if math.isfinite(seeds) else f"- ({rev})"
            text = f"{_pct(r[f'{key}_err'], r[f'{key}_err_spread'])} ({rev})"
            return text + (" not measurable" if r.get(f"{key}_measurable") is False else "")
        ratio = "reference" if r["preset"] == REFERENCE else f"{r['cpu_ratio']:.1f}"
        lines.append(f"| {r['point']} | {r['preset']} | {r['seeds']} | {r['cpu_s']:.0f} | {ratio} | {err('speed')} | "
                     f"{err('packing')} | {_peak(r, 'zone1')} | {_peak(r, 'zone2')} | {r['zone3_extent']:.0f} | "
                     f"{r['regime']} ({r['ref_regime']}) |")
    return head + "\n".join(lines) + "\n"


#: What ``drumlig render --fidelity X`` prints comes from here (drumlig.render.fidelity).
MEASURED_JSON = HERE.parent / "drumlig" / "render" / "fidelity_measured.json"


def _finite(v) -> float | None:
    return round(float(v), 4) if v is not None and math.isfinite(v) else None


def _beyond_noise(rows: list[dict], key: str) -> int | None:
    flags = [r.get(f"{key}_measurable") for r in rows]
    return sum(flags) if all(isinstance(f, bool) for f in flags) else None


def measured(summary: list[dict]) -> dict:
    """Each preset's worst case over the points measured, for the package's measured file."""
    presets = {}
    for preset in sorted({r["preset"] for r in summary}):
        rows = [r for r in summary if r["preset"] == preset]
        if preset == REFERENCE:
            floors = [r for r in rows if math.isfinite(r.get("ref_seed_speed_err", math.nan))]
            presets[preset] = {
                "reference": True, "points": len(rows),
                "speed_floor": max((r["ref_seed_speed_err"] for r in floors), default=math.nan),
                "packing_floor": max((r["ref_seed_packing_err"] for r in floors), default=math.nan),
            }
            continue
        key = lambda name: (lambda r: r[name] if math.isfinite(r[name]) else -1.0)  # noqa: E731
        ws, wp = max(rows, key=key("speed_err")), max(rows, key=key("packing_err"))
        ratios = [r["cpu_ratio"] for r in rows if math.isfinite(r["cpu_ratio"])]
        presets[preset] = {
            "points": len(rows), "point_names": [r["point"] for r in rows],
            "speed_err": _finite(ws["speed_err"]), "speed_spread": _finite(ws["speed_err_spread"]),
            "speed_point": ws["point"],
            "packing_err": _finite(wp["packing_err"]), "packing_spread": _finite(wp["packing_err_spread"]),
            "packing_point": wp["point"],
            "cpu_ratio_min": _finite(min(ratios, default=math.nan)), "cpu_ratio_max": _finite(max(ratios, default=math.nan)),
            "regime_agrees": sum(bool(r["regime_agrees"]) for r in rows),
            # at how many points the error stands above its floors (the rest: no measurable
            # difference); unknown where a point had no floor to judge by
            "speed_beyond_noise": _beyond_noise(rows, "speed"),
            "packing_beyond_noise": _beyond_noise(rows, "packing"),
        }
    for entry in presets.values():
        for k, v in entry.items():
            if isinstance(v, float) and not math.isfinite(v):
                entry[k] = None
    return {"written": time.strftime("%Y-%m-%d"), "source": "bench/fidelity_map.py table (docs/fidelity.md)",
            "points_planned": len(POINTS), "reference": REFERENCE, "presets": presets}


def cmd_table(args: argparse.Namespace) -> None:
    runs, summary = table(args.root, args.docs / "archive", keep=True)
    args.docs.mkdir(parents=True, exist_ok=True)
    _write_csv(args.docs / "runs.csv", runs, RUN_COLUMNS)
    _write_csv(args.docs / "map.csv", summary, SUMMARY_COLUMNS)
    (args.docs / "map.md").write_text(markdown(summary))
    for line in worst_cases(summary):
        print(line)
    if args.package:
        MEASURED_JSON.write_text(json.dumps(measured(summary), indent=1) + "\n")
        print(f"wrote {MEASURED_JSON}")
    print(f"wrote {args.docs / 'runs.csv'} ({len(runs)} runs) and {args.docs / 'map.csv'} ({len(summary)} rows)")


def cmd_figure(args: argparse.Namespace) -> None:
    """Error against CPU time: one mark per point and preset, seed spreads as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    _, summary = table(args.root, args.docs / "archive")
    fig, axes = plt.subplots(1, 2, figsize=(10, 5.2), sharex=True, layout="constrained")
    markers = dict(zip([p.name for p in POINTS], "os^vD<>pxh"))
    colours = {"draft": "C0", "standard": "C1", "paper": "C2", "fast": "C3"}
    for ax, key in zip(axes, ("speed_err", "packing_err")):
        for r in summary:
            if not math.isfinite(r[key]):
                continue
            err = r[f"{key}_spread"] if math.isfinite(r[f"{key}_spread"]) else 0.0
            xerr = r["cpu_s_spread"] if math.isfinite(r["cpu_s_spread"]) else 0.0
            ax.errorbar(r["cpu_s"], r[key], yerr=err, xerr=xerr, marker=markers.get(r["point"], "o"),
                        color=colours.get(r["preset"], "k"), ls="none", capsize=2,
                        label=f"{r['preset']} {r['point']}")
        ax.axhline(0.10 if key == "speed_err" else 0.05, color="k", ls="--", lw=1)
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())  # plain core-seconds: 500, 1000, 2000
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xticks([50, 100, 200, 500, 1000, 2000, 5000])
        ax.set_ylim(bottom=0)
        ax.set_xlabel("CPU time (engine + analysis), core-seconds, one rank")
        ax.set_ylabel(f"{key.split('_')[0]} profile: rel. L2 error against the reference")
    axes[0].set_title("speed (dashed: 10 % bound)")
    axes[1].set_title("packing (dashed: 5 % bound)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="outside lower center", ncols=4)
    args.docs.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.docs / "error_vs_cpu.png", dpi=120)
    print(f"wrote {args.docs / 'error_vs_cpu.png'}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="render, run and analyse the jobs (resumable)")
    p_run.add_argument("root", type=Path, help="folder of the study's runs (outside the repository)")
    p_run.add_argument("--jobs", type=int, default=1, help="runs at once (default 1)")
    p_run.add_argument("--np", type=int, default=1, help="MPI ranks per run (default 1)")
    p_run.add_argument("--only", default="", help="comma-separated shell patterns of job names")
    p_run.set_defaults(func=cmd_run)
    for name, func in (("table", cmd_table), ("figure", cmd_figure)):
        p = sub.add_parser(name, help=f"write the {name} from the finished runs")
        p.add_argument("root", type=Path)
        p.add_argument("--docs", type=Path, default=Path("docs/fidelity-map"))
        if name == "table":
            p.add_argument("--package", action="store_true",
                           help="also write drumlig/render/fidelity_measured.json (what render --fidelity prints)")
        p.set_defaults(func=func)
    p_plan = sub.add_parser("plan", help="list the jobs in run order (with ROOT: and their state)")
    p_plan.add_argument("root", type=Path, nargs="?", help="folder of the study's runs")
    p_plan.set_defaults(func=cmd_plan)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
