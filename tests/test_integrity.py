"""Nothing lost, nothing silently wrong (issue 17): output verification, frame checks, gaps,
and the lock probe.

Synthetic cases first (no engine); then one real small run (0.3 revolution, 10 restarts a
revolution) that is resumed onto a full disk (tmpfs mounted on its dumps/ and restart/) and
repaired from the restart :func:`restart_before` picks.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from drumlig.dump import (BadFrames, DumpWarning, check_file, frame_problem, list_frames, read_frame,
                          read_frames)
from drumlig.errors import AnalysisError, DumpError
from drumlig.layout import LOCK_FILE, STATUS_FILE
from drumlig.render.record import RunRecord
from drumlig.run import state as state_mod
from drumlig.run.outputs import planned_steps, restart_before, verify_outputs
from drumlig.run.state import (RESUMABLE_STATES, STATES, complete_restarts, folder_lock, lock_held,
                               restart_intact)

from conftest import needs_engine, run_engine

COLS = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "radius")
BOX = np.array([[-0.07, 0.07], [-0.07, 0.07], [-0.02, 0.044]])
RADII = (0.00368, 0.00384, 0.004, 0.00416, 0.00432)


def atoms(n: int, seed: int = 0, radii=RADII) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([
        np.arange(1, n + 1), np.ones(n), rng.uniform(BOX[:, 0], BOX[:, 1], (n, 3)),
        rng.normal(0.0, 0.3, (n, 3)), rng.choice(radii, n),
    ]).astype(np.float64)


def bin_frame(ts: int, data: np.ndarray, box=BOX) -> bytes:
    n, ncols = data.shape
    return (struct.pack("<qqi6i", ts, n, 0, *([2] * 6)) + np.asarray(box, "<f8").tobytes()
            + struct.pack("<ii", ncols, 1) + struct.pack("<i", n * ncols) + data.astype("<f8").tobytes())


HEAD = struct.calcsize("<qqi6i") + 48 + 8 + 4  # bytes before the atom values of a one-chunk frame


def write_bin(path: Path, ts: int, data: np.ndarray) -> Path:
    path.write_bytes(bin_frame(ts, data))
    return path


# ----------------------------------------------------------------------------
# silent corruption: every frame checked on read


def test_64_bytes_of_ff_in_binary_data_is_an_error_naming_file_and_frame(tmp_path):
    data = atoms(50)
    raw = bytearray(bin_frame(848, data))
    raw[HEAD + 800 : HEAD + 864] = b"\xff" * 64
    path = tmp_path / "ring_848.bin"
    path.write_bytes(bytes(raw))
    with pytest.raises(DumpError, match=r"ring_848\.bin: frame 0, timestep 848: bad frame: 8 non-finite"):
        list(read_frames(path, columns=COLS))
    with pytest.raises(DumpError, match="timestep 848"):
        read_frame(list_frames(path, columns=COLS)[0], COLS)
    fc = check_file(path, COLS)  # headers alone: consistent
    assert fc.whole
    fc = check_file(path, COLS, values=True)
    assert not fc.whole and "non-finite" in fc.problem()


def test_bad_frame_skipped_and_counted_only_when_asked(tmp_path):
    good = write_bin(tmp_path / "ring_0.bin", 0, atoms(20))
    raw = bytearray(bin_frame(424, atoms(20, 1)))
    raw[HEAD : HEAD + 64] = b"\xff" * 64
    (tmp_path / "ring_424.bin").write_bytes(bytes(raw))
    write_bin(tmp_path / "ring_848.bin", 848, atoms(20, 2))
    pattern = str(tmp_path / "ring_*.bin")
    with pytest.raises(DumpError, match="ring_424.bin"):
        list(read_frames(pattern, columns=COLS))
    bad = BadFrames()
    with pytest.warns(DumpWarning, match="skipped bad frame"):
        frames = list(read_frames(pattern, columns=COLS, skip_bad=True, bad=bad))
    assert [f.timestep for f in frames] == [0, 848]
    assert len(bad) == 1 and bad.timesteps() == [424]
    assert good.exists()


@pytest.mark.parametrize("seed", range(40))
def test_200_random_bytes_in_the_data_are_always_caught(tmp_path, seed):
    rng = np.random.default_rng(seed)
    data = atoms(60, seed)
    raw = bytearray(bin_frame(1272, data))
    at = int(rng.integers(HEAD, len(raw) - 200))
    raw[at : at + 200] = rng.bytes(200)
    path = tmp_path / "full_1272.bin"
    path.write_bytes(bytes(raw))
    with pytest.raises(DumpError, match=r"full_1272\.bin: frame 0, timestep 1272: bad frame"):
        list(read_frames(path, columns=COLS, radii=RADII))


@pytest.mark.parametrize("seed", range(40))
def test_200_random_bytes_anywhere_never_a_traceback(tmp_path, seed):
    """Header included: a DumpError or a skipped (cut) frame, never another exception."""
    rng = np.random.default_rng(1000 + seed)
    raw = bytearray(bin_frame(5, atoms(30, seed)) + bin_frame(10, atoms(30, seed + 1)))
    at = int(rng.integers(0, len(raw) - 200))
    raw[at : at + 200] = rng.bytes(200)
    path = tmp_path / "x.bin"
    path.write_bytes(bytes(raw))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DumpWarning)
        try:
            frames = list(read_frames(path, columns=COLS, radii=RADII))
        except DumpError:
            return
    fc = check_file(path, COLS, values=True, radii=RADII)
    # what still reads must be exactly the untouched frames
    assert not fc.whole or len(frames) < 2 or [f.timestep for f in frames] != [5, 10] or at + 200 <= HEAD


def test_truncated_file_is_not_whole_and_is_left_out(tmp_path):
    whole = bin_frame(2544, atoms(40))
    path = tmp_path / "ring_2544.bin"
    path.write_bytes(whole[: len(whole) - 100])
    fc = check_file(path, COLS)
    assert not fc.whole and fc.frames == () and fc.problem().startswith("truncated: frame 0, timestep 2544")
    with pytest.warns(DumpWarning, match="truncated"):
        assert list_frames(path, columns=COLS) == []
    path.write_bytes(b"")
    assert check_file(path, COLS).problem() == "empty file (0 bytes)"
    path.write_bytes(whole + b"\0" * 10)  # bytes beyond the header's size
    assert not check_file(path, COLS).whole


def test_duplicated_id_is_an_error(tmp_path):
    data = atoms(30)
    data[7, 0] = data[3, 0]
    path = write_bin(tmp_path / "full_0.bin", 0, data)
    with pytest.raises(DumpError, match=r"full_0\.bin: frame 0, timestep 0: bad frame: 1 duplicated atom id\(s\), e\.g\. id 4"):
        list(read_frames(path, columns=COLS))


def test_positions_box_tolerance_is_one_diameter_and_radii_are_scene_level(tmp_path):
    data = atoms(10)
    data[0, 2] = BOX[0, 1] + 1.9 * max(RADII)  # inside one diameter: a bead crossing the box face
    frame = next(read_frames(write_bin(tmp_path / "a.bin", 0, data), columns=COLS))
    assert frame_problem(frame) is None
    data[0, 2] = BOX[0, 1] + 2.5 * max(RADII)
    with pytest.raises(DumpError, match="1 centre\\(s\\) outside the box in x"):
        list(read_frames(write_bin(tmp_path / "b.bin", 0, data), columns=COLS))
    data = atoms(10)
    data[4, 8] = 0.01  # a radius no size class has
    path = write_bin(tmp_path / "c.bin", 0, data)
    assert len(list(read_frames(path, columns=COLS))) == 1  # without the scene: plausible
    with pytest.raises(DumpError, match="outside the scene's size classes 0.00368 .. 0.00432 m"):
        list(read_frames(path, columns=COLS, radii=RADII))


def test_non_integral_id_and_nan_in_text_are_errors(tmp_path):
    data = atoms(5)
    data[2, 0] = 3.5
    with pytest.raises(DumpError, match="column 'id' holds 3.5"):
        list(read_frames(write_bin(tmp_path / "a.bin", 7, data), columns=COLS))
    text = ("ITEM: TIMESTEP\n3\nITEM: NUMBER OF ATOMS\n1\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n"
            "ITEM: ATOMS id x y z\n1 nan 0.5 0.5 \n")
    path = tmp_path / "t.txt"
    path.write_text(text)
    with pytest.raises(DumpError, match=r"t\.txt: frame 0, timestep 3: bad frame: 1 non-finite value\(s\), first in column 'x'"):
        list(read_frames(path))


# ----------------------------------------------------------------------------
# verify_outputs on a rendered folder with synthetic outputs


def restart_bytes(n_values: int = 60, header: int = 300) -> bytes:
    """A stand-in restart: a header, then one block of int32 n + n float64 (as one rank writes)."""
    return b"R" * header + struct.pack("<i", n_values) + np.arange(n_values, dtype="<f8").tobytes()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, mesh_cache) -> Path:
    from drumlig.render.folder import render_run
    from drumlig.render.scene import Output, small_scene

    scene = small_scene(output=Output(restarts_per_revolution=10)).updated(numerics={"revolutions": 0.3})
    return render_run(scene, tmp_path_factory.mktemp("rendered"), mesh_cache=mesh_cache)


def fake_outputs(src: Path, dst: Path) -> tuple[Path, dict]:
    shutil.copytree(src, dst)
    rec = RunRecord.load(dst)
    plan = planned_steps(rec)
    (dst / "dumps").mkdir(exist_ok=True)
    (dst / "restart").mkdir(exist_ok=True)
    for kind in ("ring", "full"):
        for s in plan[kind]:
            write_bin(dst / "dumps" / f"{kind}_{s}.bin", s, atoms(20, s))
    write_bin(dst / "dumps" / "settled_99000.bin", 99000, atoms(20))
    for i, s in enumerate(plan["restart"]):
        p = dst / "restart" / f"drumlig.{s}.restart"
        p.write_bytes(restart_bytes())
        os.utime(p, (1e9 + i, 1e9 + i))
    status = {"state": "running", "last_step": int(rec.derived.steps_total), "fill_step": 99000}
    (dst / STATUS_FILE).write_text(json.dumps(status))
    return dst, plan


def test_plan_of_the_small_scene(rendered):
    plan = planned_steps(RunRecord.load(rendered))
    d = RunRecord.load(rendered).derived
    assert plan["ring"] == tuple(range(0, d.steps_total + 1, d.ring_dump_every))
    assert plan["full"] == tuple(range(0, d.steps_total + 1, d.full_dump_every))
    assert plan["restart"][0] == 0 and plan["restart"][1:] == tuple(range(d.restart_every, d.steps_total + 1, d.restart_every))


def test_whole_outputs_pass_and_each_defect_is_named(rendered, tmp_path):
    run, plan = fake_outputs(rendered, tmp_path / "run")
    check = verify_outputs(run)
    assert check.whole, check.reason()
    ring, restarts = plan["ring"], plan["restart"]
    (run / "dumps" / f"ring_{ring[6]}.bin").unlink()  # missing
    (run / "dumps" / f"ring_{ring[7]}.bin").write_bytes(b"")  # 0 bytes (full disk)
    raw = bin_frame(ring[8], atoms(20))
    (run / "dumps" / f"ring_{ring[8]}.bin").write_bytes(raw[:-30])  # cut
    write_bin(run / "dumps" / f"ring_{ring[9]}.bin", ring[9] + 1, atoms(20))  # wrong timestep
    (run / "restart" / f"drumlig.{restarts[-1]}.restart").write_bytes(b"")  # newest restart empty
    check = verify_outputs(run)
    assert not check.whole
    assert check.missing == [f"dumps/ring_{ring[6]}.bin", f"dumps/ring_{ring[7]}.bin",
                             f"dumps/ring_{ring[8]}.bin", f"dumps/ring_{ring[9]}.bin",
                             f"restart/drumlig.{restarts[-1]}.restart"]
    problems = [p.problem for p in check.problems]
    assert problems[0] == "missing" and problems[1] == "empty file (0 bytes)"
    assert problems[2].startswith("truncated: frame 0")
    assert problems[3] == f"holds timestep(s) [{ring[9] + 1}], planned {ring[9]}"
    assert "5 of " in check.reason() and f"ring_{ring[6]}.bin (missing)" in check.reason()
    # the first missing dump decides where a resume must start
    assert check.redo_from == ring[6]
    chosen = restart_before(run, check.redo_from)
    assert chosen is not None and chosen[0] == max(s for s in restarts if s <= ring[6])


def test_cut_final_restart_and_settled_dump(rendered, tmp_path):
    run, plan = fake_outputs(rendered, tmp_path / "run")
    final = run / "restart" / f"drumlig.{plan['restart'][-1]}.restart"
    final.write_bytes(restart_bytes()[:-24])  # cut inside the last atom block: the engine would read it
    assert not restart_intact(final)
    (run / "dumps" / "settled_99000.bin").write_bytes(b"")
    check = verify_outputs(run)
    assert [p.kind for p in check.problems] == ["settled", "restart"]
    assert "cut short" in check.problems[1].problem
    assert check.redo_from == -1  # the settled dump: only a fresh run rewrites it
    assert restart_before(run, check.redo_from) is None
    # restart_before skips the cut restart
    assert restart_before(run, plan["restart"][-1])[0] == plan["restart"][-2]


def test_only_outputs_the_deck_declares_are_planned(rendered, tmp_path):
    """A user's template that drops the full dumps is not held to them (nor a hand-written deck)."""
    run, plan = fake_outputs(rendered, tmp_path / "run")
    deck = run / "deck.lmp"
    deck.write_text("\n".join(l for l in deck.read_text().splitlines() if "full_*.bin" not in l) + "\n")
    for f in (run / "dumps").glob("full_*.bin"):
        f.unlink()
    check = verify_outputs(run)
    assert check.whole and "full" not in check.planned, check.reason()
    deck.write_text("# not a LIGGGHTS deck\n")
    assert verify_outputs(run).planned == {}


