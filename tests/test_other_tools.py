"""Our FMUs and exported systems in other FMI tools: libcosim (libcosimpy), ecos (ecospy), a C host.

* Every FMU loads and steps in libcosimpy and in ecospy, with the same numbers as in FMPy.
* The exported ``bcfaa_svd`` (SSP and OSP) runs in libcosimpy and ecospy and matches our master at every
  communication point under the exact timing relation of docs/other-tools.md: both engines read an
  FMU's outputs right after its doStep and transfer them to the next step, so they equal
  ``SampledJacobiMaster`` (our Jacobi master with every feedthrough hop lagged one step). Nothing is
  a tolerance for timing: the vessel state must agree to 1e-6 (it agrees to ~1e-11), the other
  columns to 1e-9 of their range.
* A plain C host runs a pythonfmu FMU with ``LD_PRELOAD`` of libpython and ``PYTHONPATH``.

The stop time is 40 s: the uncompensated bcfaa_svd diverges later, and the comparison is against our
master at the same stop time, so it holds whether or not the system is stable.
"""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

from orchestration import export
from orchestration import system as system_mod

libcosimpy = pytest.importorskip("libcosimpy", reason="pip install libcosimpy (test extra)")
ecospy = pytest.importorskip("ecospy", reason="pip install ecospy (test extra; needs libtbb12)")

from libcosimpy.CosimEnums import CosimVariableType  # noqa: E402
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

STOP = 40.0
H = 0.1
N = int(round(STOP / H))
STATE = ["vessel.x", "vessel.y", "vessel.psi", "vessel.u", "vessel.v", "vessel.r"]
OUTPUTS = ["environment.tau_env_x", "environment.tau_env_y", "environment.tau_env_n",
           "controller.tau_x", "controller.tau_y", "controller.tau_n"]
DELIVERED = ["vessel.tau_x", "vessel.tau_y", "vessel.tau_n"]   # thrust as received by the hull

log_output_level(CosimLogLevel.WARNING)
ecospy.EcosLib.set_log_level("warn")

# Per FMU: constant inputs / parameters set before initialisation, and a few outputs to compare.
CASES = {
    "vessel": ({"tau_x": 1.0e6, "tau_y": -5.0e5, "tau_n": 2.0e7, "tau_env_x": 1.0e5}, ["x", "y", "psi", "r"]),
    "environment": ({"x": 1.0, "y": 2.0, "psi": 0.3, "u": 0.5, "v": 0.1, "r": 0.01},
                    ["tau_env_x", "tau_env_y", "tau_env_n"]),
    "controller_bcfaa": ({"x": -10.0, "y": -5.0, "psi": -0.17, "u": 0.1, "tau_env_x": 1.0e5},
                         ["tau_x", "tau_y", "tau_n"]),
    "controller_pid": ({"x": -10.0, "y": -5.0, "psi": -0.17, "u": 0.1}, ["tau_x", "tau_y", "tau_n"]),
    "delay_line": ({"in_1": 1.5, "in_2": -2.0, "steps_1": 3, "steps_2": 1}, ["out_1", "out_2", "out_3"]),
    # a command beyond the thrusters' capability: allocation, lag and rate limits all at work
    "thrusters": ({"tau_c_x": 6.0e6, "tau_c_y": 1.0e6, "tau_c_n": 5.0e7, "azimuth_rate": 0.1},
                  ["tau_x", "tau_y", "tau_n", "thrust_1", "azimuth_3", "power", "saturated"]),
}
STEPS = 10


def _fmpy_reference(slave, name):
    start, outs = CASES[name]
    s = slave(name, start)
    rows = [s.get(*outs)]
    for k in range(STEPS):
        s.step(k * H, H)
        rows.append(s.get(*outs))
    return np.array(rows)


def _rows_close(a, b, what, rtol=1e-12):
    scale = np.maximum(1.0, np.abs(b).max(axis=0))
    err = np.abs(a - b).max(axis=0) / scale
    assert np.all(err <= rtol), f"{what}: relative differences {err}"


