"""Sweeps on Dask (orchestration/sweep.py, issue 7; plant.* parameters, issue 11).

One LocalCluster of 2 worker processes (one thread each) is shared by the module. The sweeps are
short (bcfaa_svd_nodelay, a few seconds of simulated time): the checks are that a sweep's rows are
the runs run_system produces for the same parameters, that a failing run is recorded while the
others go on, and that --resume runs exactly the runs that are missing or failed.
"""

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from orchestration import sweep  # noqa: E402
from orchestration.errors import SystemFileError  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SYSTEM = "bcfaa_svd_nodelay"
STOP = 20.0
WIND = ["environment.wind_speed=5,15", "environment.wind_direction_deg=0,90"]
FAILING = ["environment.disturbance=svd,bogus", "vessel.x0=-10,5000"]


@pytest.fixture(scope="module")
def wind_sweep(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("wind_sweep")
    return sweep.run_sweep(SYSTEM, WIND, out, stop_time=STOP, client=client, progress=False)


@pytest.fixture(scope="module")
def failing_sweep(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("failing_sweep")
    return sweep.run_sweep(SYSTEM, FAILING, out, stop_time=5.0, client=client, progress=False)


def csv_rows(out):
    with open(Path(out) / "sweep.csv", newline="") as f:
        return list(csv.DictReader(f))


def same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


# ---- the sweep's definition (no cluster) ---------------------------------------------------------
def test_parse_vary():
    v = sweep.parse_vary("environment.wind_speed=5,15")
    assert (v.ref, v.values, v.is_range) == ("environment.wind_speed", (5.0, 15.0), False)
    assert sweep.parse_vary("environment.disturbance=svd,sf").values == ("svd", "sf")
    r = sweep.parse_vary("environment.wind_direction_deg=0:360")
    assert (r.is_range, r.low, r.high) == (True, 0.0, 360.0)
    for bad in ("wind_speed=5", "environment.wind_speed", "environment.wind_speed=", "a.b=1,,2",
                "a.b=1,1", "a.b=3:1", "a.b=x:y", "a.b=0:1:2"):
        with pytest.raises(SystemFileError):
            sweep.parse_vary(bad)


def test_plan_product_samples_and_ids():
    varies = [sweep.parse_vary(v) for v in WIND]
    runs = sweep.plan(varies)
    assert runs == [{"environment.wind_speed": s, "environment.wind_direction_deg": d}
                    for s in (5.0, 15.0) for d in (0.0, 90.0)]
    with pytest.raises(SystemFileError, match="--samples"):
        sweep.plan([sweep.parse_vary("a.b=0:1")])
    mc = [sweep.parse_vary("a.b=0:10"), sweep.parse_vary("a.c=x,y")]
    draws = sweep.plan(mc, samples=50, seed=3)
    assert len(draws) == 50 and draws == sweep.plan(mc, samples=50, seed=3)
    assert draws != sweep.plan(mc, samples=50, seed=4)
    assert all(0.0 <= d["a.b"] < 10.0 and d["a.c"] in ("x", "y") for d in draws)
    exp = {"stop_time": 20.0}
    ids = sweep.run_ids(SYSTEM, exp, runs)
    assert ids == sweep.run_ids(SYSTEM, exp, runs) and len(set(ids)) == 4
    assert ids[0].startswith("000-") and ids[3].startswith("003-")
    assert sweep.run_ids(SYSTEM, {"stop_time": 30.0}, runs)[0] != ids[0]      # experiment in the hash
    assert sweep.run_ids(SYSTEM, exp, runs, {"vessel.x0": 0.0})[0] != ids[0]  # --set in the hash


def test_capability_figure_grid_and_scatter(tmp_path):
    grid = [{sweep.WIND_SPEED: s, sweep.WIND_DIRECTION: d, sweep.XY_EXCURSION: 1 + s / 10 + d / 360,
             sweep.XY_HOLD: 0.1 * s, "status": "ok" if d != 90 else "DivergenceError"}
            for s in (5.0, 15.0) for d in range(0, 360, 30)]
    assert sweep.capability_figure(grid, tmp_path / "grid.png").stat().st_size > 10_000
    rng = np.random.default_rng(0)
    mc = [{sweep.WIND_SPEED: rng.uniform(0, 20), sweep.WIND_DIRECTION: rng.uniform(0, 360),
           sweep.XY_EXCURSION: rng.uniform(1, 3), sweep.XY_HOLD: rng.uniform(0, 1), "status": "ok"}
          for _ in range(40)]
    assert sweep.capability_figure(mc, tmp_path / "mc.png").stat().st_size > 10_000


# ---- sweeps on the cluster -----------------------------------------------------------------------
def test_sweep_matches_run_system(wind_sweep, tmp_path, monkeypatch):
    """Each row's metrics are those of run_system run directly with the same start values.

    The direct runs use the very FMU files the sweep shipped to its workers (the sources may have
    changed since, and run_system would then rebuild them).
    """
    from orchestration import metrics as metrics_mod
    from orchestration import run as run_mod

    res = wind_sweep
    shipped = json.loads((res.out_dir / "sweep.json").read_text())["fmus_sha256"]
    assert sorted(shipped) == ["controller_bcfaa", "environment", "vessel"]
    md0 = json.loads((res.out_dir / "runs" / res.rows[0]["run_id"] / "metadata.json").read_text())
    folder = Path(md0["components"]["vessel"]["fmu"]).parent
    fmus = {n: folder / f"{n}.fmu" for n in shipped}
    assert [r["status"] for r in res.rows] == ["ok"] * 4
    assert len(res.executed) == 4
    on_disk = {r["run_id"]: r for r in csv_rows(res.out_dir)}
    assert list(on_disk) == [r["run_id"] for r in res.rows]
    assert len({r["worker"] for r in res.rows}) == 2           # both worker processes took runs
    for row in res.rows:
        params = {k: row[k] for k in res.params}
        direct = run_mod.run_system(SYSTEM, out=tmp_path / row["run_id"], stop_time=STOP, start=params,
                                    plot=False, fmus=fmus)
        flat = sweep.flatten(direct.metrics)
        assert flat, "no metrics"
        for key, value in flat.items():
            assert same(row[key], value), (row["run_id"], key, row[key], value)
            assert same(float(on_disk[row["run_id"]][key]), value), key      # exact CSV round trip
        e = metrics_mod.errors(direct.results)
        assert row[sweep.XY_EXCURSION] == float(np.max(np.hypot(e["x"], e["y"])))
        run_dir = res.out_dir / "runs" / row["run_id"]
        assert (run_dir / "results.csv").is_file()
        md = json.loads((run_dir / "metadata.json").read_text())
        assert md["components"]["environment"]["start"]["wind_speed"] == params["environment.wind_speed"]
        for name, comp in md["components"].items():                            # the FMUs shipped
            assert comp["sha256"] == shipped[Path(comp["fmu"]).stem] == \
                direct.metadata["components"][name]["sha256"]
    # the wind reaches the runs: the feedforward cancels it in the pose, not in the thrust
    assert len({r["tau_x.energy"] for r in res.rows}) == 4
    assert res.figure == res.out_dir / "capability.png" and res.figure.stat().st_size > 10_000


def test_plant_parameters(client, tmp_path):
    """plant.* parameters (issue 11) are checked before any run and recorded as used in each row."""
    with pytest.raises(SystemFileError, match="plant.delay_factor.thrust: expected a number >= 0"):
        sweep.run_sweep("bcfaa_svd", ["plant.delay_factor.thrust=1,-0.5"], tmp_path / "bad", stop_time=5.0,
                        client=client, progress=False)
    with pytest.raises(SystemFileError, match="unknown vessel variant 'huge'"):
        sweep.run_sweep("bcfaa_svd", ["plant.vessel=nominal,huge"], tmp_path / "bad", stop_time=5.0,
                        client=client, progress=False)
    assert not (tmp_path / "bad" / "sweep.csv").exists()
    res = sweep.run_sweep("bcfaa_svd", ["plant.delay_factor.thrust=0.97,1", "plant.vessel=nominal,strong_light"],
                          tmp_path / "ok", stop_time=5.0, start={"plant.latency.measurement": 0.2},
                          client=client, progress=False)
    assert [r["status"] for r in res.rows] == ["ok"] * 4
    for r in res.rows:
        used = json.loads(r[sweep.PLANT_DELAYS])
        want = [14.6, 9.7, 11.6] if r["plant.delay_factor.thrust"] == 0.97 else [15.0, 10.0, 12.0]
        assert used == {"thrust": want, "measurement": [0.2] * 6}
        assert r[sweep.T_END] == 5.0
        assert (r["x.initial"], r["y.initial"]) == (10.0, 5.0)
        md = json.loads((res.out_dir / "runs" / r["run_id"] / "metadata.json").read_text())
        assert md["components"]["vessel"]["start"]["mass_scale"] == (0.8 if r["plant.vessel"] == "strong_light"
                                                                     else 1.0)
        assert md["components"]["controller"]["start"]["T_x"] == 15.0          # never told
    on_disk = csv_rows(res.out_dir)
    assert [json.loads(r[sweep.PLANT_DELAYS]) for r in on_disk] == [json.loads(r[sweep.PLANT_DELAYS])
                                                                     for r in res.rows]


def test_failing_runs_are_recorded_and_others_go_on(failing_sweep):
    res = failing_sweep
    status = {(r["environment.disturbance"], r["vessel.x0"]): r for r in res.rows}
    assert status[("svd", -10.0)]["status"] == "ok"
    assert status[("svd", -10.0)]["error"] == ""
    assert status[("svd", 5000.0)]["status"] == "DivergenceError"
    assert "diverged" in status[("svd", 5000.0)]["error"]
    for x0 in (-10.0, 5000.0):
        assert status[("bogus", x0)]["status"] == "FMUError"
        assert "environment" in status[("bogus", x0)]["error"]
    assert [r["status"] for r in csv_rows(res.out_dir)] == [r["status"] for r in res.rows]
    assert res.figure is None                                   # no wind sweep, no capability plot
    assert len(res.failed) == 3


def test_resume_runs_only_missing_and_failed(wind_sweep, failing_sweep, client, tmp_path):
    # a sweep that was interrupted: two of its four rows are missing
    out = tmp_path / "wind"
    shutil.copytree(wind_sweep.out_dir, out)
    rows = csv_rows(out)
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows([rows[0], rows[2]])
    res = sweep.run_sweep(SYSTEM, WIND, out, stop_time=STOP, client=client, resume=True, progress=False)
    assert sorted(res.executed) == sorted([rows[1]["run_id"], rows[3]["run_id"]])
    again = csv_rows(out)
    assert [r["run_id"] for r in again] == [r["run_id"] for r in rows]          # sweep order restored
    for old, new in zip(rows, again):
        assert new["status"] == "ok" and new["x.IAE"] == old["x.IAE"]
        kept = old["run_id"] in (rows[0]["run_id"], rows[2]["run_id"])
        assert (new["finished_at"] == old["finished_at"]) == kept              # kept rows not re-run
    # failed runs are run again, the ok one is kept
    out = tmp_path / "failing"
    shutil.copytree(failing_sweep.out_dir, out)
    before = {r["run_id"]: r for r in csv_rows(out)}
    res = sweep.run_sweep(SYSTEM, FAILING, out, stop_time=5.0, client=client, resume=True, progress=False)
    assert sorted(res.executed) == sorted(k for k, r in before.items() if r["status"] != "ok")
    after = {r["run_id"]: r for r in csv_rows(out)}
    ok = next(k for k, r in before.items() if r["status"] == "ok")
    assert after[ok]["finished_at"] == before[ok]["finished_at"]
    assert [r["status"] for r in after.values()] == [r["status"] for r in before.values()]
    # nothing left to do: no run at all
    res = sweep.run_sweep(SYSTEM, WIND, tmp_path / "wind", stop_time=STOP, client=client, resume=True,
                          progress=False)
    assert res.executed == [] and len(res.rows) == 4


def test_existing_sweep_is_protected(wind_sweep, client):
    with pytest.raises(SystemFileError, match="--resume"):
        sweep.run_sweep(SYSTEM, WIND, wind_sweep.out_dir, stop_time=STOP, client=client, progress=False)
    with pytest.raises(SystemFileError, match="another sweep"):
        sweep.run_sweep(SYSTEM, ["environment.wind_speed=5,10", WIND[1]], wind_sweep.out_dir,
                        stop_time=STOP, client=client, resume=True, progress=False)
    with pytest.raises(SystemFileError, match="another sweep"):
        sweep.run_sweep(SYSTEM, WIND, wind_sweep.out_dir, stop_time=30.0, client=client, resume=True,
                        progress=False)
    with pytest.raises(SystemFileError, match="not a component"):
        sweep.run_sweep(SYSTEM, ["ship.x0=1,2"], wind_sweep.out_dir, client=client, progress=False)


def test_cli_on_existing_scheduler(client, tmp_path):
    """The command line against a running cluster (--scheduler), then --resume from sweep.json alone."""
    address = client.scheduler.address
    out = tmp_path / "cli"
    cmd = [sys.executable, str(ROOT / "orchestration" / "sweep.py"), "--system", SYSTEM, "--stop-time", "5",
           "--vary", "environment.wind_speed=5,15", "--set", "vessel.y0=0", "--scheduler", address,
           "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "2 runs (2 run now, 0 kept), 2 ok, 0 failed" in p.stdout
    assert "2/2 runs" in p.stderr                                          # the progress bar
    rows = csv_rows(out)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert float(rows[0]["y.max_excursion"]) < 1.0                          # --set vessel.y0=0 applied
    spec = json.loads((out / "sweep.json").read_text())
    assert spec["set"] == {"vessel.y0": 0.0} and spec["experiment"]["stop_time"] == 5.0
    p = subprocess.run([sys.executable, str(ROOT / "orchestration" / "sweep.py"), "--resume", "--out", str(out),
                        "--scheduler", address], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "2 runs (0 run now, 2 kept)" in p.stdout
    p = subprocess.run(cmd[:-2] + ["--out", str(tmp_path / "bad"), "--vary", "environment.wind_speed=1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and "twice" in p.stderr