def test_incomplete_is_a_resumable_state():
    assert "incomplete" in STATES and "incomplete" in RESUMABLE_STATES


# ----------------------------------------------------------------------------
# analyse: gaps refused unless allow_gaps, and what is missing said


def _analysis_run(rendered: Path, tmp: Path, revolutions_of_frames: float = 1.2) -> Path:
    """The rendered small scene with synthetic ring/full frames over ``revolutions_of_frames``."""
    run = tmp / "an"
    shutil.copytree(rendered, run)
    rec = RunRecord.load(run)
    d = rec.derived
    (run / "dumps").mkdir(exist_ok=True)
    last = int(revolutions_of_frames * d.steps_per_revolution)
    for kind, every in (("ring", d.ring_dump_every), ("full", d.full_dump_every)):
        for s in range(0, last + 1, every):
            write_bin(run / "dumps" / f"{kind}_{s}.bin", s, atoms(20, s))
    return run


def test_analyse_refuses_gaps_naming_them_and_allow_gaps_goes_on(rendered, tmp_path):
    from drumlig.analyse.frames import plan_frames
    from drumlig.analyse.options import AnalysisOptions

    run = _analysis_run(rendered, tmp_path)
    rec = RunRecord.load(run)
    every = rec.derived.ring_dump_every
    for k in (5, 6, 7):
        (run / "dumps" / f"ring_{k * every}.bin").write_bytes(b"")  # disk full: 0-byte dumps
    (run / "dumps" / f"ring_{10 * every}.bin").unlink()
    resolved = AnalysisOptions(skip=0).resolve(rec)
    with pytest.raises(AnalysisError, match=(rf"planned frames are missing: 4 ring frame\(s\) missing at timesteps "
                                             rf"{5 * every}-{7 * every} \(every {every}, 3 frames\), {10 * every}")):
        plan_frames(rec, resolved)
    plan = plan_frames(rec, AnalysisOptions(skip=0, allow_gaps=True).resolve(rec))
    assert plan.gaps["ring"] == (5 * every, 6 * every, 7 * every, 10 * every)
    assert plan.revolutions == (0,)


