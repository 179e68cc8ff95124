"""Fixtures of the FMU conformance suite (``python -m pytest tests/conformance``).

* ``built``: the four FMUs, built when missing or stale (``orchestration.build.ensure_fmus``, in a
  subprocess) into ``build/fmus`` or ``$DPCOSIM_FMU_DIR``;
* ``name`` / ``fmu``: every test taking them runs once per FMU; ``fmu`` is the FMU extracted once
  per session (``fmiharness.Unzipped``);
* ``instance``: factory of FMU instances (logging on) that are all freed at teardown;
* ``driver``: runs a scenario of ``driver.py`` in a child interpreter (for what could crash) and
  returns its JSON result; a crash fails the test with the return code and stderr.

pythonfmu FMUs run inside the loading interpreter: each instantiation puts the FMU's resources
folder at the front of ``sys.path``. The autouse fixture below takes those entries out again after
every test, so that the suite leaves the other tests' imports alone.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import pythonfmu  # noqa: E402,F401  (the installed one first: the FMUs bundle a copy of it)

from .fmiharness import Instance, Unzipped  # noqa: E402

NAMES = ("vessel", "environment", "controller_bcfaa", "controller_pid", "thrusters")
DRIVER = HERE / "driver.py"


@pytest.fixture(autouse=True)
def _restore_sys_path():
    saved = list(sys.path)
    yield
    sys.path[:] = saved


@pytest.fixture(scope="session")
def built(fmus):
    """{name: Path of the .fmu}, up to date with the sources (the ``fmus`` fixture of tests/conftest.py)."""
    return fmus


@pytest.fixture(scope="session")
def unzipped(built, tmp_path_factory):
    return {n: Unzipped(p, tmp_path_factory.mktemp(f"conf_{n}")) for n, p in built.items()}


@pytest.fixture(params=NAMES)
def name(request):
    return request.param


@pytest.fixture
def fmu(name, unzipped):
    return unzipped[name]


@pytest.fixture
def instance():
    """``instance(unzipped, name=..., logging_on=True)`` -> Instance; all freed at teardown."""
    made = []

    def make(u, name="conformance", logging_on=True):
        inst = Instance(u, name=name, logging_on=logging_on)
        made.append(inst)
        return inst

    yield make
    for inst in made:
        if not inst.freed:
            try:
                inst.fmu.terminate()
            except Exception:
                pass
            inst.fmu.freeInstance()
            inst.freed = True


def run_driver(scenario, timeout=120, **args):
    """Run ``driver.py scenario`` in a child interpreter; (returncode, JSON result or None, stderr)."""
    proc = subprocess.run([sys.executable, str(DRIVER), scenario, json.dumps(args)],
                          capture_output=True, text=True, timeout=timeout, cwd=str(HERE))
    result = None
    lines = proc.stdout.strip().splitlines()
    if proc.returncode == 0 and lines:
        result = json.loads(lines[-1])
    return proc.returncode, result, proc.stderr


@pytest.fixture(scope="session")
def driver():
    """``driver(scenario, **args)`` -> JSON result; fails the test if the child crashed."""
    cache = {}

    def call(scenario, **args):
        key = (scenario, json.dumps(args, sort_keys=True))
        if key not in cache:
            cache[key] = run_driver(scenario, **args)
        code, result, stderr = cache[key]
        if code != 0:
            how = f"killed by signal {-code}" if code < 0 else f"exit status {code}"
            pytest.fail(f"driver {scenario} {args}: child process {how}\n{stderr[-3000:]}")
        return result

    return call
