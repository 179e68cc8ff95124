"""Faults survived (issue 27, item 4): a Dask worker killed mid-sweep, a corrupt line in the
results file of a sweep / capability analysis on --resume.

* A worker process killed with SIGKILL while it runs a co-simulation of a sweep (a LocalCluster of
  2 single-threaded worker processes, as the command line makes): the sweep completes, the lost
  run is run again on the other worker (Dask reschedules the tasks of a dead worker), every run is
  in sweep.csv once, and the rows finished before the kill are untouched (nothing done is lost or
  run again).
* A line of sweep.csv / runs.csv that is not a row of the file (cut short, a NUL byte, not UTF-8):
  --resume stops with an error naming the file and the line number, before any cluster starts.
"""

import csv
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from orchestration import sweep  # noqa: E402
from orchestration.analysis import capability as cap  # noqa: E402
from orchestration.errors import SystemFileError  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SYSTEM = "bcfaa_svd_nodelay"
STOP = 20.0
WIND = ["environment.wind_speed=5,10,15", "environment.wind_direction_deg=0,90"]


def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def killed_sweep(client, tmp_path_factory):
    """The sweep of WIND (6 runs) with one worker SIGKILLed while it runs one of them (after at
    least one row is in sweep.csv); returns (result, rows before the kill, killed pid, lost run)."""
    out = tmp_path_factory.mktemp("killed_sweep")
    box = {}

    def run():
        try:
            box["result"] = sweep.run_sweep(SYSTEM, WIND, out, stop_time=STOP, client=client, progress=False)
        except BaseException as exc:      # surfaced by the test
            box["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    pids = client.run(os.getpid)                       # worker address -> pid
    deadline = time.monotonic() + 300
    before, victim = None, None
    while time.monotonic() < deadline and thread.is_alive():
        rows = rows_of(out / "sweep.csv") if (out / "sweep.csv").exists() else []
        busy = {w: keys for w, keys in client.processing().items() if keys}
        if rows and busy:
            address, keys = next(iter(busy.items()))
            victim = (address, pids[address], [k for k in keys])
            before = {r["run_id"]: dict(r) for r in rows_of(out / "sweep.csv")}
            os.kill(pids[address], signal.SIGKILL)
            break
        time.sleep(0.05)
    thread.join(timeout=600)
    assert "error" not in box, box.get("error")
    assert victim is not None, "the sweep ended before a worker could be killed mid-run"
    return box["result"], before, victim, out


def test_a_killed_worker_loses_no_run_and_reruns_nothing_done(killed_sweep):
    result, before, (address, pid, keys), out = killed_sweep
    rows = rows_of(out / "sweep.csv")
    ids = [r["run_id"] for r in rows]
    lost = [k.split("-", 1)[1].rsplit("-", 1)[0] for k in keys]     # run_one-<run_id>-<token>
    print(f"\nkilled worker {address} (pid {pid}) while it ran {lost}: {len(before)} of 6 runs in "
          f"sweep.csv before the kill, {len(rows)} after; statuses {sorted({r['status'] for r in rows})}")
    # the analysis completed: every planned run once, all ok
    assert len(rows) == len(set(ids)) == 6 and [r["status"] for r in rows] == ["ok"] * 6
    assert sorted(ids) == sorted(r["run_id"] for r in result.rows)
    # nothing done is lost or run again: the rows finished before the kill are as they were
    after = {r["run_id"]: r for r in rows}
    for rid, row in before.items():
        assert after[rid] == row, rid
    # the lost run was run again, by a live worker (not the killed process)
    for rid in lost:
        assert rid not in before and after[rid]["status"] == "ok"
        assert not after[rid]["worker"].endswith(f":{pid}"), after[rid]["worker"]


# ---- a corrupt line on --resume -------------------------------------------------------------------
def corrupt(path, line, text):
    lines = Path(path).read_bytes().split(b"\n")
    lines[line - 1] = text
    Path(path).write_bytes(b"\n".join(lines))


@pytest.mark.parametrize("text, what", [
    (b"0-deadbeef,5.0,0.0,ok", "4 fields where the header has"),            # a line cut short
    (b"0-deadbeef,5.0,\0,ok", "contains a NUL byte"),
    (b"0-deadbeef,\xff\xfe,ok", "not UTF-8 text"),
])
def test_resume_on_a_corrupt_sweep_csv_names_the_file_and_line(killed_sweep, tmp_path, text, what):
    """The command line, as a user resumes: exit 1, one error line naming the file and the line,
    in seconds (before any cluster or FMU)."""
    out = tmp_path / "sweep"
    src = killed_sweep[3]
    out.mkdir()
    for name in ("sweep.csv", "sweep.json"):
        (out / name).write_bytes((src / name).read_bytes())
    corrupt(out / "sweep.csv", 4, text)
    t = time.monotonic()
    proc = subprocess.run([sys.executable, str(ROOT / "orchestration" / "sweep.py"), "--resume", "--out", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert errors[0].startswith(f"error: {out / 'sweep.csv'}, line 4: {what}"), errors[0]
    assert time.monotonic() - t < 30


def test_read_csv_refuses_every_kind_of_corrupt_line(tmp_path):
    """sweep.read_csv (sweep.csv, runs.csv): each corrupt line named by its number (a quoted field
    over two lines counts two), a blank line skipped as csv.DictReader did."""
    good = 'run_id,a,status,error\n0-aa,1.0,ok,\n1-bb,2.0,DivergenceError,"x,\ny"\n'
    path = tmp_path / "runs.csv"
    path.write_text(good + "\n")
    assert [r["run_id"] for r in sweep.read_csv(path)] == ["0-aa", "1-bb"]
    assert sweep.read_csv(path)[1]["error"] == "x,\ny"
    cases = [(good + "2-cc,3.0\n", 5, "2 fields where the header has 4: '2-cc,3.0'"),
             (good + "2-cc,3.0,ok,,x\n", 5, "5 fields where the header has 4"),
             (good + '2-cc,"3.0,ok,\n', 5, "not CSV (unexpected end of data)"),
             (good + ",3.0,ok,\n", 5, "an empty run_id"),
             ("id,a\n0-aa,1\n", 1, "the header has no run_id or status column: 'id,a'"),
             ("run_id,a\n0-aa,1\n", 1, "the header has no status column")]
    for text, line, what in cases:
        path.write_text(text)
        with pytest.raises(SystemFileError) as info:
            sweep.read_csv(path)
        msg = str(info.value)
        assert msg.startswith(f"{path}, line {line}: {what}"), (msg, text)
        assert msg.endswith("; repair or delete that line (its run is then run again), or start again "
                            "with --overwrite"), msg


def test_capability_resume_on_a_corrupt_runs_csv_names_the_file_and_line(client, tmp_path):
    """The capability analysis reads runs.csv through the same reader: an analysis with no run yet
    (max_runs = 0: the definition and the header written), a corrupt row appended, --resume."""
    out = tmp_path / "cap"
    kw = dict(headings=[90.0], criterion=cap.Criterion(transient_s=10.0), stop_time=20.0, bisect=1,
              client=client, progress=False)
    cap.run_analysis(["pid_svd_thrusters"], out, max_runs=0, **kw)
    with open(out / cap.RUNS_CSV, "a") as f:
        f.write("0-abc,pid_svd_thrusters,90.0,bracket\n")
    with pytest.raises(SystemFileError) as info:
        cap.run_analysis(["pid_svd_thrusters"], out, resume=True, **kw)
    assert str(info.value).startswith(f"{out / cap.RUNS_CSV}, line 2: 4 fields where the header has "
                                      f"{len(cap.RUN_COLUMNS)}")


def kill_a_busy_worker(client, csv_path, thread, timeout=300):
    """Once ``csv_path`` has a row and a worker is running a task, SIGKILL that worker's process;
    returns (address, pid, its task keys, the rows of csv_path just before the kill) or None."""
    pids = client.run(os.getpid)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and thread.is_alive():
        rows = rows_of(csv_path) if csv_path.exists() else []
        busy = {w: keys for w, keys in client.processing().items() if keys}
        if rows and busy:
            address, keys = next(iter(busy.items()))
            before = {r["run_id"]: dict(r) for r in rows_of(csv_path)}
            os.kill(pids[address], signal.SIGKILL)
            return address, pids[address], list(keys), before
        time.sleep(0.05)
    return None


def test_a_killed_worker_in_a_capability_analysis(client, tmp_path):
    """The capability analysis (2 headings: two searches in flight) with a worker SIGKILLed while
    it runs one of them: the analysis completes every search, runs.csv has every run once, the rows
    written before the kill are untouched, and the result is that of an undisturbed analysis."""
    kw = dict(headings=[0.0, 90.0], criterion=cap.Criterion(transient_s=10.0), stop_time=20.0, bisect=1,
              client=client, progress=False)
    out = tmp_path / "killed"
    box = {}

    def run():
        try:
            box["result"] = cap.run_analysis(["pid_svd_thrusters"], out, **kw)
        except BaseException as exc:
            box["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    killed = kill_a_busy_worker(client, out / cap.RUNS_CSV, thread)
    thread.join(timeout=600)
    assert "error" not in box, box.get("error")
    assert killed is not None, "the analysis ended before a worker could be killed mid-run"
    address, pid, keys, before = killed
    rows = rows_of(out / cap.RUNS_CSV)
    ids = [r["run_id"] for r in rows]
    print(f"\ncapability: killed worker {address} (pid {pid}) running {len(keys)} task(s); {len(before)} runs "
          f"in runs.csv before the kill, {len(rows)} after; statuses {sorted({r['status'] for r in rows})}")
    assert len(ids) == len(set(ids)) and all(r["status"] in cap.DECIDED for r in rows)
    after = {r["run_id"]: r for r in rows}
    assert all(after[rid] == row for rid, row in before.items())
    result = box["result"]
    assert [r["pid_svd_thrusters.status"] for r in result.rows] == ["done", "done"]
    calm = cap.run_analysis(["pid_svd_thrusters"], tmp_path / "calm", **kw)      # undisturbed
    for a, b in zip(result.rows, calm.rows):
        assert a["pid_svd_thrusters.wind_limit"] == b["pid_svd_thrusters.wind_limit"]
        assert a["pid_svd_thrusters.beaufort"] == b["pid_svd_thrusters.beaufort"]