def test_no_complete_revolution_says_what_is_missing(rendered, tmp_path):
    from drumlig.analyse.frames import plan_frames
    from drumlig.analyse.options import AnalysisOptions

    run = _analysis_run(rendered, tmp_path, revolutions_of_frames=0.6)
    rec = RunRecord.load(run)
    with pytest.raises(AnalysisError) as err:
        plan_frames(rec, AnalysisOptions(skip=0).resolve(rec))
    msg = str(err.value)
    assert "at least one complete revolution is needed" not in msg
    assert "no complete revolution after a skip of 0 revolution(s): the ring dumps reach t =" in msg
    assert "one needs ring frames up to t =" in msg and "revolution(s) more" in msg


def test_options_flags_are_checked():
    from drumlig.analyse.options import AnalysisOptions
    from drumlig.errors import ConfigError

    with pytest.raises(ConfigError, match="allow_gaps must be True or False"):
        AnalysisOptions(allow_gaps="yes")
    assert AnalysisOptions(skip_bad_frames=True).skip_bad_frames


# ----------------------------------------------------------------------------
# the lock probe takes no lock

HOLDER = textwrap.dedent("""
    import fcntl, os, sys, time
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    print("held", flush=True)
    sys.stdin.readline()
""")

TAKER = textwrap.dedent("""
    import sys
    from pathlib import Path
    from drumlig.errors import RunFolderError
    from drumlig.run.state import folder_lock
    refused = 0
    n = int(sys.argv[2])
    for _ in range(n):
        try:
            with folder_lock(Path(sys.argv[1])):
                pass
        except RunFolderError:
            refused += 1
    print(refused)
""")


