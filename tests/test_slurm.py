"""Tests of drumlig.run.slurm: the sbatch template, submission records (with a stand-in sbatch),
and two real tiny runs through a real one-node SLURM cluster (.ci/slurm-up)."""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drumlig.run import queue
from drumlig.errors import ConfigError, EngineError, RunFolderError
from drumlig.run.state import run_state, write_status
from drumlig.render.scene import small_scene
from drumlig.run.slurm import SlurmOptions, prepare, render_sbatch, submit
from drumlig.run.queue import read_slurm_record, slurm_job_state, slurm_state
from drumlig.render.folder import render_run

ROOT = Path(__file__).resolve().parent.parent
TINY = {"settle_time": 0.1, "revolutions": 0.05}


def render_tiny(out: Path, mesh_cache: Path, names=("r0", "r1")) -> list[Path]:
    return [render_run(small_scene().updated(numerics=TINY, fill={"beta": 0.5 - 0.5 * i}), out, name=n,
                       mesh_cache=mesh_cache)
            for i, n in enumerate(names)]


# ============================================================================================
# template and records (no cluster)
# ============================================================================================


def test_template_has_array_partition_time_ntasks(tmp_path):
    runs = [tmp_path / "a", tmp_path / "b"]
    text = render_sbatch(runs, tmp_path / ".slurm" / "T", SlurmOptions(np=4, partition="short", time="02:00:00",
                                                                       sbatch_options=("--mem=2G",)))
    lines = text.splitlines()
    assert lines[0] == "#!/bin/bash"
    for want in ("#SBATCH --array=0-1", "#SBATCH --partition=short", "#SBATCH --time=02:00:00",
                 "#SBATCH --ntasks=4", "#SBATCH --nodes=1", "#SBATCH --mem=2G",
                 f"#SBATCH --output={tmp_path}/.slurm/T/logs/%A_%a.out"):
        assert want in lines, want
    # every #SBATCH line comes before the first command (sbatch stops reading at it)
    first_cmd = next(i for i, l in enumerate(lines) if l and not l.startswith("#"))
    assert max(i for i, l in enumerate(lines) if l.startswith("#SBATCH")) < first_cmd
    assert f'sed -n "$((SLURM_ARRAY_TASK_ID + 1))p" {tmp_path}/.slurm/T/runs.txt' in text
    assert 'cd "$RUN"' in text
    assert re.search(r'-m drumlig run "\$RUN" --np 4 --quiet \$\(\[ -e "\$RUN/status.json" \] && echo --resume\)$',
                     text, re.M)
    assert sys.executable in text
    # throttled array, no partition line when none is given
    text = render_sbatch(runs * 3, tmp_path, SlurmOptions(max_parallel=2))
    assert "#SBATCH --array=0-5%2" in text and "--partition" not in text


def test_user_template_overrides_and_extends(tmp_path):
    user = tmp_path / "tpl"
    user.mkdir()
    (user / "slurm.sbatch.j2").write_text(
        '{% extends "drumlig/slurm.sbatch.j2" %}\n'
        "{% block header %}#SBATCH --qos=low\n{% endblock %}\n"
        "{% block environment %}module load liggghts\n{% endblock %}\n")
    text = render_sbatch([tmp_path / "a"], tmp_path, SlurmOptions(templates=user))
    assert "#SBATCH --qos=low" in text and "module load liggghts" in text and "#SBATCH --array=0-0" in text
    assert text.index("#SBATCH --qos=low") < text.index("set -euo pipefail")


@pytest.mark.parametrize("options,match", [
    (SlurmOptions(time="two hours"), "not a SLURM time"),
    (SlurmOptions(np=0), "--np must be >= 1"),
    (SlurmOptions(partition="a b"), "--partition"),
    (SlurmOptions(sbatch_options=("mem=1G",)), "one --key=value word"),
    (SlurmOptions(max_parallel=0), "--max-parallel"),
])
def test_bad_options(tmp_path, options, match):
    with pytest.raises(ConfigError, match=match):
        render_sbatch([tmp_path / "a"], tmp_path, options)


@pytest.fixture
def fake_sbatch(tmp_path) -> Path:
    path = tmp_path / "bin" / "sbatch"
    path.parent.mkdir()
    path.write_text('#!/bin/sh\necho "$@" > "$(dirname "$0")/args"\necho "4242;cluster"\n')
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return path


def test_submit_records_job_in_each_run(tmp_path, mesh_cache, fake_sbatch):
    root = tmp_path / "runs"
    a, b, c = render_tiny(root, mesh_cache, names=("a", "b", "c"))
    write_status(c, {"state": "done", "last_step": 1, "steps_total": 1})
    sub = submit(root, SlurmOptions(np=2, partition="debug", time="00:10:00"), sbatch=str(fake_sbatch))
    assert sub.job_id == "4242"
    assert sub.runs == (a.resolve(), b.resolve())
    assert [(p.name, why) for p, why in sub.left] == [("c", "already done")]
    assert sub.folder.parent == (root / ".slurm").resolve() and re.fullmatch(r"\d{8}T\d{6}(-\d+)?", sub.folder.name)
    assert sub.list_file.read_text().splitlines() == [str(a.resolve()), str(b.resolve())]
    assert (fake_sbatch.parent / "args").read_text().split() == ["--parsable", str(sub.script)]
    for i, run in enumerate((a, b)):
        rec = read_slurm_record(run)
        assert rec["job_id"] == "4242" and rec["array_index"] == i and rec["task_id"] == f"4242_{i}"
        assert rec["np"] == 2 and rec["script"] == str(sub.script)
    assert not (c / "slurm.json").exists()
    assert not list(a.glob(".slurm.json.*"))  # atomic write left no temporary
    assert json.loads((sub.folder / "submission.json").read_text())["job_id"] == "4242"
    # a second submission keeps the first in the history, in a new folder
    sub2 = submit(root, SlurmOptions(), sbatch=str(fake_sbatch))
    assert sub2.folder != sub.folder
    assert read_slurm_record(a)["history"][0]["submission"] == str(sub.folder)