# ---- every FMU in both engines ---------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_fmu_loads_and_steps_in_libcosim(fmus, slave, name):
    start, outs = CASES[name]
    ex = CosimExecution.from_step_size(int(round(H * 1e9)))
    i = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmus[name]), instance_name=name))
    assert i >= 0, f"libcosim could not load {fmus[name]}"
    variables = {v.name.decode(): v for v in ex.slave_variables(i)}
    for var, value in start.items():
        v = variables[var]
        if CosimVariableType(v.type) == CosimVariableType.INTEGER:
            assert ex.integer_initial_value(i, v.reference, int(value))
        else:
            assert ex.real_initial_value(i, v.reference, float(value))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    rows = []
    for _ in range(STEPS):
        assert ex.step(1), f"{name}: libcosim step failed"
        rows.append(obs.last_real_values(i, [variables[o].reference for o in outs]))
    assert ex.status().current_time == STEPS * int(round(H * 1e9))
    _rows_close(np.array(rows), _fmpy_reference(slave, name)[1:], f"{name} libcosim vs FMPy")


@pytest.mark.parametrize("name", list(CASES))
def test_fmu_loads_and_steps_in_ecos(fmus, slave, name):
    start, outs = CASES[name]
    structure = ecospy.EcosSimulationStructure()
    structure.add_model(name, str(fmus[name]))
    structure.add_parameter_set("start", {f"{name}::{k}": v for k, v in start.items()})
    with ecospy.EcosSimulation(structure=structure, step_size=H) as sim:
        sim.init(parameter_set="start")
        rows = [[sim.get_real(f"{name}::{o}") for o in outs]]
        for _ in range(STEPS):
            sim.step(1)
            rows.append([sim.get_real(f"{name}::{o}") for o in outs])
        assert sim.get_time() == pytest.approx(STEPS * H, abs=1e-12)
        sim.terminate()
    _rows_close(np.array(rows), _fmpy_reference(slave, name), f"{name} ecos vs FMPy")


def test_delay_line_case_is_exact(fmus, slave):
    """Sanity of the case above: out_1 is 1.5 from t_3 on (3 steps), out_2 -2 from t_1, 0 before."""
    ref = _fmpy_reference(slave, "delay_line")
    assert ref[:3, 0].tolist() == [0.0, 0.0, 0.0] and ref[3:, 0].tolist() == [1.5] * (STEPS - 2)
    assert ref[0, 1] == 0.0 and ref[1:, 1].tolist() == [-2.0] * STEPS


# ---- the exported bcfaa_svd ---------------------------------------------------------------------
def _columns(columns, rows, names):
    return np.column_stack([rows[:, columns.index(n)] for n in names])