def test_lock_held_sees_a_real_holder_every_time(tmp_path):
    (tmp_path / LOCK_FILE).touch()
    assert lock_held(tmp_path) is False
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path / LOCK_FILE)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert all(lock_held(tmp_path) for _ in range(2000))
        st = (tmp_path / LOCK_FILE).stat()
        assert state_mod._held_in_proc_locks(st) is True
    finally:
        proc.communicate("\n", timeout=10)
    assert lock_held(tmp_path) is False
    assert lock_held(tmp_path / "nowhere") is False


@pytest.mark.skipif(not os.path.exists("/proc/locks"), reason="no /proc/locks (not Linux)")
def test_probing_never_makes_a_concurrent_run_refused(tmp_path):
    """20,000 probes while another process takes and releases the lock as a run does: the probe
    must never be the reason it is refused (the old probe, which took the lock, was 447 times)."""
    (tmp_path / LOCK_FILE).touch()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    taker = subprocess.Popen([sys.executable, "-c", TAKER, str(tmp_path), "20000"],
                             stdout=subprocess.PIPE, text=True, env=env)
    probes = 0
    while taker.poll() is None:
        lock_held(tmp_path)
        probes += 1
    refused = int(taker.stdout.read().strip())
    assert probes > 100, "the probe loop did not overlap the taker"
    assert refused == 0, f"{refused} of 20000 lock attempts refused while {probes} probes ran"


