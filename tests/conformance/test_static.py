"""Static conformance: what other tools check before they run an FMU (SPEC section 8)."""

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from .conftest import NAMES


def fmutool_check(path):
    """``fmutool -input FMU -check`` (fmu-manipulation-toolbox): (return code, output lines)."""
    exe = Path(sys.executable).with_name("fmutool")
    cmd = [str(exe) if exe.exists() else "fmutool", "-input", str(path), "-check"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    return proc.returncode, (proc.stdout + proc.stderr).splitlines()


def test_fmpy_validate(built, name):
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(built[name]))
    assert problems == [], "\n".join(problems)


def test_fmutool_check(built, name):
    code, lines = fmutool_check(built[name])
    text = "\n".join(lines)
    assert code == 0, text
    # every line is "LEVEL    | message"; anything above INFO is a problem
    levels = [re.match(r"\s*([A-Z]+)\s*\|", line) for line in lines if line.strip()]
    bad = [line for line, m in zip([x for x in lines if x.strip()], levels) if not m or m.group(1) != "INFO"]
    assert not bad, text
    assert any("seems to be compliant with FMI-2.0" in line for line in lines), text
    assert any("No semantic error" in line for line in lines), text


def test_model_description_complete(fmu):
    """Units on every Real, a description on every variable, DefaultExperiment, ModelStructure."""
    md = fmu.md
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, f"{v.name} has no description"
        if v.type == "Real":
            assert v.unit in units, f"{v.name}: unit {v.unit!r} not in UnitDefinitions"
    ex = md.defaultExperiment
    assert ex is not None and ex.startTime is not None and ex.stopTime is not None and ex.stepSize
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [u.variable for u in md.outputs] == outputs
    assert {u.variable.name for u in md.initialUnknowns} == {v.name for v in outputs}
    for unknown in md.outputs:  # dependencies are declared, and only on inputs
        assert unknown.dependencies is not None, f"{unknown.variable.name}: dependencies undeclared"
        assert all(d.causality == "input" for d in unknown.dependencies)


def test_capabilities_declared(fmu):
    """The capabilities the other tests hold the FMU to (each one tested where it is declared)."""
    cs = fmu.md.coSimulation
    assert cs is not None and cs.modelIdentifier
    assert cs.canHandleVariableCommunicationStepSize   # test_stepping.py
    assert cs.canGetAndSetFMUstate                     # test_state.py
    assert cs.canSerializeFMUstate                     # test_state.py
    assert not cs.canBeInstantiatedOnlyOncePerProcess  # test_lifecycle.py: several at once
    assert cs.needsExecutionTool                       # honest: the binary embeds CPython


def _python_top_level(path):
    """Top-level Python modules/packages an FMU puts on sys.path (its resources folder)."""
    with zipfile.ZipFile(path) as z:
        names = set()
        for entry in z.namelist():
            parts = entry.split("/")
            if parts[0] != "resources" or len(parts) < 2:
                continue
            if len(parts) == 2 and parts[1].endswith(".py"):
                names.add(parts[1][:-3])
            elif len(parts) > 2 and parts[-1].endswith(".py"):
                names.add(parts[1])
        return names


def test_module_names_unique_across_fmus(built, name):
    """SPEC 8: all pythonfmu FMUs of a process share sys.modules; a name two FMUs both bring would
    make the second silently run the first one's code. Only pythonfmu itself is shared, and it is
    the same copy in every FMU."""
    mine = _python_top_level(built[name])
    assert f"dp_{name}" in mine and f"dp_{name}_lib" in mine
    for other in NAMES:
        if other == name:
            continue
        shared = mine & _python_top_level(built[other])
        assert shared == {"pythonfmu"}, f"{name} and {other} share {shared}"
    with zipfile.ZipFile(built[name]) as a:
        for other in NAMES:
            with zipfile.ZipFile(built[other]) as b:
                for entry in a.namelist():
                    if entry.startswith("resources/pythonfmu/"):
                        assert a.read(entry) == b.read(entry), f"{entry} differs from {other}'s"


@pytest.mark.parametrize("field", ["guid", "version"])
def test_identity_tracks_sources(built, name, field):
    """GUID and version derive from the source hash (a rebuilt FMU is a different FMU)."""
    import json

    from fmpy import read_model_description

    md = read_model_description(str(built[name]))
    with zipfile.ZipFile(built[name]) as z:
        info = json.loads(z.read("resources/build_info.json"))
    assert getattr(md, field) == info[field]
