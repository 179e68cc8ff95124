"""Shared fixtures of the test suite.

* ``paper``: the paper's numbers (eq. 42-45, Table 1, section 4) re-typed here from the paper, so
  that tests compare the code against the printed figures and not against the code's own constants.
* ``fmus``: the four FMUs, built (only when missing or stale) once per session by
  ``orchestration.build.ensure_fmus`` into ``build/fmus`` (override with ``DPCOSIM_FMU_DIR``).
* ``slave``: a factory that instantiates an FMU with ``fmpy.fmi2.FMU2Slave`` for step-by-step
  driving (setupExperiment, start values, initialisation) and frees every instance at teardown.

fmpy loads pythonfmu FMUs in-process: the slaves run inside this interpreter, on their private
copies of the model package (``dp_<name>_lib.dpcosim``), while the tests import ``dpcosim`` itself.
"""

import math
import os
import sys
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import orchestration  # noqa: E402,F401  (before numpy: single-threaded BLAS, as in the co-simulation tool)
import numpy as np  # noqa: E402
import pytest  # noqa: E402


# ---- the paper's figures, typed from the paper (not imported from dpcosim) ----------------------
PAPER = SimpleNamespace(
    # eq. 44
    M=np.array([
        [9.1948e7, 0.0, 0.0],
        [0.0, 9.1948e7, 9.6979e8],
        [0.0, 9.6979e8, 1.0724e11],
    ]),
    # eq. 45 (D23 = M23 as printed)
    D=np.array([
        [1.5073e6, 0.0, 0.0],
        [0.0, 8.1687e6, 9.6979e8],
        [0.0, 9.6979e8, 1.2568e11],
    ]),
    # section 4
    eta0=np.array([-10.0, -5.0, -10.0 * math.pi / 180.0]),
    T=np.array([15.0, 10.0, 12.0]),
    # eq. 8, eq. 14
    K1=np.array([0.1, 0.2, 0.3]),
    K2=1e8 * np.array([1.0, 1.0, 100.0]),
    # eq. 42 (no delay) and eq. 43 (delay)
    KP=np.array([6.5e5, 7.5e5, 6.5e8]),
    KI=np.array([1e1, 1e1, 10.1]),
    KD=np.array([3.5e6, 10.5e6, 7e9]),
    KP_delay=np.array([4.6e5, 14.2e5, 8.1e8]),
    KI_delay=np.array([10.0, 0.5, 0.4]),
    KD_delay=np.array([3.0e6, 7.4e6, 3.5e9]),
)


@pytest.fixture(scope="session")
def paper():
    return PAPER