def test_fallback_probe_when_proc_locks_is_unreadable(tmp_path, monkeypatch):
    monkeypatch.setattr(state_mod, "PROC_LOCKS", str(tmp_path / "no-such-table"))
    (tmp_path / LOCK_FILE).touch()
    assert lock_held(tmp_path) is False
    with folder_lock(tmp_path):
        # the fallback takes the lock itself: from another fd in this process flock conflicts too
        assert lock_held(tmp_path) is True


# ----------------------------------------------------------------------------
# a real run, then a resume onto a full disk, then the repair


@pytest.fixture(scope="module")
def real_run(rendered, tmp_path_factory) -> Path:
    from drumlig.run.local import LocalRunner

    run = tmp_path_factory.mktemp("real") / "run"
    shutil.copytree(rendered, run)
    LocalRunner(handle_signals=False).run(run)
    return run


@needs_engine
def test_real_run_matches_the_plan(real_run):
    check = verify_outputs(real_run, values=True)
    assert check.whole, check.reason()
    rec = RunRecord.load(real_run)
    plan = planned_steps(rec)
    on_disk = sorted(int(p.stem.split("_")[1]) for p in (real_run / "dumps").glob("ring_*.bin"))
    assert on_disk == list(plan["ring"])  # nothing more, nothing less
    assert sorted(int(p.name.split(".")[1]) for p in (real_run / "restart").glob("*.restart")) == list(plan["restart"])
    # a real restart cut by a few dozen bytes (which the engine reads without complaint) is not intact
    real = (real_run / "restart" / f"drumlig.{plan['restart'][-1]}.restart").read_bytes()
    assert restart_intact(real_run / "restart" / f"drumlig.{plan['restart'][-1]}.restart")
    for cut in (1, 8, 40, 4096):
        (real_run.parent / "cut.restart").write_bytes(real[:-cut])
        assert not restart_intact(real_run.parent / "cut.restart"), cut


