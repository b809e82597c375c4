"""``--jobs N`` process handling (issue 17.5): workers die with their parent, a dead worker costs only
its take (retried once), Ctrl-C stops promptly and the report lists what finished."""
from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from addon import batch
from tests.batch.conftest import CONVERT, ROOT

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

FAKE = "tests.batch.fake_workers"


def jobs(names, out: Path) -> list[batch.Job]:
    opts = batch.Options(out_dir=str(out))
    return [batch.Job(n, f"/takes/{n}.bvh", None, opts) for n in names]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (dead, not yet reaped by its new parent) counts as gone
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return True


def starts(out: Path, name: str) -> list[int]:
    log = out / f"{name}.log"
    return [int(ln.split()[1]) for ln in log.read_text().splitlines() if ln.startswith("start")] if log.exists() else []


def test_a_dead_worker_costs_only_its_take(tmp_path):
    """One worker killed (SIGKILL) while converting failed every pending take (31 of 49)."""
    names = [f"t{k % 3}" + "abcdefghij"[k] for k in range(10)]
    names.insert(3, "boom")
    seen = []
    results = batch.run_jobs(jobs(names, tmp_path), functools.partial(batch.call_in, FAKE, "boom"), 3,
                             on_result=lambda r, d, n: seen.append(r.name))
    by = {r.name: r for r in results}
    assert [r.name for r in results] == names and sorted(seen) == sorted(names)
    assert all(by[n].ok for n in names if n != "boom"), [(r.name, r.error) for r in results if not r.ok]
    assert not by["boom"].ok and "died" in by["boom"].error and "SIGKILL" in by["boom"].error
    assert len(starts(tmp_path, "boom")) == 2  # retried once, in a new worker
    assert all(len(starts(tmp_path, n)) == 1 for n in names if n != "boom")


DRIVER = """
import functools, sys
from pathlib import Path
from addon import batch
out = Path(sys.argv[1])
jobs = [batch.Job(f"s{k}", f"/takes/s{k}.bvh", None, batch.Options(out_dir=str(out))) for k in range(4)]
print("running", flush=True)
batch.run_jobs(jobs, functools.partial(batch.call_in, "tests.batch.fake_workers", "sleepy"), 2)
"""


def test_workers_die_with_their_parent(tmp_path):
    """kill -9 of the parent left ~360 MB workers running indefinitely."""
    parent = subprocess.Popen([sys.executable, "-c", DRIVER, str(tmp_path)], cwd=str(ROOT), stdout=subprocess.PIPE,
                              text=True)
    try:
        assert parent.stdout.readline().strip() == "running"
        deadline = time.monotonic() + 30
        while len(starts(tmp_path, "s0") + starts(tmp_path, "s1")) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        workers = starts(tmp_path, "s0") + starts(tmp_path, "s1")
        assert len(workers) == 2 and all(alive(p) for p in workers)
    finally:
        parent.kill()
        parent.wait(10)
    deadline = time.monotonic() + 5
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    leftover = [p for p in workers if alive(p)]
    for p in leftover:
        os.kill(p, signal.SIGKILL)
    assert leftover == []


N_TAKES = 48