@pytest.fixture(scope="module")
def exported(fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    ssp, p = export.export_system("bcfaa_svd", "ssp", out, stop_time=STOP)
    osp, _ = export.export_system("bcfaa_svd", "osp", out / "osp", stop_time=STOP)
    return ssp, osp, p


@pytest.fixture(scope="module")
def reference(fmus):
    """Our master on bcfaa_svd at the same stop time: plain Jacobi and the engines' timing."""
    system = system_mod.with_overrides(system_mod.load("bcfaa_svd"), stop_time=STOP)
    plain = export.run_reference(system, fmus, sampled=False)
    cols, rows, master = export.run_reference(system, fmus, sampled=True)
    post = np.array([np.concatenate([d["environment"], d["controller"]]) for d in master.post_set])
    return {"plain": plain[:2], "sampled": (cols, rows), "post_set": post}


def _libcosim_series(execution, names, n):
    """Every communication point t_0..t_n of ``names`` ('comp.var') from a libcosim execution."""
    idx = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs = {}
    for comp, i in idx.items():
        for v in execution.slave_variables(i):
            refs[f"{comp}.{v.name.decode()}"] = (i, v.reference)
    obs = CosimObserver.create_time_series()
    execution.add_observer(obs)
    for name in names:
        assert obs.start_time_series(*refs[name], CosimVariableType.REAL)
    assert execution.step(n), "libcosim step failed"
    out = np.empty((n + 1, len(names)))
    for j, name in enumerate(names):
        # libcosimpy 0.0.6 drops as many trailing samples as there are step numbers 0: read t_0..t_(n-1)
        # from step 0 (exactly one zero), then t_n on its own.
        times, steps, values = obs.time_series_real_samples(*refs[name], from_step=0, sample_count=n + 1)
        assert list(steps) == list(range(n)), f"{name}: steps {steps[:3]}..."
        out[:n, j] = values
        _, steps, values = obs.time_series_real_samples(*refs[name], from_step=n, sample_count=1)
        assert list(steps) == [n]
        out[n, j] = values[0]
    return out


def _ecos_series(ssp, names, n):
    with ecospy.EcosSimulation(step_size=H, ssp_path=str(ssp)) as sim:
        sim.init(parameter_set=export.PARAMETER_SET)
        ids = [name.replace(".", "::", 1) for name in names]
        rows = [[sim.get_real(i) for i in ids]]
        for _ in range(n):
            sim.step(1)
            rows.append([sim.get_real(i) for i in ids])
        sim.terminate()
    return np.array(rows)


def _check_state(engine, ref, what):
    err = np.abs(engine - ref).max(axis=0)
    assert np.all(err <= 1e-6), f"{what}: vessel state differs by {dict(zip(STATE, err))}"
    return err.max()


def _check_scaled(engine, ref, names, what):
    scale = np.maximum(1.0, np.abs(ref).max(axis=0))
    err = np.abs(engine - ref).max(axis=0) / scale
    assert np.all(err <= 1e-9), f"{what}: relative differences {dict(zip(names, err))}"


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
def test_exported_bcfaa_svd_in_libcosim_matches_master(exported, reference, fmt):
    ssp, osp, _ = exported
    ex = (CosimExecution.from_ssp_file(str(ssp)) if fmt == "ssp"
          else CosimExecution.from_osp_config_file(str(osp)))
    names = STATE + OUTPUTS + DELIVERED
    lc = _libcosim_series(ex, names, N)
    cols, rows = reference["sampled"]
    ref = _columns(cols, rows, names)
    assert ref.shape == lc.shape == (N + 1, len(names))
    # rows t_k, k = 0..N: vessel state and every output at t_k exactly as SampledJacobiMaster ...
    _check_state(lc[:, :6], ref[:, :6], f"libcosim ({fmt})")
    _check_scaled(lc[:, 6:12], ref[:, 6:12], OUTPUTS, f"libcosim ({fmt}) outputs")
    # ... and an input reads back the value the FMU was stepped with over [t_(k-1), t_k)
    # (libcosim observes after the step, before it sets the next input); at t_0 the initial one.
    _check_scaled(lc[1:, 12:], ref[:-1, 12:], DELIVERED, f"libcosim ({fmt}) delivered thrust")
    _check_scaled(lc[:1, 12:], ref[:1, 12:], DELIVERED, f"libcosim ({fmt}) delivered thrust at t_0")


def test_exported_bcfaa_svd_in_ecos_matches_master(exported, reference):
    ssp, _, _ = exported
    names = STATE + OUTPUTS + DELIVERED
    ec = _ecos_series(ssp, names, N)
    cols, rows = reference["sampled"]
    ref = _columns(cols, rows, names)
    assert ec.shape == ref.shape
    _check_state(ec[:, :6], ref[:, :6], "ecos")
    # ecos sets the transferred inputs and reads the outputs again after each step: its outputs
    # at t_k are SampledJacobiMaster's re-read after the inputs of t_k are set; its inputs at t_k
    # are those of the step from t_k.
    _check_scaled(ec[:, 6:12], reference["post_set"], OUTPUTS, "ecos outputs")
    _check_scaled(ec[:, 12:], ref[:, 12:], DELIVERED, "ecos delivered thrust")


def test_engines_and_resolved_master_agree_only_up_to_the_first_step(exported, reference):
    """The documented relation is not a tolerance: against the plain (resolved) Jacobi master the
    engines agree exactly at t_0 and t_1 (the first step has the same inputs) and differ from t_2 on,
    by far more than 1e-6 on this diverging system."""
    cols, rows = reference["plain"]
    plain = _columns(cols, rows, STATE)
    sampled = _columns(*reference["sampled"], STATE)
    assert np.array_equal(plain[:2], sampled[:2])
    assert np.abs(plain[2:] - sampled[2:]).max() > 1e-3


def test_our_master_on_the_exported_topology_reproduces_its_own_delays(exported, reference, fmus):
    """The delay_line FMU is exact under our master's timing too: the exported topology (delay line
    as an FMU, no connection delays) gives our master's bcfaa_svd run bit for bit."""
    _, _, p = exported
    cols, rows, _ = export.run_reference(export.exported_system(p), fmus, sampled=False)
    pcols, prows = reference["plain"]
    names = STATE + OUTPUTS
    assert np.array_equal(_columns(cols, rows, names), _columns(pcols, prows, names))
    delivered = _columns(pcols, prows, DELIVERED)
    from_line = _columns(cols, rows, ["thrust_delay.out_1", "thrust_delay.out_2", "thrust_delay.out_3"])
    assert np.array_equal(delivered, from_line)


def test_exported_system_with_thrusters_in_both_engines(fmus, tmp_path):
    """pid_svd_thrusters (controller -> delay line -> thrusters -> vessel) exported as SSP runs in
    libcosim and ecos as SampledJacobiMaster says (issue 12): vessel state to 1e-6 m (measured
    1.4e-9 m in libcosim, 0 in ecos), the thrusters' outputs to 1e-9 of their range in ecos and 1e-7
    in libcosim (measured 8e-9: libcosim's state differs from ours by ~1e-9 m already, see above,
    and the allocation passes it on)."""
    ssp, _ = export.export_system("pid_svd_thrusters", "ssp", tmp_path, stop_time=STOP)
    system = system_mod.with_overrides(system_mod.load("pid_svd_thrusters"), stop_time=STOP)
    cols, rows, _ = export.run_reference(system, fmus, sampled=True)
    names = STATE + ["thrusters.tau_x", "thrusters.tau_y", "thrusters.tau_n", "thrusters.power"]
    ref = _columns(cols, rows, names)
    assert np.abs(ref[:, 6]).max() > 1e6                  # the thrusters do work in these 40 s
    for engine, series, rtol in (
            ("libcosim", _libcosim_series(CosimExecution.from_ssp_file(str(ssp)), names, N), 1e-7),
            ("ecos", _ecos_series(ssp, names, N), 1e-9)):
        _check_state(series[:, :6], ref[:, :6], f"{engine} with thrusters")
        _rows_close(series[:, 6:], ref[:, 6:], f"{engine} thrusters outputs", rtol=rtol)


# ---- a C host ----------------------------------------------------------------------------------
C_HOST = r"""/* A minimal FMI 2.0 co-simulation host in C: dlopen, instantiate, initialise, step, print.
 * usage: host UNZIPDIR MODEL_IDENTIFIER GUID STEPS STEP_SIZE IN_VR IN_VALUE OUT_VR...
 * Build: cc -O2 -o host host.c -ldl                                                            */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, int);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, const char *name, int status, const char *cat, const char *msg, ...) {
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s %d] ", name, status);
    vfprintf(stderr, msg, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) { fprintf(stderr, "missing %s\n", name); exit(2); }
    return f;
}

int main(int argc, char **argv) {
    if (argc < 9) { fprintf(stderr, "usage: %s DIR ID GUID STEPS H IN_VR IN_VALUE OUT_VR...\n", argv[0]); return 2; }
    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(resources, sizeof resources, "file://%s/resources", argv[1]);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    fmi2Component (*instantiate)(const char *, int, const char *, const char *,
                                 const fmi2CallbackFunctions *, int, int) = sym(lib, "fmi2Instantiate");
    int (*setup)(fmi2Component, int, double, double, int, double) = sym(lib, "fmi2SetupExperiment");
    int (*enter)(fmi2Component) = sym(lib, "fmi2EnterInitializationMode");
    int (*exit_init)(fmi2Component) = sym(lib, "fmi2ExitInitializationMode");
    int (*set)(fmi2Component, const fmi2ValueReference *, size_t, const double *) = sym(lib, "fmi2SetReal");
    int (*get)(fmi2Component, const fmi2ValueReference *, size_t, double *) = sym(lib, "fmi2GetReal");
    int (*step)(fmi2Component, double, double, int) = sym(lib, "fmi2DoStep");
    int (*terminate)(fmi2Component) = sym(lib, "fmi2Terminate");
    void (*free_instance)(fmi2Component) = sym(lib, "fmi2FreeInstance");

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("c_host", 1 /* co-simulation */, argv[3], resources, &cb, 0, 0);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    fmi2ValueReference in_vr = (fmi2ValueReference)atoi(argv[6]);
    double in_value = atof(argv[7]);
    int n_out = argc - 8 < 64 ? argc - 8 : 64;
    fmi2ValueReference out_vr[64];
    double out[64];
    for (int i = 0; i < n_out; i++) out_vr[i] = (fmi2ValueReference)atoi(argv[8 + i]);
    if (setup(c, 0, 0.0, 0.0, 0, 0.0) || enter(c) || set(c, &in_vr, 1, &in_value) || exit_init(c)) {
        fprintf(stderr, "initialisation failed\n");
        return 1;
    }
    for (int k = 0; k <= steps; k++) {
        if (get(c, out_vr, n_out, out)) { fprintf(stderr, "fmi2GetReal failed\n"); return 1; }
        printf("%.17g", k * h);
        for (int i = 0; i < n_out; i++) printf(" %.17g", out[i]);
        printf("\n");
        if (k < steps && step(c, k * h, h, 1)) { fprintf(stderr, "fmi2DoStep failed at step %d\n", k); return 1; }
    }
    terminate(c);
    free_instance(c);
    /* A normal exit through exit()'s handlers: with pythonfmu 0.7.0's shipped binary its ELF
     * finaliser wrote into the interpreter guard freed by the C++ static destructors (SIGABRT
     * after a correct run); our build makes the finaliser return (orchestration/pythonfmu_patch.py),
     * and the static destructor finalises the interpreter this host's FMU started. */
    return 0;
}
"""


def libpython():
    """The shared libpython of this interpreter, or None (a static build cannot be preloaded)."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    path = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")
    return path if path.exists() else None


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.skipif(libpython() is None, reason="this Python has no shared libpython")
def test_c_host_runs_an_fmu_with_ld_preload(fmus, fmu_dirs, tmp_path, slave):
    src = tmp_path / "host.c"
    src.write_text(C_HOST)
    exe = tmp_path / "host"
    subprocess.run(["cc", "-O2", "-o", str(exe), str(src), "-ldl"], check=True)
    md, unzipdir = fmu_dirs["vessel"]
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [str(exe), unzipdir, md.coSimulation.modelIdentifier, md.guid, "5", str(H),
            str(vr["tau_x"]), "1e6", str(vr["x"]), str(vr["y"])]
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    bare = subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)
    assert bare.returncode != 0 and "undefined symbol" in bare.stderr, bare.stderr
    paths = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    env.update(LD_PRELOAD=str(libpython()), PYTHONPATH=os.pathsep.join(dict.fromkeys(paths)))
    run = subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    got = np.array([[float(x) for x in line.split()] for line in run.stdout.splitlines()])
    s = slave("vessel", {"tau_x": 1e6})
    want = [s.get("x", "y")]
    for k in range(5):
        s.step(k * H, H)
        want.append(s.get("x", "y"))
    assert np.array_equal(got[:, 1:], np.array(want)), (got, want)
    assert got[:, 0].tolist() == pytest.approx([k * H for k in range(6)])


def ecos_cli():
    """ecospy's bundled ``ecos`` executable (a C++ host), or None."""
    import importlib.util

    exe = Path(importlib.util.find_spec("ecospy").origin).parent / "binaries" / "ecos"
    return exe if exe.is_file() else None


@pytest.mark.skipif(ecos_cli() is None, reason="ecospy ships no ecos executable here")
@pytest.mark.skipif(libpython() is None, reason="this Python has no shared libpython")
def test_ecos_cli_runs_the_exported_ssp_with_ld_preload(exported, reference, tmp_path):
    exe = ecos_cli()
    if not os.access(exe, os.X_OK):
        pytest.skip(f"{exe} is not executable: .ci/run does chmod +x")
    ssp, _, _ = exported
    paths = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    env.update(LD_PRELOAD=str(libpython()), PYTHONPATH=os.pathsep.join(dict.fromkeys(paths)))
    run = subprocess.run([str(exe), "simulate", "--path", str(ssp), "--stepSize", str(H), "--stopTime", str(STOP),
                          "--parameterSet", export.PARAMETER_SET, "--noParallel", "-l", "warn"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    lines = (tmp_path / f"{ssp.stem}.csv").read_text().splitlines()
    header = [h.strip() for h in lines[0].split(",")]
    cells = [line.split(",") for line in lines[1:]]
    # ecos 0.7.2's CLI writes rows t_0 .. t_(N-1): none for the stop time itself
    assert len(cells) == N
    times = np.array([float(c[header.index("time")]) for c in cells])
    assert np.abs(times - H * np.arange(N)).max() < 1e-9
    cols, rows = reference["sampled"]
    rows = rows[:N]
    for name in ("vessel.x", "vessel.y", "vessel.psi"):
        j = header.index(name.replace(".", "::") + "[REAL]")
        got = np.array([float(c[j]) for c in cells])
        # the CSV has 6 decimals: the state agrees to their rounding (and to 1e-11 in ecospy)
        assert np.abs(got - rows[:, cols.index(name)]).max() <= 5.1e-7, name
