"""The floor of one FMI call into a pythonfmu FMU: ``python benchmarks/fmi_floor.py``.

What a co-simulation step cannot go below however lean the master is: the cost of one getReal (1
variable), setReal (6 variables) and doStep into a pythonfmu 0.7.0 FMU, in microseconds per call,
through

* FMPy's ``FMU2Slave`` methods (a ctypes array built from a list on every call, the result copied
  to a list, the status checked by FMPy);
* raw ctypes on the same function pointers with the value-reference and value arrays allocated
  once (what ``orchestration.fmu.Slave`` does);

for two FMUs:

* ``floor``: a minimal pythonfmu slave built here (6 Real inputs, 1 Real output, a doStep that
  returns True, pythonfmu's own getters and setters): the cost of the C++ bridge and of pythonfmu;
* ``vessel``: the project's vessel FMU (fmus/common/fmu_base.DPSlave with its validation; its
  doStep is the RK4 work, 10 substeps, so only getReal / setReal are its floor).

``fmi2GetTypesPlatform`` (a C function returning a constant, no Python behind it) gives the cost of
a bare ctypes call. Each figure is the minimum over ``--repeat`` runs of ``--number`` calls.
"""

import argparse
import ctypes
import shutil
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from orchestration.pythonfmu_patch import patch_fmu  # noqa: E402  (first: single-threaded BLAS)

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

FLOOR_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class FloorSlave(Fmi2Slave):
    """6 Real inputs, 1 Real output, nothing computed: the pythonfmu floor."""

    author = "fmi_floor"
    description = "floor benchmark"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in ("tau_x", "tau_y", "tau_n", "tau_env_x", "tau_env_y", "tau_env_n"):
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.x = 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''

INPUTS = ("tau_x", "tau_y", "tau_n", "tau_env_x", "tau_env_y", "tau_env_n")


def build_floor(out):
    from pythonfmu.builder import FmuBuilder

    script = Path(out) / "floor_slave.py"
    script.write_text(textwrap.dedent(FLOOR_SLAVE))
    fmu = FmuBuilder.build_FMU(script, dest=out)
    patch_fmu(fmu)  # like every FMU we build: pythonfmu 0.7.0 writes into freed memory at exit
    return fmu


def per_call(func, number, repeat):
    """Minimum over ``repeat`` runs of the mean cost of ``func()`` [us]."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            func()
        best = min(best, (time.perf_counter() - t) / number)
    return best * 1e6


def measure(path, number, repeat, with_step=True):
    md = read_model_description(str(path), validate=False)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipdir = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="floor")
    try:
        fmu.instantiate(loggingOn=False)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        out_vrs, in_vrs, values = [vr["x"]], [vr[n] for n in INPUTS], [0.0] * len(INPUTS)

        # raw ctypes: our own function pointers (dll[...] gives a fresh one: FMPy's keep their
        # argtypes), arrays allocated once
        dll = fmu.dll
        component = ctypes.c_void_p(fmu.component)
        get_real, set_real, do_step = dll["fmi2GetReal"], dll["fmi2SetReal"], dll["fmi2DoStep"]
        for f in (get_real, set_real, do_step):
            f.restype = ctypes.c_int
        c_out = (fmi2ValueReference * 1)(*out_vrs)
        c_in = (fmi2ValueReference * len(in_vrs))(*in_vrs)
        n_out, n_in = ctypes.c_size_t(1), ctypes.c_size_t(len(in_vrs))
        out_buf, in_buf = (fmi2Real * 1)(), (fmi2Real * len(in_vrs))(*values)
        platform = dll["fmi2GetTypesPlatform"]
        platform.restype = ctypes.c_char_p
        h = 0.1
        clock = {"t": 0.0}

        def fmpy_step():
            fmu.doStep(clock["t"], h)
            clock["t"] += h

        c_h, c_true = ctypes.c_double(h), ctypes.c_int(1)

        def raw_step():
            do_step(component, ctypes.c_double(clock["t"]), c_h, c_true)
            clock["t"] += h

        def raw_get():
            get_real(component, c_out, n_out, out_buf)
            return out_buf[:]

        def raw_set():
            in_buf[:] = values
            set_real(component, c_in, n_in, in_buf)

        figures = {
            "ctypes call, no FMU work (fmi2GetTypesPlatform)": per_call(platform, number, repeat),
            "getReal 1, FMPy FMU2Slave.getReal": per_call(lambda: fmu.getReal(out_vrs), number, repeat),
            "getReal 1, raw ctypes, arrays once": per_call(raw_get, number, repeat),
            "setReal 6, FMPy FMU2Slave.setReal": per_call(lambda: fmu.setReal(in_vrs, values), number, repeat),
            "setReal 6, raw ctypes, arrays once": per_call(raw_set, number, repeat),
        }
        if with_step:
            figures["doStep, FMPy FMU2Slave.doStep"] = per_call(fmpy_step, number, repeat)
            figures["doStep, raw ctypes"] = per_call(raw_step, number, repeat)
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
    return figures


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=20000, help="calls per run")
    ap.add_argument("--repeat", type=int, default=5, help="runs (the minimum is reported)")
    args = ap.parse_args(argv)
    from orchestration.build import ensure_fmus

    vessel = ensure_fmus(quiet=True)["vessel"]
    with tempfile.TemporaryDirectory(prefix="fmi_floor_") as tmp:
        floor = build_floor(tmp)
        results = {"floor (minimal pythonfmu slave)": measure(floor, args.number, args.repeat),
                   "vessel (DPSlave)": measure(vessel, args.number, args.repeat, with_step=False)}
    print(f"one FMI call into a pythonfmu FMU [us per call], min of {args.repeat} x {args.number} calls")
    for fmu, figures in results.items():
        print(f"  {fmu}:")
        for label, us in figures.items():
            print(f"    {label:52s} {us:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