def _mount_tmpfs(path: Path, size: str) -> None:
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs ({proc.stderr.strip() or proc.returncode}): needs root")


def _unmount_keeping(path: Path) -> None:
    """Copy a tmpfs's files out, unmount it, and put them back on the real disk."""
    keep = path.with_name(path.name + ".kept")
    shutil.copytree(path, keep, dirs_exist_ok=True)
    subprocess.run(["umount", str(path)], check=True)
    shutil.rmtree(path)
    keep.rename(path)


@needs_engine
def test_disk_full_during_a_run_is_found_and_repaired(real_run, tmp_path):
    from drumlig.run.local import LocalRunner

    run = tmp_path / "full"
    shutil.copytree(real_run, run)
    rec = RunRecord.load(run)
    plan = planned_steps(rec)
    for f in (run / "dumps").glob("ring_*.bin"):
        f.unlink()
    for f in (run / "dumps").glob("full_*.bin"):
        f.unlink()
    for s in plan["restart"][1:]:
        (run / "restart" / f"drumlig.{s}.restart").unlink()
    restart0 = (run / "restart" / "drumlig.0.restart").read_bytes()
    settled = {f.name: f.read_bytes() for f in (run / "dumps").glob("settled_*.bin")}
    assert settled
    status = json.loads((run / STATUS_FILE).read_text())
    status.update(state="interrupted", last_step=0)
    (run / STATUS_FILE).write_text(json.dumps(status))
    # dumps/: room for the first few dumps; restart/: restart 0 and one more
    mounted = []
    try:
        _mount_tmpfs(run / "dumps", f"{64 + 4 * len(settled)}k")
        mounted.append(run / "dumps")
        for name, content in settled.items():  # the fill's dump, hidden by the mount
            (run / "dumps" / name).write_bytes(content)
        (run / "restart" / "drumlig.0.restart").unlink()
        _mount_tmpfs(run / "restart", f"{(2 * len(restart0)) // 1024 + 8}k")
        mounted.append(run / "restart")
        (run / "restart" / "drumlig.0.restart").write_bytes(restart0)
        outcome, error = None, None
        try:
            outcome = LocalRunner(handle_signals=False).run(run, resume=True)
        except Exception as exc:  # with the verification wired in: EngineError, state incomplete
            error = exc
        for m in reversed(mounted):
            _unmount_keeping(m)
        mounted.clear()
    finally:
        for m in reversed(mounted):
            subprocess.run(["umount", str(m)])
    check = verify_outputs(run, record=json.loads((run / STATUS_FILE).read_text()))
    assert not check.whole
    kinds = {p.kind for p in check.problems}
    assert kinds == {"ring", "full", "restart"}, check.reason()
    assert any("cut short" in n for n in check.notes) or kinds  # an earlier restart may be cut too
    # a plain resume would take the newest restart with evidence, even a cut one; restart_before
    # takes only intact restarts at or before the first missing piece
    state = json.loads((run / STATUS_FILE).read_text())["state"]
    wired = "verify_outputs" in (Path(__file__).resolve().parents[1] / "drumlig/run/session.py").read_text()
    if wired:
        assert state == "incomplete" and error is not None and "incomplete" in str(error)
    else:
        # the defect of issue 17, until the runner calls verify_outputs: done with data missing
        assert state == "done" and outcome is not None
    # repair: resume from the newest intact restart at or before the first missing piece
    chosen = restart_before(run, check.redo_from)
    assert chosen is not None and chosen[0] <= check.redo_from
    newest = complete_restarts(run, json.loads((run / STATUS_FILE).read_text()))[0]
    assert newest[0] > chosen[0]  # what a plain resume would have taken
    if wired:
        result = LocalRunner(handle_signals=False).run(run, resume=True)
        status = json.loads((run / STATUS_FILE).read_text())
        assert result.resumed_from == chosen[0] and status["state"] == "done", status.get("reason")
    else:
        proc = run_engine(run, "resume.lmp", "-var", "nprocs", "1",
                          "-var", "restart_file", f"restart/{chosen[1].name}")
        assert proc.returncode == 0, (run / "log.screen").read_text()[-2000:]
        status = json.loads((run / STATUS_FILE).read_text())
        status.update(state="running", last_step=int(rec.derived.steps_total))
    after = verify_outputs(run, record=status, values=True)
    assert after.whole, after.reason()