@pytest.mark.parametrize("n_jobs", [2, 1])
def test_ctrl_c_stops_promptly_and_writes_the_report(tmp_path, model_path, synthetic_walk, n_jobs):
    """Ctrl-C printed "interrupted" but went on converting (47 of 49 written) and wrote no report. In one
    process a bpy file-load handler swallowed the KeyboardInterrupt."""
    from addon.core.writers import write_take_bvh
    from addon.core.writers.bvh import XSENS_BVH_NAMES

    takes = tmp_path / "takes"
    takes.mkdir()
    for k in range(N_TAKES):  # enough that a loaded machine cannot finish them before the signal lands
        write_take_bvh(takes / f"w{k:02d}.bvh", synthetic_walk, names=XSENS_BVH_NAMES)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, str(CONVERT), str(takes), "--out", str(out), "--model", str(model_path),
                             "--report", "--jobs", str(n_jobs)], cwd=str(ROOT), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        while first and not first.startswith("["):  # bpy 5.3 logs its colour-management set-up to stdout first
            first = proc.stdout.readline()
        assert first.startswith(f"[1/{N_TAKES}]"), first + proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        stdout, stderr = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert took < 5.0 and "interrupted" in stderr
    rep = json.loads((out / "report.json").read_text())
    status = {t["name"]: t["status"] for t in rep["takes"]}
    done = sorted(n for n, s in status.items() if s == "converted")
    assert len(status) == N_TAKES and 1 <= len(done) < N_TAKES and set(status.values()) <= {"converted", "interrupted"}
    assert sorted(p.stem for p in out.glob("*.blend")) == done  # nothing half-done or converted after the stop
    assert not [p for p in out.iterdir() if ".tmp" in p.name]
    time.sleep(1.0)
    assert sorted(p.stem for p in out.glob("*.blend")) == done  # and no worker goes on in the background


def test_a_dead_blender_child_is_tried_once_more(tmp_path):
    """The Blender-executable pool (one child per take): a child killed without a result is retried once."""
    code = (f"import os, signal\nopen({str(tmp_path / 'runs')!r}, 'a').write('x')\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n")
    r = batch.subprocess_worker([sys.executable, "-c", code], jobs(["walk"], tmp_path)[0])
    assert not r.ok and "SIGKILL" in r.error and (tmp_path / "runs").read_text() == "xx"


COMMIT_DRIVER = """
import functools, json, sys
from pathlib import Path
from addon import batch
out, n, worker = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
jobs = [batch.Job(f"c{k}", f"/takes/c{k}.bvh", None, batch.Options(out_dir=str(out))) for k in range(4)]
print("running", flush=True)
try:
    results = batch.run_jobs(jobs, functools.partial(batch.call_in, "tests.batch.fake_workers", worker), n)
except batch.Interrupted as stop:
    results = stop.results
print(json.dumps({r.name: r.status for r in results}), flush=True)
"""


def _stop_when(tmp_path, n_jobs: int, worker: str, ready) -> tuple[dict, str, list]:
    """Run COMMIT_DRIVER with ``worker``, Ctrl-C it once ``ready()`` (the workers' log names) lists ``n_jobs``
    jobs; returns the statuses it reported, its stderr and what ``ready()`` listed when the signal went."""
    proc = subprocess.Popen([sys.executable, "-c", COMMIT_DRIVER, str(tmp_path), str(n_jobs), worker],
                            cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "running"
        deadline = time.monotonic() + 30
        while len(ready()) < n_jobs and time.monotonic() < deadline:
            time.sleep(0.02)
        seen = ready()
        assert len(seen) == n_jobs, proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return json.loads(stdout.strip().splitlines()[-1]), stderr, seen


@pytest.mark.parametrize("n_jobs", [2, 1])
def test_a_stop_while_a_take_puts_its_outputs_in_place_reports_it_converted(tmp_path, n_jobs):
    """A CI run: Ctrl-C landed after a worker had renamed w00.blend into place but before its result was sent,
    so the report said "interrupted" beside a finished file."""
    status, stderr, inside = _stop_when(
        tmp_path, n_jobs, "slow_commit", lambda: [p.stem for p in tmp_path.glob("*.log") if "commit" in p.read_text()])
    written = sorted(p.stem for p in tmp_path.glob("*.out"))
    assert all(status[n] == "converted" for n in inside), (status, stderr)
    assert sorted(n for n, s in status.items() if s == "converted") == written  # outputs and report agree
    assert len(written) < 4  # the stop did stop the batch


def test_a_take_that_fails_because_of_the_stop_is_reported_interrupted(tmp_path):
    """The same CI job, once the parent read the results sent as it stopped: a worker still importing bpy turned
    the stop into "ImportError: initialization failed", reported as the take having failed."""
    status, stderr, _ = _stop_when(tmp_path, 2, "fails_when_stopped", lambda: list(tmp_path.glob("*.log")))
    assert set(status.values()) == {"interrupted"}, (status, stderr)