def test_submit_errors(tmp_path, mesh_cache, fake_sbatch):
    root = tmp_path / "runs"
    (run,) = render_tiny(root, mesh_cache, names=("a",))
    fake_sbatch.write_text('#!/bin/sh\necho "sbatch: error: invalid partition specified: nope" >&2\nexit 1\n')
    with pytest.raises(EngineError, match="invalid partition specified: nope"):
        submit(root, SlurmOptions(partition="nope"), sbatch=str(fake_sbatch))
    assert read_slurm_record(run) is None
    with pytest.raises(EngineError, match="not found"):
        submit(root, SlurmOptions(), sbatch="no-such-sbatch-here")
    write_status(run, {"state": "done", "last_step": 1, "steps_total": 1})
    with pytest.raises(RunFolderError, match="nothing to submit.*already done"):
        prepare(root, SlurmOptions())
    assert slurm_state(run) is None  # never submitted


def test_squeue_task_parsing():
    lines = ["77_[2-4,7%2]|PENDING|JobArrayTaskLimit", "77_0|RUNNING|None", "77_1|COMPLETED|None", "78_0|RUNNING|None"]
    tasks = queue._parse_tasks(lines, "77")
    assert tasks == {0: ("RUNNING", "None"), 1: ("COMPLETED", "None"), 2: ("PENDING", "JobArrayTaskLimit"),
                     3: ("PENDING", "JobArrayTaskLimit"), 4: ("PENDING", "JobArrayTaskLimit"),
                     7: ("PENDING", "JobArrayTaskLimit")}
    assert queue._parse_tasks(["77_0|CANCELLED by 0"], "77") == {0: ("CANCELLED", "")}


# ============================================================================================
# a real one-node cluster
# ============================================================================================


@pytest.fixture(scope="session")
def slurm_cluster():
    """A running SLURM cluster, as ``.ci/run`` starts one (``.ci/slurm-up``, which exports
    ``SLURM_CONF``).  The tests never install packages or start daemons themselves: without a
    cluster they are skipped, saying how to start one."""
    how = "start one with `eval \"$(.ci/slurm-up | tail -n 1)\"` (as .ci/run does), then run the tests"
    conf = os.environ.get("SLURM_CONF")
    if not conf or not shutil.which("sinfo"):
        pytest.skip(f"no SLURM cluster (SLURM_CONF unset or sinfo missing): {how}")
    res = subprocess.run(["sinfo", "-h", "-o", "%R"], capture_output=True, text=True, timeout=60)
    if res.returncode != 0 or not res.stdout.split():
        pytest.skip(f"SLURM_CONF={conf} but sinfo answers no partition ({res.stderr.strip()[-200:]}): {how}")
    yield {"conf": conf, "partition": res.stdout.split()[0]}


def test_job_array_runs_two_tiny_runs(slurm_cluster, tmp_path, mesh_cache):
    root = tmp_path / "runs"
    runs = render_tiny(root, mesh_cache)
    t0 = time.monotonic()
    sub = submit(root, SlurmOptions(np=1, partition=slurm_cluster["partition"], time="00:10:00", job_name="drumlig-test"))
    assert sub.job_id and len(sub.runs) == 2

    # while SLURM holds them, a second submit finds nothing to do
    with pytest.raises(RunFolderError, match="already queued"):
        prepare(root, SlurmOptions())

    deadline = t0 + 240
    while True:
        states = [slurm_job_state(r) for r in runs]
        # UNKNOWN: squeue did not answer (a busy controller); ask again
        if all(s is not None and s.state not in queue.ACTIVE_STATES + ("UNKNOWN",) for s in states):
            break
        assert time.monotonic() < deadline, f"array {sub.job_id} not finished after 240 s: {states}"
        time.sleep(1)
    elapsed = time.monotonic() - t0
    logs = {p.name: p.read_text() for p in (sub.folder / "logs").glob("*.out")}
    for i, run in enumerate(runs):
        st = slurm_job_state(run)
        assert st.state == "COMPLETED", (st, logs)
        assert run_state(run).state == "done", logs
        assert any((run / "dumps").glob("ring_*.bin")) and any((run / "dumps").glob("full_*.bin"))
        rec = read_slurm_record(run)
        assert rec["job_id"] == sub.job_id and rec["array_index"] == i
        assert slurm_state(run) == f"{sub.job_id}_{i} COMPLETED"
        log = sub.folder / "logs" / f"{sub.job_id}_{i}.out"
        assert f"task {i} of job {sub.job_id}" in log.read_text()
    print(f"SLURM array of two tiny runs finished in {elapsed:.1f} s")
    # `drumlig status` shows the SLURM state beside the file-derived one
    out = subprocess.run([sys.executable, "-m", "drumlig", "status", str(root)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    for i, run in enumerate(runs):
        line = next(l for l in out.stdout.splitlines() if l.startswith(run.name + " "))
        assert " done " in line and f"slurm {sub.job_id}_{i} COMPLETED" in line, out.stdout
    with pytest.raises(RunFolderError, match="nothing to submit"):
        prepare(root, SlurmOptions())
