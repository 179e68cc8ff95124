"""Process exit with our FMUs loaded: pythonfmu 0.7.0's use-after-free and its mend.

pythonfmu 0.7.0's linux64 export library frees the control block of its static ``pyState``
shared_ptr in the C++ static destructors at exit, then writes into it from its
``__attribute__((destructor))`` hook (``finalizePythonInterpreter``). Depending on the heap layout
the host then aborts after all work is done ("corrupted double-linked list", signal 6: it took
down three conformance drivers in CI). ``orchestration/pythonfmu_patch.py`` makes the hook return
at once. Checked here against independent truth: the dynamic loader's address of the symbol
(not our ELF reader), byte-for-byte comparison with pythonfmu's shipped library, and valgrind's
memcheck on a real exit, with the shipped library as the control that shows the fault.
"""

import ctypes
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import pythonfmu

from .conftest import DRIVER, HERE, NAMES

SHIPPED = Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"
ENDBR64_RET = b"\xf3\x0f\x1e\xfa\xc3"
ENDBR64_PUSH_RBP = b"\xf3\x0f\x1e\xfa\x55"

linux_x86_64 = pytest.mark.skipif(not (sys.platform.startswith("linux") and os.uname().machine == "x86_64"),
                                  reason="the fix concerns the linux64 binary")


def _pythonfmu_member(z):
    """pythonfmu's linux64 binary in an FMU: under our loader (binaries/linux64/pythonfmu/) or alone."""
    names = [n for n in z.namelist() if n.startswith("binaries/linux64/") and n.endswith(".so")]
    below = [n for n in names if n.startswith("binaries/linux64/pythonfmu/")]
    return (below or names)[0]


def _linux_binary(fmu_path, dest):
    with zipfile.ZipFile(fmu_path) as z:
        member = _pythonfmu_member(z)
        dest.write_bytes(z.read(member))
    return member


def _code_at_symbol(lib_path, n=5):
    """First ``n`` bytes of finalizePythonInterpreter as the dynamic loader maps them."""
    lib = ctypes.CDLL(str(lib_path))  # no FMI call: loading runs no pythonfmu code
    return ctypes.string_at(ctypes.cast(lib.finalizePythonInterpreter, ctypes.c_void_p).value, n)


@linux_x86_64
def test_shipped_library_is_the_one_analysed():
    """The control: pythonfmu's own library starts the hook with endbr64; push %rbp."""
    assert _code_at_symbol(SHIPPED) == ENDBR64_PUSH_RBP


@linux_x86_64
@pytest.mark.parametrize("name", NAMES + ("delay_line",))
def test_unload_hook_returns_at_once_and_nothing_else_changed(built, name, tmp_path):
    lib = tmp_path / f"{name}.so"
    _linux_binary(built[name], lib)
    assert _code_at_symbol(lib) == ENDBR64_RET
    ours, shipped = lib.read_bytes(), SHIPPED.read_bytes()
    assert len(ours) == len(shipped)
    differing = [k for k in range(len(ours)) if ours[k] != shipped[k]]
    assert len(differing) == 1 and shipped[differing[0]] == 0x55 and ours[differing[0]] == 0xC3


def _valgrind_exit(fmu_path):
    """One life cycle (instantiate, 5 steps, free) and a normal exit, under valgrind memcheck."""
    args = json.dumps({"fmu": str(fmu_path), "n": 1})
    cmd = ["valgrind", "--error-limit=no", "--num-callers=8", sys.executable, str(DRIVER), "cycles", args]
    # numpy kernels (DPCOSIM_NUMBA=0): the check is about pythonfmu's unload hook, and numba's LLVM
    # under memcheck takes minutes (it exceeded the timeout on a loaded machine)
    # OpenBLAS's kernel pinned to Haswell (AVX2): valgrind emulates no AVX-512, so under
    # OPENBLAS_CORETYPE=SkylakeX (or on a CPU that selects it) the child died of SIGILL in dgesv
    # (exit -4, seen); the test is about freed memory at exit, not about the BLAS kernel
    env = {**os.environ, "PYTHONMALLOC": "malloc", "DPCOSIM_NUMBA": "0", "OPENBLAS_CORETYPE": "Haswell"}
    return subprocess.Popen(cmd, cwd=str(HERE), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _invalid_accesses_in_hook(stderr):
    """valgrind error records ('Invalid read/write ...') whose stack names the unload hook."""
    records = re.split(r"^==\d+== ?$", stderr, flags=re.M)  # records end with an empty valgrind line
    return [r for r in records if "Invalid " in r and "finalizePythonInterpreter" in r]


@linux_x86_64
@pytest.mark.skipif(shutil.which("valgrind") is None,
                    reason="valgrind not installed: `apt-get install valgrind` to run this test (.ci/run does)")
def test_exit_writes_no_freed_memory_under_valgrind(built, tmp_path):
    """Patched vessel FMU: no invalid access at exit. The same FMU with pythonfmu's shipped binary
    put back (the control, run side by side): valgrind reports the access into the freed block."""
    twin = tmp_path / "vessel_shipped.fmu"
    with zipfile.ZipFile(built["vessel"]) as src, zipfile.ZipFile(twin, "w") as dst:
        member = _pythonfmu_member(src)
        for info in src.infolist():
            data = src.read(info)
            if info.filename == member:
                data = SHIPPED.read_bytes()
            dst.writestr(info, data, compress_type=info.compress_type)
    runs = {"patched": _valgrind_exit(built["vessel"]), "shipped": _valgrind_exit(twin)}
    out = {k: p.communicate(timeout=300) for k, p in runs.items()}
    for k, p in runs.items():
        assert p.returncode == 0, f"{k}: exit status {p.returncode}\n{out[k][1][-2000:]}"
        assert json.loads(out[k][0].strip().splitlines()[-1])["identical"], k
    shipped_faults = _invalid_accesses_in_hook(out["shipped"][1])
    assert shipped_faults and "free'd" in shipped_faults[0]
    assert _invalid_accesses_in_hook(out["patched"][1]) == []


# ---- the build step's refusals: nothing unknown is patched, nothing unmended passes ---------------
def test_patch_refuses_what_it_was_not_analysed_on(tmp_path):
    from orchestration.errors import BuildError
    from orchestration.pythonfmu_patch import patch_fmu, patch_library

    shipped = SHIPPED.read_bytes()
    patched = patch_library(shipped)
    assert patch_library(patched) == patched                       # idempotent
    assert sum(a != b for a, b in zip(shipped, patched)) == 1
    for bad, what in ((b"not an ELF file", "unknown pythonfmu export library"),
                      (shipped[:100], "unknown pythonfmu export library"),
                      (shipped[:-1] + bytes([shipped[-1] ^ 1]), "unknown pythonfmu export library")):
        with pytest.raises(BuildError, match=what):
            patch_library(bad, where="lib.so")
    empty = tmp_path / "no_linux.fmu"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr("binaries/win64/x.dll", b"MZ")
    with pytest.raises(BuildError, match="no binaries/linux64"):
        patch_fmu(empty)
