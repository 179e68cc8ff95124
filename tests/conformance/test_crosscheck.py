"""The FMI Cross-Check export (``orchestration/crosscheck.py``) and a re-simulation against it.

The export runs as a user would run it, in its own process; the tree is then checked with FMPy's
own cross-check validation (the rules' file set, CSV and _ref.opt checks) and every FMU is
simulated again with FMPy from its ``_in.csv`` and ``_ref.opt`` alone: the result must equal
``_ref.csv`` exactly, and pass the cross-check's band comparison.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from .conftest import ROOT

TOOL, VERSION = "pythonfmu", "0.7.0"


@pytest.fixture(scope="session")
def tree(built, tmp_path_factory):
    out = tmp_path_factory.mktemp("crosscheck")
    fmu_dir = next(iter(built.values())).parent
    proc = subprocess.run([sys.executable, str(ROOT / "orchestration" / "crosscheck.py"), "--out", str(out),
                           "--fmus", str(fmu_dir)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture
def model(tree, fmu):
    return tree / "fmus" / "2.0" / "cs" / "linux64" / TOOL / VERSION / fmu.md.modelName


def test_tree_validates_with_fmpy_cross_check_rules(tree, built):
    from fmpy.cross_check.validate_vendor_repo import validate_repo

    fmu_count, _, problems = validate_repo(str(tree))
    assert problems == []
    assert fmu_count == len(built)


def test_layout_and_files(model, fmu, built, name):
    m = fmu.md.modelName
    assert fmu.md.generationTool == f"PythonFMU {VERSION}"
    files = {p.name for p in model.iterdir()}
    expected = {f"{m}.fmu", f"{m}_ref.csv", f"{m}_ref.opt", "README.md"}
    if fmu.inputs:
        expected.add(f"{m}_in.csv")
    assert files == expected
    assert (model / f"{m}.fmu").read_bytes() == Path(built[name]).read_bytes()
    for p in model.iterdir():
        assert p.stat().st_size < (10e6 if p.suffix == ".fmu" else 1e6), p
    readme = (model / "README.md").read_text()
    assert fmu.md.guid in readme and "_in.csv" in readme


def test_files_follow_the_csv_rules(model, fmu):
    from fmpy.util import read_ref_opt_file

    m = fmu.md.modelName
    opt = read_ref_opt_file(str(model / f"{m}_ref.opt"))
    for suffix, names in (("_in.csv", fmu.inputs), ("_ref.csv", fmu.outputs)):
        lines = (model / f"{m}{suffix}").read_text().splitlines()
        assert lines[0] == ",".join(f'"{n}"' for n in ["time"] + names)  # quoted, time first
        data = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
        assert data[0, 0] == opt["StartTime"] and data[-1, 0] == opt["StopTime"]
        assert np.all(np.diff(data[:, 0]) > 0) and np.all(np.isfinite(data))
        assert len(data) <= 1000  # FMPy's cross-check flags more samples


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # fmpy.cross_check's scipy import
def test_resimulation_reproduces_the_reference(model, fmu):
    from fmpy import simulate_fmu
    from fmpy.util import read_csv, read_ref_opt_file

    m = fmu.md.modelName
    opt = read_ref_opt_file(str(model / f"{m}_ref.opt"))
    ref = read_csv(str(model / f"{m}_ref.csv"))
    signals = read_csv(str(model / f"{m}_in.csv")) if fmu.inputs else None
    result = simulate_fmu(str(model / f"{m}.fmu"), start_time=opt["StartTime"], stop_time=opt["StopTime"],
                          step_size=opt["StepSize"], output_interval=opt["StepSize"],
                          relative_tolerance=opt["RelTol"], input=signals, output=list(ref.dtype.names[1:]))
    assert len(result) == len(ref)
    for column in ref.dtype.names:
        assert np.array_equal(result[column], ref[column]), column
    try:  # the cross-check's own band comparison needs scipy, which is no dependency of ours
        import scipy  # noqa: F401
    except ImportError:
        return
    from fmpy.cross_check import validate_result

    assert validate_result(result, ref, opt["StartTime"], opt["StopTime"]) is None