def R_typed(psi):
    """Eq. 2, typed again for the tests."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---- FMUs ----------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def fmus():
    """Paths of the four built FMUs {name: Path}."""
    from orchestration.build import ensure_fmus

    out = Path(os.environ.get("DPCOSIM_FMU_DIR", ROOT / "build" / "fmus"))
    paths = ensure_fmus(out=out, quiet=True)
    for name, path in paths.items():
        assert path.is_file(), f"{name}: {path} was not built"
    return paths


@pytest.fixture(scope="session")
def fmu_dirs(fmus, tmp_path_factory):
    """Each FMU extracted once into a temporary folder {name: (model_description, unzip_dir)}."""
    from fmpy import extract, read_model_description

    out = {}
    for name, path in fmus.items():
        unzipdir = extract(str(path), unzipdir=str(tmp_path_factory.mktemp(f"fmu_{name}")))
        out[name] = (read_model_description(str(path)), unzipdir)
    return out


class Slave:
    """An initialised FMU2Slave with variables addressed by name."""

    def __init__(self, fmu, md):
        self.fmu = fmu
        self.md = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.time = 0.0

    def set(self, **values):
        names = list(values)
        self.fmu.setReal([self.vr[n] for n in names], [float(values[n]) for n in names])

    def get(self, *names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def step(self, t, h):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


@pytest.fixture
def slave(fmu_dirs):
    """Factory: ``slave(name, start_values={...})`` -> initialised :class:`Slave` (t0 = 0)."""
    from fmpy.fmi2 import FMU2Slave

    made = []

    def make(name, start_values=None, instance_name=None):
        md, unzipdir = fmu_dirs[name]
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                        modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=instance_name or f"test_{name}_{len(made)}")
        fmu.instantiate()
        made.append(fmu)
        s = Slave(fmu, md)
        types = {v.name: v.type for v in md.modelVariables}
        try:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            for key, value in (start_values or {}).items():
                kind = types[key]
                if kind == "String":
                    fmu.setString([s.vr[key]], [value])
                elif kind == "Integer":
                    fmu.setInteger([s.vr[key]], [int(value)])
                elif kind == "Boolean":
                    fmu.setBoolean([s.vr[key]], [bool(value)])
                else:
                    fmu.setReal([s.vr[key]], [float(value)])
            fmu.exitInitializationMode()
        except Exception:
            # pythonfmu 0.7.0 reports a Python exception as fmi2Fatal; FMI 2.0 then forbids any further
            # call to the instance, fmi2FreeInstance included (pythonfmu would release its Python
            # objects a second time and crash the interpreter at the next garbage collection).
            made.remove(fmu)
            raise
        return s

    yield make
    for fmu in made:
        try:
            fmu.terminate()
        except Exception:
            pass
        fmu.freeInstance()


@pytest.fixture(scope="module")
def client(fmus):
    """A Dask client on a 2-worker LocalCluster (worker processes), one per test module (sweeps,
    robustness maps)."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def pytest_terminal_summary(terminalreporter):
    """Which BLAS kernel and which dpcosim kernels the session ran (issue 27: the kernel tests say
    which path ran), printed above pytest's closing line, also with -q; only when the tests
    imported dpcosim.kernels."""
    if "dpcosim.kernels" in sys.modules:
        from kernel_paths import describe

        terminalreporter.write_line(f"dpcosim kernels: {describe(sys.modules['dpcosim.kernels'])}")


# ---- refusals at initialisation, each in a process of its own --------------------------------------
REFUSE_SCRIPT = """
import json, sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
unzipdir, start = sys.argv[1], json.loads(sys.argv[2])
md = read_model_description(unzipdir)
vr = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
log = []
def logger(env, inst, status, cat, msg):
    log.append([int(status), msg.decode()])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="refusal")
from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \
    fmi2CallbackFreeMemoryTYPE, calloc, free
callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(logger)
callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
fmu.instantiate(callbacks=callbacks, loggingOn=True)
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
for name, value in start.items():
    ref, kind = vr[name]
    {"String": fmu.setString, "Integer": fmu.setInteger, "Real": fmu.setReal,
     "Boolean": fmu.setBoolean}[kind]([ref], [int(value) if kind == "Integer" else value])
raised = None
try:
    fmu.exitInitializationMode()
except Exception as exc:
    raised = f"{type(exc).__name__}: {exc}"
print(json.dumps({"raised": raised, "log": log}))
sys.stdout.flush()
import os
os._exit(0)     # a fatal instance may not be freed (FMI 2.0), nor may the process tear it down
"""


@pytest.fixture
def refuse(fmu_dirs):
    """``refuse(name, start) -> (raised, log)``: the FMU instantiated (logging on), the start values
    set, exitInitializationMode called, in a process of its own: pythonfmu 0.7.0 reports a refusal
    as fmi2Fatal, after which its Python objects are unsafe; in the test process such an instance
    made a later refusal crash the interpreter (seen after the conformance suite) or lose its log.
    ``raised`` is the exception text (None: accepted), ``log`` a list of (status, message)."""
    import json
    import subprocess

    def run(name, start):
        _, unzipdir = fmu_dirs[name]
        proc = subprocess.run([sys.executable, "-c", REFUSE_SCRIPT, unzipdir, json.dumps(start)],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        return out["raised"], [tuple(x) for x in out["log"]]

    return run

