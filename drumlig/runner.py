"""Run LIGGGHTS on a run folder, watch it, and keep its state in files.

A run folder (``runs/<name>/``, written by :mod:`drumlig.workspace`) holds ``scene.toml``,
``deck.lmp`` (fresh start) and ``resume.lmp`` (continuation from a restart file, given as
``-var restart_file restart/drumlig.<step>.restart``).  This module

* finds the engine (:func:`find_engine`) and builds its command line (:func:`engine_command`),
* decides what a run request means for the folder's current state (:func:`plan_run`):
  skip a finished run, start fresh, or resume from the newest *complete* restart file,
* runs the engine locally (:class:`LocalRunner`), parsing the thermo output as it streams
  (:class:`ThermoParser`), reporting :class:`Progress` to a callback, stopping the engine early
  when atoms are lost or the kinetic energy blows up (:class:`Guards`),
* records everything in ``status.json`` (written atomically) and ``log.screen`` (the engine's
  full screen output, appended per session), and derives a folder's state from those files
  alone (:func:`run_state`), so a killed runner leaves a folder that ``resume`` finishes.

Nothing here prints or exits; the CLI owns the terminal.  A batch-system submitter can reuse
:func:`plan_run`, :func:`engine_command`, :func:`write_status` and :func:`run_state`, and run
:class:`LocalRunner` (with ``mpirun="srun"``) inside its allocation.

Measured engine behaviour this module relies on (LIGGGHTS-PUBLIC 3.8.0, Debian):

* The screen output is block-buffered (4 KiB) when stdout is a pipe, so a serial engine is run
  under ``stdbuf -oL``; under ``mpirun`` Open MPI already forwards lines as they come.
* After ``read_restart`` the thermo ``Time`` column restarts at 0: simulated time is computed as
  ``step * dt`` instead.
* A restart file cut short by a few dozen bytes is read *without* an error, so a restart counts
  as complete only if the engine is known to have gone past its step (see
  :func:`complete_restarts`); one that fails to read makes the runner fall back to the previous.
* ``fix move/mesh`` and ``fix mesh/surface`` store the mesh state in the restart file: a resumed
  rotating drum continues at the same angle (checked node by node against an unbroken run).
* LIGGGHTS catches SIGTERM/SIGINT ("Writing restart on next occasion and quitting"): it writes
  ``restart_forced_liggghts_<step>.data`` (a normal restart file) in the working directory at
  the next step and exits 0; a second signal makes it quit without one.  The runner stops an
  engine with exactly one SIGTERM (then SIGKILL after ``term_timeout``) and adopts the forced
  restart as ``restart/drumlig.<step>.restart`` when it was written during rotation, so an
  interrupted run resumes from the step it stopped at.  Guard stops use SIGKILL instead (no
  restart of a blown-up state).  The engine runs with SIGPIPE ignored and PR_SET_PDEATHSIG, so
  a runner killed by SIGKILL still leaves a forced restart (proved by the engine's own log).
* Under ``mpirun`` the ranks sit in process groups of their own (mpirun forwards SIGTERM; a
  SIGKILL escalation signals them directly).
"""

from __future__ import annotations

import abc
import contextlib
import ctypes
import dataclasses
import datetime as _dt
import errno
import fcntl
import functools
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from drumlig.errors import ConfigError, DrumligError, EngineError, RunFolderError
from drumlig.files import write_json_atomic

__all__ = [
    "ENGINE_ENV",
    "INSTALL_HINT",
    "Guards",
    "LocalRunner",
    "Progress",
    "RunInfo",
    "RunInterrupted",
    "RunPlan",
    "RunResult",
    "RunState",
    "Runner",
    "ThermoParser",
    "ThermoRow",
    "adopt_forced_restarts",
    "complete_restarts",
    "engine_command",
    "engine_version",
    "find_engine",
    "list_restarts",
    "load_run_info",
    "mpi_prefix",
    "parse_thermo",
    "plan_run",
    "read_scene_tables",
    "read_status",
    "rotation_thermo",
    "session_thermo",
    "run_state",
    "write_status",
]

ENGINE_NAMES = ("lmp_liggghts", "liggghts")
ENGINE_ENV = "DRUMLIG_LIGGGHTS"
INSTALL_HINT = (
    "LIGGGHTS not found (looked for lmp_liggghts, liggghts on PATH and $DRUMLIG_LIGGGHTS): "
    "install it with `apt-get install liggghts` or set DRUMLIG_LIGGGHTS to the engine binary"
)

STATUS_FILE = "status.json"
SCREEN_LOG = "log.screen"
LOCK_FILE = ".drumlig.lock"
RESTART_DIR = "restart"
DUMP_DIR = "dumps"
FRESH_DECK = "deck.lmp"
RESUME_DECK = "resume.lmp"
RESTART_RE = re.compile(r"^drumlig\.(\d+)\.restart$")

STATES = ("pending", "running", "done", "failed", "interrupted", "killed")
RESUMABLE_STATES = ("interrupted", "killed", "failed")

_G = 9.81  # m/s^2, for the free-fall energy bound while filling (SCIENCE.md's g)


# --------------------------------------------------------------------------------------------
# engine discovery and command lines
# --------------------------------------------------------------------------------------------


def find_engine() -> str:
    """Path of the LIGGGHTS binary: ``lmp_liggghts``, else ``liggghts`` on PATH, else
    ``$DRUMLIG_LIGGGHTS``.  Raises :class:`EngineError` with an install hint if none exists."""
    for name in ENGINE_NAMES:
        found = shutil.which(name)
        if found:
            return found
    env = os.environ.get(ENGINE_ENV, "").strip()
    if env:
        found = shutil.which(env)
        if found:
            return found
        raise EngineError(f"${ENGINE_ENV}={env!r} is not an executable file; " + INSTALL_HINT)
    raise EngineError(INSTALL_HINT)


@functools.lru_cache(maxsize=8)
def _engine_version_cached(engine: str, mtime: float) -> str:
    with tempfile.TemporaryDirectory(prefix="drumlig-ver-") as tmp:
        try:
            out = subprocess.run(
                [engine, "-log", "none", "-h"],  # -log none: `-h` alone writes log.liggghts
                cwd=tmp, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, timeout=60, check=False,
            ).stdout
        except (OSError, subprocess.SubprocessError):
            return "unknown"
    for line in out.decode("utf-8", "replace").splitlines():
        if line.strip():
            return line.strip()
    return "unknown"


def engine_version(engine: str | None = None) -> str:
    """First line of ``<engine> -h`` (e.g. ``LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, ...)``),
    cached per binary and modification time; ``"unknown"`` if the engine does not answer.
    Without ``engine``, :func:`find_engine` (which raises :class:`EngineError` if none)."""
    if engine is None:
        engine = find_engine()
    try:
        mtime = os.stat(engine).st_mtime
    except OSError:
        mtime = 0.0
    return _engine_version_cached(engine, mtime)


def _is_root() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0


def mpi_prefix(np: int, mpirun: str = "mpirun") -> list[str]:
    """Launcher words for ``np`` ranks: ``[]`` for one rank, ``mpirun -np N`` (with
    ``--allow-run-as-root`` when running as root, ``--oversubscribe`` when N exceeds the
    cores), or ``srun -n N`` when ``mpirun`` names srun."""
    if np < 1:
        raise ConfigError(f"np must be >= 1, got {np}")
    if np == 1:
        return []
    launcher = shutil.which(mpirun) or mpirun
    if Path(mpirun).name == "srun":
        return [launcher, "-n", str(np)]
    words = [launcher]
    if _is_root():
        words.append("--allow-run-as-root")
    if np > (os.cpu_count() or 1):
        words.append("--oversubscribe")
    return words + ["-np", str(np)]


def _deck_uses_nprocs(deck: Path) -> bool:
    try:
        text = deck.read_text(errors="replace")
    except OSError:
        return False
    return bool(re.search(r"\$\{nprocs\}|\$nprocs\b|v_nprocs\b", text))


def engine_command(
    engine: str,
    run_dir: Path | str,
    deck: str,
    *,
    np: int = 1,
    restart: str | None = None,
    log: str = "log.liggghts",
    mpirun: str = "mpirun",
    line_buffer: bool = True,
) -> list[str]:
    """The command that runs ``deck`` (relative to ``run_dir``, which is the working directory).

    ``-var nprocs N`` is passed when the deck uses ``${nprocs}`` (its ``processors 1 1 ${nprocs}``
    grid), ``-var restart_file <restart>`` for a continuation.  A serial engine is wrapped in
    ``stdbuf -oL`` so its screen output streams line by line."""
    run_dir = Path(run_dir)
    words = mpi_prefix(np, mpirun)
    if np == 1 and line_buffer and shutil.which("stdbuf"):
        words += ["stdbuf", "-oL", "-eL"]
    words += [engine, "-in", deck]
    if _deck_uses_nprocs(run_dir / deck):
        words += ["-var", "nprocs", str(np)]
    if restart is not None:
        words += ["-var", "restart_file", restart]
    words += ["-log", log]
    return words


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    if _is_root():
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    return env


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """preexec_fn: ask Linux to SIGTERM the engine if the runner dies (even by SIGKILL), and
    ignore SIGPIPE, so that the engine, which catches SIGTERM, can still write its forced
    restart and exit although the runner's end of its output pipe is gone."""
    try:
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    except Exception:
        pass
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except Exception:
        pass


# --------------------------------------------------------------------------------------------
# run folder facts
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunInfo:
    """What the runner needs from ``scene.toml`` (``[derived]`` and ``[output]``)."""

    run_dir: Path
    steps_total: int
    rotation_start_step: int
    steps_per_revolution: int
    dt: float
    period: float | None = None
    n_particles: int | None = None
    rigid_rotation_ke: float | None = None
    thermo_every: int | None = None
    restart_every: int | None = None
    drum_radius: float | None = None
    bed_mass: float | None = None
    derived: dict[str, Any] = dataclasses.field(default_factory=dict, repr=False)
    output: dict[str, Any] = dataclasses.field(default_factory=dict, repr=False)

    def revolutions(self, step: int) -> float:
        """Drum revolutions completed at ``step`` (0 before rotation starts)."""
        if step <= self.rotation_start_step or self.steps_per_revolution <= 0:
            return 0.0
        return (step - self.rotation_start_step) / self.steps_per_revolution

    def fill_ke_bound(self) -> float | None:
        """Kinetic energy of the whole bed falling freely from the drum top to its bottom,
        ``M g 2 Rd``.  M is ``bed_mass`` if scene.toml gives it, else the lower bound
        ``2 rigid_rotation_ke / (omega Rd)^2`` (every grain at most Rd from the axis), which
        makes the bound stricter by at most Rd^2 / <rho^2> (about 2-4 for real fills).
        ``None`` if the scene lacks the numbers."""
        if not self.drum_radius:
            return None
        mass = self.bed_mass
        if mass is None and self.rigid_rotation_ke and self.period:
            omega = 2.0 * math.pi / self.period
            mass = 2.0 * self.rigid_rotation_ke / (omega * self.drum_radius) ** 2
        if not mass:
            return None
        return mass * _G * 2.0 * self.drum_radius


SceneTables = dict[str, dict[str, Any]]
_TABLES = ("run", "inputs", "derived", "output", "meshes")


def _read_scene(run_dir: Path) -> SceneTables:
    """The tables of a run folder's ``scene.toml`` (``run``, ``inputs``, ``derived``,
    ``output``, ``meshes``)."""
    from drumlig.workspace import RunRecord

    run = RunRecord.load(run_dir)
    return {t: dict(getattr(run, t) or {}) for t in _TABLES}


# indirection so tests (and odd folders) can swap the reader
_scene_reader: Callable[[Path], SceneTables] = _read_scene


def read_scene_tables(run_dir: Path | str) -> SceneTables:
    """The tables of ``run_dir/scene.toml`` as dicts (shared with :mod:`drumlig.stability`)."""
    return _scene_reader(Path(run_dir))


def drum_radius_of(derived: dict[str, Any], inputs: dict[str, Any]) -> float | None:
    """Drum radius from ``[derived] drum_radius``, else ``[inputs.geometry] drum_radius``."""
    value = derived.get("drum_radius")
    if value is None:
        value = (inputs.get("geometry") or {}).get("drum_radius")
    return None if value is None else float(value)


def _bed_mass(derived: dict[str, Any]) -> float | None:
    """``bed_mass`` if given, else n_particles x the mean of ``class_masses`` (equally likely
    size classes, as drumlig's decks use)."""
    if derived.get("bed_mass") is not None:
        return float(derived["bed_mass"])
    masses, n = derived.get("class_masses"), derived.get("n_particles")
    if masses and n:
        return float(n) * sum(float(m) for m in masses) / len(masses)
    return None


def load_run_info(run_dir: Path | str) -> RunInfo:
    """Read the run-relevant derived values of ``run_dir/scene.toml``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    tables = _scene_reader(run_dir)
    derived, output, inputs = tables["derived"], tables["output"], tables["inputs"]
    missing = [k for k in ("steps_total", "dt") if k not in derived]
    if missing:
        raise RunFolderError(f"{run_dir}/scene.toml: [derived] lacks {', '.join(missing)}")

    def opt(key: str, kind: type) -> Any:
        value = derived.get(key)
        return None if value is None else kind(value)

    steps_total = int(derived["steps_total"])
    return RunInfo(
        run_dir=run_dir,
        steps_total=steps_total,
        rotation_start_step=int(derived.get("rotation_start_step", 0)),
        steps_per_revolution=int(derived.get("steps_per_revolution", 0)),
        dt=float(derived["dt"]),
        period=opt("period", float),
        n_particles=opt("n_particles", int),
        rigid_rotation_ke=opt("rigid_rotation_ke", float),
        thermo_every=opt("thermo_every", int),
        restart_every=opt("restart_every", int),
        drum_radius=drum_radius_of(derived, inputs),
        bed_mass=_bed_mass(derived),
        derived=derived,
        output=output,
    )


def list_restarts(run_dir: Path | str) -> list[tuple[int, Path]]:
    """``(step, path)`` of every ``restart/drumlig.<step>.restart``, oldest first."""
    folder = Path(run_dir) / RESTART_DIR
    found = []
    if folder.is_dir():
        for entry in folder.iterdir():
            m = RESTART_RE.match(entry.name)
            if m and entry.is_file():
                found.append((int(m.group(1)), entry))
    return sorted(found)


SESSION_MARK = "# ---- drumlig session "


def _last_thermo_step_in_log(run_dir: Path, info: RunInfo | None = None) -> int | None:
    """Largest *rotation* step of the latest session in ``log.screen`` (written by the runner
    line by line, so it survives a SIGKILL of the runner).  Lines before the last session
    marker belong to earlier sessions; filling rows (before the rotation phase, see
    :class:`PhaseTracker`) do not count."""
    path = run_dir / SCREEN_LOG
    try:
        data = path.read_bytes()
    except OSError:
        return None
    at = data.rfind(SESSION_MARK.encode())
    resumed = False
    if at >= 0:
        end = data.find(b"\n", at)
        resumed = b"restart_file" in data[at: end if end >= 0 else len(data)]
        data = data[at:]
    lines = data.decode("utf-8", "replace").splitlines()
    if info is None:
        with contextlib.suppress(Exception):
            info = load_run_info(run_dir)
    start = info.rotation_start_step if info is not None else 0
    tracker = PhaseTracker(start, resumed=resumed)
    parser = ThermoParser()
    best = None
    for line in lines:
        tracker.feed_line(line)
        row = parser.feed(line)
        if row is not None and tracker.update(row.step):
            best = row.step if best is None else max(best, row.step)
    return best


def complete_restarts(run_dir: Path | str, record: dict[str, Any] | None = None) -> list[tuple[int, Path]]:
    """Restart files known to be complete, **newest first**.

    LIGGGHTS writes a restart file in place (no temporary name), and a file cut short near
    its end is read without complaint (measured), so size or readability cannot tell a
    complete file.  A restart at step S counts as complete when the engine is known to have
    gone past it:

    * a restart of a later step was written after it (later mtime: the engine closes one
      restart before it opens the next), or
    * the latest session printed a thermo row with step >= S (LAMMPS writes dumps, then the
      restart, then thermo within a step): ``status.json``'s ``last_step`` or the rows after
      the last session marker in ``log.screen``, or
    * the record says the run finished.

    Empty files are never complete.  A newest restart without such evidence (the engine died
    while writing it, or right after) is left out: at most one restart interval is redone."""
    run_dir = Path(run_dir)
    if record is None:
        record = read_status(run_dir) or {}
    restarts = []
    for s, p in list_restarts(run_dir):
        try:
            st = p.stat()
        except OSError:
            continue
        if st.st_size > 0:
            restarts.append((s, p, st.st_mtime_ns))
    if not restarts:
        return []
    seen = [record.get("last_step"), _last_thermo_step_in_log(run_dir)]
    if record.get("start_step") is not None and record.get("resumed_from"):
        seen.append(record["start_step"])
    seen_step = max((int(s) for s in seen if s is not None), default=-1)
    finished = record.get("state") == "done"
    ok = []
    for s, p, mtime in restarts:
        later = any(s2 > s and m2 >= mtime for s2, _, m2 in restarts)
        if finished or later or s <= seen_step:
            ok.append((s, p))
    return sorted(ok, reverse=True)


def _quarantine(path: Path) -> Path:
    """Rename an unreadable restart so it is kept but never picked again."""
    target = path.with_name(path.name + ".unreadable")
    with contextlib.suppress(OSError):
        os.replace(path, target)
    return target


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


# --------------------------------------------------------------------------------------------
# status.json
# --------------------------------------------------------------------------------------------


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def read_status(run_dir: Path | str) -> dict[str, Any] | None:
    """The ``status.json`` record, or ``None`` if there is none (a corrupt file counts as
    none: it is only ever replaced atomically, so that means someone else wrote it)."""
    path = Path(run_dir) / STATUS_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return None


def write_status(run_dir: Path | str, record: dict[str, Any]) -> None:
    """Write ``status.json`` atomically."""
    write_json_atomic(Path(run_dir) / STATUS_FILE, record)


def _proc_start_ticks(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (IndexError, ValueError):
        return None


def _pid_alive(pid: int | None, start_ticks: int | None = None) -> bool:
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    except OSError:
        return False
    if start_ticks is not None:
        now = _proc_start_ticks(int(pid))
        if now is not None and now != start_ticks:
            return False  # pid reused by another process
    # a zombie is dead for our purposes
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        if state == "Z":
            return False
    except (OSError, IndexError):
        pass
    return True


def _lock_held(run_dir: Path) -> bool:
    path = run_dir / LOCK_FILE
    if not path.exists():
        return False
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        return exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


@contextlib.contextmanager
def _folder_lock(run_dir: Path) -> Iterator[None]:
    fd = os.open(run_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                rec = read_status(run_dir) or {}
                raise RunFolderError(
                    f"{run_dir}: already being run (pid {rec.get('pid', '?')})"
                ) from None
            raise
        yield
    finally:
        os.close(fd)  # releases the lock


@dataclasses.dataclass(frozen=True)
class RunState:
    """A run folder's state, derived from its files by :func:`run_state`.

    ``state`` is one of pending, running, done, failed, interrupted (stopped by a signal to
    the runner), killed (runner or engine died without recording an end).  ``resumable``
    says ``resume`` can continue it from ``restarts[-1]`` or earlier (for failed runs that is
    the user's call: a blow-up usually repeats)."""

    run_dir: Path
    state: str
    resumable: bool
    reason: str | None
    last_step: int | None
    steps_total: int | None
    restarts: tuple[int, ...]
    record: dict[str, Any]

    @property
    def fraction(self) -> float | None:
        if self.last_step is None or not self.steps_total:
            return None
        return min(1.0, self.last_step / self.steps_total)


def run_state(run_dir: Path | str, *, _check_lock: bool = True) -> RunState:
    """Derive a run folder's state from ``status.json``, the lock file, the recorded process
    ids, ``log.screen`` and the restart files.  A ``running`` record whose runner and engine
    are both gone (on this host) becomes ``killed``, which ``resume`` continues."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    rec = read_status(run_dir) or {}
    restarts = tuple(s for s, p in list_restarts(run_dir) if _size(p) > 0)
    state = rec.get("state") or "pending"
    reason = rec.get("reason")
    steps_total = rec.get("steps_total")
    if steps_total is None:
        with contextlib.suppress(Exception):
            steps_total = load_run_info(run_dir).steps_total

    log_step = _last_thermo_step_in_log(run_dir) if state != "pending" else None
    steps = [s for s in (rec.get("last_step"), log_step) if s is not None]
    last_step = max(steps) if steps else None

    if state == "running":
        same_host = rec.get("host") in (None, socket.gethostname())
        if not same_host:
            reason = f"running on host {rec.get('host')} (liveness not checked from here)"
        else:
            alive_runner = (_check_lock and _lock_held(run_dir)) or _pid_alive(
                rec.get("pid"), rec.get("pid_start")
            )
            alive_engine = _pid_alive(rec.get("engine_pid"), rec.get("engine_pid_start"))
            if not alive_runner and not alive_engine:
                state = "killed"
                reason = (
                    f"runner (pid {rec.get('pid')}) and engine stopped without recording an end"
                    f" at step {last_step if last_step is not None else '?'}"
                )
            elif not alive_runner:
                reason = f"runner gone, engine (pid {rec.get('engine_pid')}) still running"
    elif state == "pending" and restarts:
        # no record but restart files: a run happened here and its record was lost
        state = "killed"
        reason = "restart files without a status record"

    resumable = state in RESUMABLE_STATES
    return RunState(
        run_dir=run_dir,
        state=state,
        resumable=resumable,
        reason=reason,
        last_step=last_step,
        steps_total=steps_total,
        restarts=restarts,
        record=rec,
    )


# --------------------------------------------------------------------------------------------
# thermo parsing
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ThermoRow:
    """One thermo output row; ``values`` maps header names (``Step``, ``Atoms``, ...) to
    numbers."""

    values: dict[str, float]

    @property
    def step(self) -> int:
        return int(self.values["Step"])

    @property
    def atoms(self) -> int | None:
        v = self.values.get("Atoms")
        return None if v is None else int(v)

    @property
    def ke(self) -> float | None:
        return self.values.get("KinEng")

    @property
    def time(self) -> float | None:
        return self.values.get("Time")


THERMO_COLUMNS = ("Step", "Time", "Atoms", "KinEng")  # thermo_style custom step time atoms ke
ROTATION_MARK = "drumlig: rotation starts"


class PhaseTracker:
    """Tells filling rows from rotation rows.

    A resumed session is rotating from its first row (restarts are written during rotation
    only).  A fresh session starts in the filling phase and switches to rotating when

    * a screen line contains ``drumlig: rotation starts`` (a deck's ``print`` command), or
    * the thermo step goes down (the deck's ``reset_timestep`` before rotation), or
    * ``rotation_start_step > 0`` and the step reaches it (decks that keep counting).
    """

    def __init__(self, rotation_start_step: int, resumed: bool) -> None:
        self.rotation_start_step = rotation_start_step
        self.rotating = resumed
        self.prev_step: int | None = None

    def feed_line(self, line: str) -> None:
        if not self.rotating and ROTATION_MARK in line:
            self.rotating = True
            self.prev_step = None

    def update(self, step: int) -> bool:
        if not self.rotating:
            if self.prev_step is not None and step < self.prev_step:
                self.rotating = True
            elif self.rotation_start_step > 0 and step >= self.rotation_start_step:
                self.rotating = True
        self.prev_step = step
        return self.rotating


_NUM_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^[-+]?(nan|inf|infinity)$", re.I)


class ThermoParser:
    """Turns LIGGGHTS screen lines into :class:`ThermoRow` objects.

    A header is a line whose first word is ``Step``; rows are the following lines with as many
    numeric words as the header has names and an integer first word.  Other lines (INFO,
    WARNING, insertion progress) may appear between rows and are skipped; ``Loop time``
    ends a block until the next header."""

    def __init__(self, default_columns: Sequence[str] | None = None) -> None:
        self.columns: tuple[str, ...] | None = tuple(default_columns) if default_columns else None
        self._default = self.columns
        self.in_block = False

    def feed(self, line: str) -> ThermoRow | None:
        words = line.split()
        if not words:
            return None
        if words[0] == "Step" and len(words) > 1 and all(not _NUM_RE.match(w) for w in words):
            self.columns = tuple(words)
            self.in_block = True
            return None
        if words[0] == "Loop" and line.lstrip().startswith("Loop time"):
            self.in_block = False
            return None
        cols = self.columns
        if cols is None or len(words) != len(cols):
            return None
        if not self.in_block and self._default is None:
            return None
        if not words[0].lstrip("+-").isdigit():
            return None
        if not all(_NUM_RE.match(w) for w in words):
            return None
        return ThermoRow({c: float(w) for c, w in zip(cols, words)})


def parse_thermo(lines: Iterable[str], *, header_optional: bool = False) -> list[ThermoRow]:
    """All thermo rows in ``lines`` (e.g. ``log.screen`` or ``log.liggghts`` text).
    ``header_optional`` accepts rows before any header as ``Step Time Atoms KinEng`` (for a
    file tail that cut the header off)."""
    parser = ThermoParser(THERMO_COLUMNS if header_optional else None)
    rows = []
    for line in lines:
        row = parser.feed(line)
        if row is not None:
            rows.append(row)
    return rows


def session_thermo(run_dir: Path | str, info: RunInfo | None = None) -> list[tuple[bool, list[tuple[bool, ThermoRow]]]]:
    """Thermo rows of every session in ``log.screen``: ``[(resumed, [(rotating, row), ...]),
    ...]`` in file order.  Without ``log.screen`` (a folder run by hand), ``log.liggghts`` and
    ``log.resume-*.liggghts`` are read instead."""
    run_dir = Path(run_dir)
    if info is None:
        info = load_run_info(run_dir)
    texts: list[tuple[bool, str]] = []
    screen = run_dir / SCREEN_LOG
    if screen.is_file():
        chunk: list[str] = []
        resumed = False
        for line in screen.read_text(errors="replace").splitlines():
            if line.startswith(SESSION_MARK):
                if chunk:
                    texts.append((resumed, "\n".join(chunk)))
                chunk, resumed = [], "restart_file" in line
            else:
                chunk.append(line)
        if chunk:
            texts.append((resumed, "\n".join(chunk)))
    else:
        logs = [(False, run_dir / "log.liggghts")] + [
            (True, p) for p in sorted(run_dir.glob("log.resume-*.liggghts"),
                                      key=lambda p: p.stat().st_mtime)
        ]
        texts = [(r, p.read_text(errors="replace")) for r, p in logs if p.is_file()]
    sessions = []
    for resumed, text in texts:
        tracker = PhaseTracker(info.rotation_start_step, resumed=resumed)
        parser = ThermoParser()
        rows = []
        for line in text.splitlines():
            tracker.feed_line(line)
            row = parser.feed(line)
            if row is not None:
                rows.append((tracker.update(row.step), row))
        sessions.append((resumed, rows))
    return sessions


def rotation_thermo(run_dir: Path | str, info: RunInfo | None = None) -> list[ThermoRow]:
    """The rotation-phase thermo rows of a run, one per step, ordered by step; where a resumed
    session repeated steps, the latest session's row wins."""
    by_step: dict[int, ThermoRow] = {}
    for _, rows in session_thermo(run_dir, info):
        for rotating, row in rows:
            if rotating:
                by_step[row.step] = row
    return [by_step[k] for k in sorted(by_step)]


# --------------------------------------------------------------------------------------------
# guards and progress
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Guards:
    """Early-stop criteria checked on every thermo row.

    ke_blowup_factor: after rotation starts, stop when the kinetic energy exceeds this many
        times ``rigid_rotation_ke`` (the bed turning rigidly with the drum).  A stable run at
        dt = t_c/3 stays near 1-3x; the t_c/2 blow-up in LIGGGHTS-NOTES.md reached ~300x.
    fill_ke_factor: while filling (before rotation), stop when the kinetic energy exceeds this
        many times the bed's free fall from the drum top (:meth:`RunInfo.fill_ke_bound`);
        ``None`` skips the filling check.
    check_atoms: after rotation starts, stop when the atom count drops below the count at
        rotation start (the engine's own ``thermo_modify lost error`` catches atoms leaving
        the box; this also catches decks run with ``lost ignore``).  Before rotation the count
        may legitimately change (insertion, fill-height correction) and is not checked.
    min_atoms_fraction: stop at the first rotation row if the bed holds fewer than this
        fraction of scene.toml's ``n_particles`` (measured: with ``processors 1 1 N`` and
        pour-region slabs thinner than a particle, ``insert/pack`` inserts nothing, and the
        empty drum would otherwise "finish"); ``None`` skips it.
    """

    ke_blowup_factor: float = 50.0
    fill_ke_factor: float | None = 5.0
    check_atoms: bool = True
    min_atoms_fraction: float | None = 0.5

    def __post_init__(self) -> None:
        if not self.ke_blowup_factor > 0:
            raise ConfigError(f"ke_blowup_factor must be > 0, got {self.ke_blowup_factor}")
        if self.fill_ke_factor is not None and not self.fill_ke_factor > 0:
            raise ConfigError(f"fill_ke_factor must be > 0 or None, got {self.fill_ke_factor}")


@dataclasses.dataclass(frozen=True)
class Progress:
    """A progress report, sent to the callback after every thermo row.

    While ``phase == "filling"`` ``step`` counts the fill's own steps (the deck resets the
    timestep before rotation), ``fraction`` is 0 and there is no ETA; ``sim_time`` is the
    phase's ``step * dt`` (the thermo Time column restarts at 0 after read_restart)."""

    step: int
    steps_total: int
    sim_time: float          # s, step * dt
    revolutions: float       # drum turns since rotation started
    atoms: int | None
    ke: float | None         # J, translational kinetic energy (thermo KinEng)
    phase: str               # "filling" or "rotating"
    wall_elapsed: float      # s since the engine was launched
    steps_per_second: float | None
    eta_seconds: float | None
    resumed_from: int | None = None  # restart step this session started from

    @property
    def fraction(self) -> float:
        if self.phase != "rotating" or self.steps_total <= 0:
            return 0.0
        return max(0.0, min(1.0, self.step / self.steps_total))


_CAUGHT = "SIGINT/SIGTERM caught"
_FORCED = "Forced restart written"
FORCED_RE = re.compile(r"^restart_forced_liggghts_(\d+)\.data$")
_ERROR_RE = re.compile(r"^\s*(ERROR(?: on proc \d+)?:.*)$")
_MPI_SIGNAL_RE = re.compile(r"exited on signal (\d+)", re.I)


class RunMonitor:
    """Consumes engine screen lines: parses thermo, tracks the phase (:class:`PhaseTracker`),
    applies :class:`Guards`, keeps the first ``ERROR`` line and the last lines, and builds
    :class:`Progress` reports."""

    def __init__(
        self,
        info: RunInfo,
        guards: Guards,
        *,
        resumed_from: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        tail: int = 10,
    ) -> None:
        self.info = info
        self.guards = guards
        self.parser = ThermoParser()
        self.phase = PhaseTracker(info.rotation_start_step, resumed=resumed_from is not None)
        self.resumed_from = resumed_from
        self.clock = clock
        self.t0 = clock()
        self.first_rot: tuple[float, int] | None = None
        self.last_row: ThermoRow | None = None
        self.last_rotation_step: int | None = None
        self.last_fill_step: int | None = None
        self.rows_seen = 0
        self.error_line: str | None = None
        self.mpi_signal: int | None = None
        self.tail: deque[str] = deque(maxlen=tail)
        self.ref_atoms: int | None = None
        self.fill_bound = info.fill_ke_bound()
        self.caught_signal = False  # the engine printed "SIGINT/SIGTERM caught"
        self._forced_pending = False
        self.forced_restarts: list[tuple[int, bool]] = []  # (step, rotating)

    @property
    def rotating(self) -> bool:
        return self.phase.rotating

    def feed(self, line: str) -> tuple[ThermoRow | None, str | None]:
        """Returns ``(row, stop_reason)``; a stop reason means: kill the engine, run failed."""
        line = line.rstrip("\r\n")
        if line.strip():
            self.tail.append(line)
        m = _ERROR_RE.match(line)
        if m and self.error_line is None:
            self.error_line = m.group(1).strip()
        m = _MPI_SIGNAL_RE.search(line)
        if m:
            self.mpi_signal = int(m.group(1))
        self.phase.feed_line(line)
        if _CAUGHT in line:
            self.caught_signal = True
        if _FORCED in line:
            self._forced_pending = True
        row = self.parser.feed(line)
        if row is None:
            return None, None
        self.rows_seen += 1
        self.last_row = row
        rotating = self.phase.update(row.step)
        if self._forced_pending:
            # LIGGGHTS prints the row of the step it wrote the forced restart at right after
            self._forced_pending = False
            self.forced_restarts.append((row.step, rotating))
        if rotating:
            self.last_rotation_step = row.step
            if self.first_rot is None:
                self.first_rot = (self.clock(), row.step)
        else:
            self.last_fill_step = row.step
        return row, self.check(row)

    def check(self, row: ThermoRow) -> str | None:
        info, g = self.info, self.guards
        step, ke, atoms = row.step, row.ke, row.atoms
        rotating = self.phase.rotating
        where = f"step {step}" if rotating else f"filling step {step}"
        if ke is not None and not math.isfinite(ke):
            return f"kinetic energy is {ke} at {where} (numerical blow-up)"
        if rotating and g.check_atoms and atoms is not None:
            if self.ref_atoms is None:
                self.ref_atoms = atoms
                expected = info.n_particles
                if g.min_atoms_fraction is not None and expected and atoms < g.min_atoms_fraction * expected:
                    return (
                        f"only {atoms} particles at rotation start ({where}), fewer than "
                        f"min_atoms_fraction {g.min_atoms_fraction:g} x n_particles {expected}"
                        " (beads escaped the walls during the fill, e.g. a time step too large,"
                        " or insert/pack placed none: it inserts nothing in per-rank slabs"
                        " thinner than a bead)"
                    )
            elif atoms < self.ref_atoms:
                return (
                    f"lost atoms: {self.ref_atoms - atoms} of {self.ref_atoms} particles left the"
                    f" simulation by {where} (atom count {self.ref_atoms} -> {atoms})"
                )
        if ke is not None:
            if rotating and info.rigid_rotation_ke:
                bound = g.ke_blowup_factor * info.rigid_rotation_ke
                if ke > bound:
                    return (
                        f"kinetic energy blow-up: {ke:.4g} J at {where} exceeds"
                        f" ke_blowup_factor {g.ke_blowup_factor:g} x rigid_rotation_ke"
                        f" {info.rigid_rotation_ke:.4g} J (time step too large?)"
                    )
            elif not rotating and g.fill_ke_factor is not None and self.fill_bound:
                bound = g.fill_ke_factor * self.fill_bound
                if ke > bound:
                    return (
                        f"kinetic energy blow-up while filling: {ke:.4g} J at {where} exceeds"
                        f" fill_ke_factor {g.fill_ke_factor:g} x the bed's free fall from the drum"
                        f" top {self.fill_bound:.4g} J (time step too large?)"
                    )
        return None

    def progress(self, row: ThermoRow) -> Progress:
        info = self.info
        now = self.clock()
        rotating = self.phase.rotating
        rate = eta = None
        if rotating and self.first_rot is not None:
            t1, s1 = self.first_rot
            if now > t1 and row.step > s1:
                rate = (row.step - s1) / (now - t1)
                eta = max(0, info.steps_total - row.step) / rate
        rot_step = row.step if rotating else info.rotation_start_step
        return Progress(
            step=row.step,
            steps_total=info.steps_total,
            sim_time=row.step * info.dt,
            revolutions=info.revolutions(rot_step),
            atoms=row.atoms,
            ke=row.ke,
            phase="rotating" if rotating else "filling",
            wall_elapsed=now - self.t0,
            steps_per_second=rate,
            eta_seconds=eta,
            resumed_from=self.resumed_from,
        )

    def failure_text(self, returncode: int) -> str:
        """One-line-ish reason for a non-zero exit: the ERROR line, else the last lines."""
        if self.error_line:
            text = self.error_line
            if "lost atoms" in text.lower():
                text = "lost atoms: engine stopped with " + text
            return text
        lines = "\n".join(self.tail) or "(no output)"
        return f"engine exited with status {returncode} without an ERROR line; last lines:\n{lines}"


# --------------------------------------------------------------------------------------------
# planning
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """What a run request means for a folder: ``action`` is ``skip`` (already done),
    ``fresh`` (deck.lmp from step 0) or ``resume`` (resume.lmp from ``candidates[0]``,
    falling back to the later entries if a restart fails to read)."""

    run_dir: Path
    action: str
    deck: str
    candidates: tuple[tuple[int, Path], ...]
    state: RunState
    note: str = ""


def plan_run(
    run_dir: Path | str, *, resume: bool = False, force: bool = False, _check_lock: bool = True
) -> RunPlan:
    """Decide how to honour a run request (no side effects).

    * ``force``: start over from deck.lmp whatever the state (``resume`` is then ignored).
    * state done: skip.
    * state running: :class:`RunFolderError`.
    * ``resume``: continue from the newest complete restart (:func:`complete_restarts`); with no
      complete restart yet, start fresh (dumps already written are kept and rewritten in place).
    * an unfinished run (interrupted, killed, failed) without ``resume``:
      :class:`RunFolderError` saying to pass resume or force, so nothing is overwritten by
      accident.
    """
    run_dir = Path(run_dir)
    st = run_state(run_dir, _check_lock=_check_lock)
    if not (run_dir / FRESH_DECK).is_file():
        raise RunFolderError(f"{run_dir}: no {FRESH_DECK} (render the run first)")
    if st.state == "running":
        raise RunFolderError(f"{run_dir}: already running ({st.reason or 'pid ' + str(st.record.get('pid'))})")
    if force:
        return RunPlan(run_dir, "fresh", FRESH_DECK, (), st, "forced fresh start")
    if st.state == "done":
        return RunPlan(run_dir, "skip", FRESH_DECK, (), st, "already done")
    if resume:
        cands = tuple(complete_restarts(run_dir, st.record))
        if cands:
            if not (run_dir / RESUME_DECK).is_file():
                raise RunFolderError(f"{run_dir}: no {RESUME_DECK} to continue from a restart")
            return RunPlan(run_dir, "resume", RESUME_DECK, cands, st,
                           f"resuming from step {cands[0][0]}")
        return RunPlan(run_dir, "fresh", FRESH_DECK, (), st, "no complete restart yet: fresh start")
    if st.state in RESUMABLE_STATES or st.restarts:
        raise RunFolderError(
            f"{run_dir}: an earlier run is {st.state} at step {st.last_step} "
            f"({st.reason or 'no reason recorded'}); resume it (--resume) or start over (--force)"
        )
    return RunPlan(run_dir, "fresh", FRESH_DECK, (), st, "fresh start")


def _clear_outputs(run_dir: Path) -> None:
    """Forced fresh start: remove restart files and dumps of the earlier run."""
    for sub in (RESTART_DIR, DUMP_DIR):
        folder = run_dir / sub
        if folder.is_dir():
            for entry in folder.iterdir():
                if entry.is_file():
                    entry.unlink()
    shutil.rmtree(run_dir / RESTART_DIR / "forced", ignore_errors=True)
    for entry in run_dir.iterdir():
        if FORCED_RE.match(entry.name):
            entry.unlink()
    for name in ("stability.json", "stability.md"):
        with contextlib.suppress(FileNotFoundError):
            (run_dir / name).unlink()


def _output_dirs(info: RunInfo) -> set[Path]:
    dirs = {info.run_dir / RESTART_DIR, info.run_dir / DUMP_DIR}
    for key, value in info.output.items():
        if isinstance(value, str) and ("*" in value or "/" in value) and key != "dump_columns":
            parent = (info.run_dir / value).parent
            if info.run_dir in parent.parents or parent == info.run_dir:
                dirs.add(parent)
    return dirs


# --------------------------------------------------------------------------------------------
# runners
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunResult:
    run_dir: Path
    state: str
    last_step: int | None
    wall_time: float
    resumed_from: int | None = None
    skipped: bool = False
    command: tuple[str, ...] = ()
    note: str = ""


class RunInterrupted(KeyboardInterrupt):
    """The runner got SIGINT/SIGTERM (or the engine got one from elsewhere, e.g. scancel),
    the engine stopped, and the run is recorded ``interrupted``.  A KeyboardInterrupt, so
    batch loops stop too; ``resume`` continues the run, from the engine's forced restart
    when it wrote one."""

    def __init__(self, run_dir: Path, signum: int, last_step: int | None) -> None:
        super().__init__(f"{run_dir}: interrupted by {signal.Signals(signum).name} at step {last_step}")
        self.run_dir = run_dir
        self.signum = signum
        self.last_step = last_step


ProgressCallback = Callable[[Progress], None]


class Runner(abc.ABC):
    """Interface shared by the local runner and batch-system submitters."""

    @abc.abstractmethod
    def run(
        self,
        run_dir: Path | str,
        np: int = 1,
        resume: bool = False,
        force: bool = False,
        progress: ProgressCallback | None = None,
    ) -> RunResult:
        """Bring ``run_dir`` to ``done`` (or hand it to something that will)."""

    def state(self, run_dir: Path | str) -> RunState:
        return run_state(run_dir)


class LocalRunner(Runner):
    """Runs the engine as a child of this process and watches it.

    Options: ``engine`` (path; default :func:`find_engine`), ``guards`` (:class:`Guards`),
    ``mpirun`` (launcher for np > 1), ``term_timeout`` (seconds between SIGTERM and SIGKILL
    of the engine's process group), ``status_every`` (seconds between ``status.json``
    refreshes while running), ``max_restart_fallbacks`` (older restarts tried when one fails
    to read)."""

    def __init__(
        self,
        engine: str | None = None,
        *,
        guards: Guards | None = None,
        mpirun: str = "mpirun",
        term_timeout: float = 10.0,
        status_every: float = 2.0,
        max_restart_fallbacks: int = 2,
        handle_signals: bool = True,
    ) -> None:
        self.engine = engine
        self.guards = guards or Guards()
        self.mpirun = mpirun
        self.term_timeout = term_timeout
        self.status_every = status_every
        self.max_restart_fallbacks = max_restart_fallbacks
        self.handle_signals = handle_signals

    # -- public -------------------------------------------------------------------------------

    def run(
        self,
        run_dir: Path | str,
        np: int = 1,
        resume: bool = False,
        force: bool = False,
        progress: ProgressCallback | None = None,
    ) -> RunResult:
        """Run (or resume) ``run_dir`` to completion.

        Returns a :class:`RunResult` (``skipped`` if it was already done).  Raises
        :class:`EngineError` when the engine fails or a guard stops it (status ``failed``),
        or dies by a signal (status ``killed``, resumable); :class:`RunInterrupted` on
        SIGINT/SIGTERM (status ``interrupted``, resumable); :class:`RunFolderError` when the
        folder is incomplete, already running, or holds an unfinished run and neither
        ``resume`` nor ``force`` was given."""
        run_dir = Path(run_dir).resolve()
        info = load_run_info(run_dir)
        with _folder_lock(run_dir):
            if not force and run_state(run_dir, _check_lock=False).state != "running":
                adopt_forced_restarts(run_dir)
            plan = plan_run(run_dir, resume=resume, force=force, _check_lock=False)
            if plan.action == "skip":
                return RunResult(run_dir, "done", plan.state.last_step, 0.0, skipped=True,
                                 note=plan.note)
            engine = self.engine or find_engine()
            if force:
                _clear_outputs(run_dir)
            for d in _output_dirs(info):
                d.mkdir(parents=True, exist_ok=True)
            history = list(plan.state.record.get("history", []))
            if plan.state.record.get("state"):
                # as found: a "running" record of a dead runner is summarised as killed
                history.append(_summary({**plan.state.record, "state": plan.state.state,
                                         "reason": plan.state.reason or plan.state.record.get("reason"),
                                         "last_step": plan.state.last_step}))
            version = engine_version(engine)
            attempts: list[tuple[int, Path] | None] = (
                list(plan.candidates[: 1 + self.max_restart_fallbacks])
                if plan.action == "resume" else [None]
            )
            last_exc: EngineError | None = None
            for i, cand in enumerate(attempts):
                try:
                    return self._session(run_dir, info, engine, version, np, cand, history,
                                         progress, note=plan.note if i == 0 else
                                         f"fallback to step {cand[0] if cand else 0}")
                except _RestartUnreadable as exc:
                    last_exc = exc.error
                    history = exc.history
                    if cand is not None:
                        _quarantine(cand[1])
                    continue
            assert last_exc is not None
            rec = read_status(run_dir) or {}
            rec.update(state="failed", reason=f"no restart file could be read: {last_exc}")
            write_status(run_dir, rec)
            raise EngineError(f"{run_dir}: no restart file could be read; last error: {last_exc}")

    # -- one engine session ---------------------------------------------------------------------

    def _session(
        self,
        run_dir: Path,
        info: RunInfo,
        engine: str,
        version: str,
        np: int,
        cand: tuple[int, Path] | None,
        history: list[dict[str, Any]],
        progress: ProgressCallback | None,
        note: str,
    ) -> RunResult:
        restart_rel = None
        start_step = 0
        if cand is not None:
            start_step = cand[0]
            restart_rel = str(cand[1].relative_to(run_dir))
            deck, log = RESUME_DECK, f"log.resume-{start_step}.liggghts"
        else:
            deck, log = FRESH_DECK, "log.liggghts"
        cmd = engine_command(engine, run_dir, deck, np=np, restart=restart_rel, log=log,
                             mpirun=self.mpirun)
        monitor = RunMonitor(info, self.guards, resumed_from=start_step if cand else None)
        record: dict[str, Any] = {
            "state": "running",
            "reason": None,
            "command": cmd,
            "cwd": str(run_dir),
            "np": np,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "pid_start": _proc_start_ticks(os.getpid()),
            "engine": engine,
            "engine_version": version,
            "engine_pid": None,
            "start_time": _now(),
            "end_time": None,
            "exit_status": None,
            "wall_time_s": 0.0,
            "start_step": start_step,
            "last_step": start_step if cand is not None else None,
            "fill_step": None,
            "phase": "rotating" if cand is not None else "filling",
            "steps_total": info.steps_total,
            "resumed_from": restart_rel,
            "note": note,
            "history": history,
        }
        write_status(run_dir, record)

        t_start = time.monotonic()
        stop: dict[str, Any] = {}
        proc: subprocess.Popen[bytes] | None = None
        old_handlers: dict[int, Any] = {}

        def escalate() -> None:
            if proc is not None and _reap(proc) is None:
                _kill_tree(proc, signal.SIGKILL)

        def on_signal(signum: int, frame: Any) -> None:
            if "signal" not in stop:
                stop["signal"] = signum
                if proc is not None:
                    # a serial LIGGGHTS writes a forced restart and quits; under mpirun the
                    # ranks may note the signal and run on, hence the SIGKILL timer
                    _kill_tree(proc, signal.SIGTERM)
                    timer = threading.Timer(self.term_timeout, escalate)
                    timer.daemon = True
                    timer.start()
                    stop["timer"] = timer

        screen = (run_dir / SCREEN_LOG).open("ab")
        try:
            screen.write(f"{SESSION_MARK}{record['start_time']}: {' '.join(cmd)}\n".encode())
            screen.flush()
            if self.handle_signals and threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM):
                    old_handlers[sig] = signal.signal(sig, on_signal)
            try:
                proc = subprocess.Popen(
                    cmd, cwd=run_dir, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT, env=_child_env(), start_new_session=True,
                    preexec_fn=_die_with_parent,
                )
            except OSError as exc:
                record.update(state="failed", reason=f"could not start the engine: {exc}",
                              end_time=_now())
                write_status(run_dir, record)
                raise EngineError(f"could not start {cmd[0]}: {exc}") from None
            record["engine_pid"] = proc.pid
            record["engine_pid_start"] = _proc_start_ticks(proc.pid)
            write_status(run_dir, record)
            if "signal" in stop:  # signal arrived while the engine was starting
                _kill_tree(proc, signal.SIGTERM)
                timer = threading.Timer(self.term_timeout, escalate)
                timer.daemon = True
                timer.start()
                stop["timer"] = timer

            guard_reason: str | None = None
            last_write = time.monotonic()
            assert proc.stdout is not None
            for raw in iter(proc.stdout.readline, b""):
                screen.write(raw)
                screen.flush()
                line = raw.decode("utf-8", "replace")
                row, reason = monitor.feed(line)
                if row is None:
                    continue
                phase_before = record.get("phase")
                if monitor.rotating:
                    record["last_step"] = row.step
                    record["phase"] = "rotating"
                else:
                    record["fill_step"] = row.step
                    record["phase"] = "filling"
                if record["phase"] != phase_before:
                    last_write = -math.inf  # a phase change is written at once
                if reason is not None:
                    # SIGKILL: on SIGTERM LIGGGHTS would write a (forced) restart of the
                    # blown-up state, which a later resume could pick up
                    guard_reason = reason
                    _kill_tree(proc, signal.SIGKILL)
                    break
                if progress is not None:
                    progress(monitor.progress(row))
                now = time.monotonic()
                if now - last_write >= self.status_every:
                    record["wall_time_s"] = round(now - t_start, 3)
                    write_status(run_dir, record)
                    last_write = now
            # drain what is left (after a signal: the forced-restart lines) and wait
            with contextlib.suppress(Exception):
                for raw in iter(proc.stdout.readline, b""):
                    screen.write(raw)
                    if guard_reason is None:
                        monitor.feed(raw.decode("utf-8", "replace"))
                screen.flush()
            rc = self._wait(proc)
        except BaseException as exc:
            # callback error or stop request (e.g. a campaign's), KeyboardInterrupt outside the
            # handler, ...: never leave the engine.  SIGTERM lets a serial engine write its
            # forced restart; drain its last lines so that the restart can be adopted.
            if proc is not None and _reap(proc) is None:
                _kill_tree(proc, signal.SIGTERM)
                timer = threading.Timer(self.term_timeout, escalate)
                timer.daemon = True
                timer.start()
                try:
                    with contextlib.suppress(Exception):
                        assert proc.stdout is not None
                        for raw in iter(proc.stdout.readline, b""):
                            screen.write(raw)
                            monitor.feed(raw.decode("utf-8", "replace"))
                    self._wait(proc)
                finally:
                    timer.cancel()
                if monitor.last_rotation_step is not None:
                    record["last_step"] = monitor.last_rotation_step
                for step, rotating in monitor.forced_restarts:
                    with contextlib.suppress(OSError):
                        if _adopt_forced(run_dir, step, rotating):
                            record["forced_restart"] = step
            if not isinstance(exc, EngineError):
                record.update(state="interrupted", end_time=_now(),
                              reason=f"runner stopped by {type(exc).__name__}: {exc}",
                              exit_status=None if proc is None else proc.returncode,
                              wall_time_s=round(time.monotonic() - t_start, 3),
                              cpu_time_s=getattr(proc, "cpu_time_s", None))
                write_status(run_dir, record)
            raise
        finally:
            screen.close()
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
            if "timer" in stop:
                stop["timer"].cancel()

        wall = round(time.monotonic() - t_start, 3)
        if guard_reason is None and monitor.last_rotation_step is not None:
            record["last_step"] = monitor.last_rotation_step
        record.update(exit_status=rc, end_time=_now(), wall_time_s=wall,
                      cpu_time_s=getattr(proc, "cpu_time_s", None))
        if guard_reason is None:
            for step, rotating in monitor.forced_restarts:
                if _adopt_forced(run_dir, step, rotating):
                    record["forced_restart"] = step
        last_step = record.get("last_step")

        if "signal" in stop:
            signum = stop["signal"]
            record.update(state="interrupted",
                          reason=f"interrupted by {signal.Signals(signum).name} at step {last_step}")
            write_status(run_dir, record)
            raise RunInterrupted(run_dir, signum, last_step)

        if guard_reason is None and monitor.caught_signal:
            # someone else (a campaign, scancel, an admin) sent the engine SIGTERM/SIGINT
            reason = (f"engine stopped by SIGINT/SIGTERM from outside the runner at step "
                      f"{last_step}; resume continues it")
            record.update(state="interrupted", reason=reason)
            write_status(run_dir, record)
            raise RunInterrupted(run_dir, signal.SIGTERM, last_step)

        if guard_reason is not None:
            record.update(state="failed", reason=guard_reason)
            write_status(run_dir, record)
            raise EngineError(f"{run_dir.name}: stopped: {guard_reason}")

        if rc == 0 and monitor.error_line is None:
            if monitor.rotating and last_step is not None and last_step >= info.steps_total:
                record.update(state="done", reason=None)
                write_status(run_dir, record)
                _write_stability_report(run_dir)
                return RunResult(run_dir, "done", last_step, wall,
                                 resumed_from=cand[0] if cand else None, command=tuple(cmd),
                                 note=note)
            reason = (f"engine exited normally at step {last_step} before steps_total "
                      f"{info.steps_total} (deck and scene.toml disagree?)")
            record.update(state="failed", reason=reason)
            write_status(run_dir, record)
            raise EngineError(f"{run_dir.name}: {reason}")

        killed_by = -rc if rc < 0 else monitor.mpi_signal
        if monitor.error_line is None and killed_by is not None:
            name = _signame(killed_by)
            reason = (f"engine killed by signal {killed_by} ({name}) at step {last_step}; "
                      "resume continues it")
            record.update(state="killed", reason=reason)
            write_status(run_dir, record)
            raise EngineError(f"{run_dir.name}: {reason}")

        reason = monitor.failure_text(rc)
        if cand is not None and monitor.rows_seen == 0 and (
            monitor.error_line is None or "restart" in reason.lower()
        ):
            # the restart file did not read: record and let run() try the previous one
            record.update(state="failed", reason=f"reading {restart_rel} failed: {reason}")
            write_status(run_dir, record)
            raise _RestartUnreadable(
                EngineError(f"{restart_rel}: {reason}"), history + [_summary(record)]
            )
        record.update(state="failed", reason=reason)
        write_status(run_dir, record)
        raise EngineError(f"{run_dir.name}: LIGGGHTS failed: {reason}")

    def _wait(self, proc: subprocess.Popen[bytes]) -> int:
        deadline = time.monotonic() + self.term_timeout
        while True:
            rc = _reap(proc)
            if rc is not None:
                return rc
            if time.monotonic() > deadline:
                _kill_tree(proc, signal.SIGKILL)
                deadline = math.inf
            time.sleep(0.02)


_REAP_LOCK = threading.Lock()


def _reap(proc: subprocess.Popen[bytes]) -> int | None:
    """The engine's exit code once it has exited (None before), reaped with ``wait4`` so that
    its CPU time, and that of the ranks mpirun waited for, lands in ``proc.cpu_time_s``."""
    with _REAP_LOCK:  # the signal path, the SIGKILL timer and _wait may all ask
        if proc.returncode is not None:
            return proc.returncode
        try:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        except ChildProcessError:  # reaped by someone else: the code is lost with the usage
            return proc.poll()
        if pid == 0:
            return None
        proc.returncode = os.waitstatus_to_exitcode(status)
        proc.cpu_time_s = round(usage.ru_utime + usage.ru_stime, 3)  # type: ignore[attr-defined]
        return proc.returncode


class _RestartUnreadable(Exception):
    def __init__(self, error: EngineError, history: list[dict[str, Any]]) -> None:
        super().__init__(str(error))
        self.error = error
        self.history = history


def _descendants(pid: int) -> list[int]:
    """Process ids below ``pid`` (from /proc): MPI ranks sit in process groups of their own,
    so signalling mpirun's group does not reach them."""
    children: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for name in entries:
        if not name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{name}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _kill_tree(proc: subprocess.Popen[bytes], sig: int) -> None:
    """Signal the engine's process group and every descendant (mpirun and its ranks).
    For SIGTERM mpirun forwards the signal itself; ranks are signalled directly only for
    SIGKILL, so that no rank sees SIGTERM twice (LIGGGHTS then quits without its forced
    restart)."""
    below = _descendants(proc.pid) if sig == signal.SIGKILL else []
    # exactly one signal to the leader: a second SIGTERM makes LIGGGHTS "force quit"
    # without writing its forced restart
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        with contextlib.suppress(ProcessLookupError, OSError):
            proc.send_signal(sig)
    for pid in below:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, sig)


def _adopt_forced(run_dir: Path, step: int, rotating: bool) -> bool:
    """Move ``restart_forced_liggghts_<step>.data`` (written by LIGGGHTS when it catches
    SIGTERM/SIGINT) to ``restart/drumlig.<step>.restart`` if it was written during rotation;
    a filling-phase one (resume.lmp cannot continue a fill) goes to ``restart/forced/``."""
    src = run_dir / f"restart_forced_liggghts_{step}.data"
    if not src.is_file() or src.stat().st_size == 0:
        return False
    if rotating:
        dst = run_dir / RESTART_DIR / f"drumlig.{step}.restart"
        if not dst.exists():
            dst.parent.mkdir(exist_ok=True)
            os.replace(src, dst)
            return True
    aside = run_dir / RESTART_DIR / "forced"
    aside.mkdir(parents=True, exist_ok=True)
    os.replace(src, aside / src.name)
    return False


def adopt_forced_restarts(run_dir: Path | str) -> list[int]:
    """Adopt forced restarts a dead runner left behind (its engine caught the SIGTERM sent
    when the runner died and wrote ``restart_forced_liggghts_<step>.data``).

    Evidence that such a file is complete comes from the engine's own log file of the last
    session (``-log`` in the recorded command, flushed when the engine exits): the line
    ``Forced restart written`` followed by the thermo row of that step.  Adopted steps are
    recorded as seen in ``status.json``; files without evidence are left alone."""
    run_dir = Path(run_dir)
    forced = [f for f in run_dir.iterdir() if FORCED_RE.match(f.name)] if run_dir.is_dir() else []
    if not forced:
        return []
    rec = read_status(run_dir) or {}
    cmd = rec.get("command") or []
    log_name = cmd[cmd.index("-log") + 1] if "-log" in cmd[:-1] else "log.liggghts"
    try:
        info = load_run_info(run_dir)
        text = (run_dir / log_name).read_text(errors="replace")
    except Exception:
        return []
    monitor = RunMonitor(info, Guards(), resumed_from=rec.get("start_step") if rec.get("resumed_from") else None)
    for line in text.splitlines():
        monitor.feed(line)
    adopted = []
    for step, rotating in monitor.forced_restarts:
        if _adopt_forced(run_dir, step, rotating):
            adopted.append(step)
    if adopted and rec:
        rec["last_step"] = max([s for s in (rec.get("last_step"),) if s is not None] + adopted)
        rec["forced_restart"] = max(adopted)
        write_status(run_dir, rec)
    return adopted


def _signame(num: int) -> str:
    try:
        return signal.Signals(num).name
    except ValueError:
        return f"signal {num}"


def _summary(rec: dict[str, Any]) -> dict[str, Any]:
    keys = ("state", "reason", "start_time", "end_time", "start_step", "last_step",
            "resumed_from", "exit_status", "wall_time_s", "cpu_time_s", "np", "engine_version")
    return {k: rec.get(k) for k in keys}


def _write_stability_report(run_dir: Path) -> None:
    """``stability.json``/``.md`` of a finished run; its failed criteria go to the status."""
    from .stability import stability_report

    try:
        report = stability_report(run_dir)
    except DrumligError as exc:  # a report that cannot be made must not fail a finished run
        report = {"warnings": [f"stability report failed: {exc}"]}
    record = read_status(run_dir) or {}
    record["stability_warnings"] = report["warnings"]
    write_status(run_dir, record)
