"""Build the DP FMUs with pythonfmu: ``python orchestration/build.py [--out DIR] [--force]``.

Each FMU is built from its slave script in ``fmus/<name>/`` plus a private copy of the pure model
package ``dpcosim`` and of ``fmus/common/*.py`` (the shared slave bases), bundled under a package name of its own
(``dp_<name>_lib``): all pythonfmu FMUs of a process share one interpreter and one ``sys.modules``,
so two FMUs importing the same module name would silently run one copy (SPEC section 8).

Only what changed is rebuilt: the SHA-256 of an FMU's sources (slave, common base, dpcosim,
pythonfmu version, the binary fix) is written into the FMU (``resources/build_info.json``, also its
GUID and version) and compared before building.

After pythonfmu has built an FMU, its linux64 binary gets the fix of ``orchestration/pythonfmu_patch.py``
(pythonfmu 0.7.0 writes into freed memory when the process exits).
"""

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FMU_SRC = ROOT / "fmus"
DEFAULT_OUT = ROOT / "build" / "fmus"
PATCH_SOURCE = Path(__file__).resolve().with_name("pythonfmu_patch.py")

# FMU file name -> slave script (its stem is the pythonfmu module name, unique per FMU)
FMUS = {
    "vessel": "vessel/dp_vessel.py",
    "environment": "environment/dp_environment.py",
    "controller_bcfaa": "controller_bcfaa/dp_controller_bcfaa.py",
    "controller_pid": "controller_pid/dp_controller_pid.py",
    "delay_line": "delay_line/dp_delay_line.py",
    "thrusters": "thrusters/dp_thrusters.py",
}
OPTIONS = dict(canGetAndSetFMUstate=True, canSerializeFMUstate=True,
               canHandleVariableCommunicationStepSize=True)
# Per-FMU exceptions to OPTIONS: the delay line counts its delays in steps of one fixed size.
FMU_OPTIONS = {"delay_line": dict(canHandleVariableCommunicationStepSize=False)}


def build_options(name):
    """The CoSimulation capability flags an FMU is built with."""
    return {**OPTIONS, **FMU_OPTIONS.get(name, {})}


def _sources(name):
    script = FMU_SRC / FMUS[name]
    files = [script, *sorted((FMU_SRC / "common").glob("*.py"))]
    files += sorted(p for p in (ROOT / "dpcosim").rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    return files


def source_hash(name):
    """SHA-256 over the sources an FMU is built from, its build options and the pythonfmu version."""
    import pythonfmu

    h = hashlib.sha256(pythonfmu.__version__.encode())
    h.update(json.dumps(build_options(name), sort_keys=True).encode())
    h.update(PATCH_SOURCE.read_bytes())  # a change to the binary fix rebuilds every FMU
    for f in _sources(name):
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def built_hash(fmu_path):
    """Source hash recorded in a built FMU, or None."""
    try:
        with zipfile.ZipFile(fmu_path) as z:
            return json.loads(z.read("resources/build_info.json"))["source_sha256"]
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def stale(out=DEFAULT_OUT):
    """Names of the FMUs in ``out`` that are missing or older than their sources."""
    out = Path(out)
    return [n for n in FMUS if built_hash(out / f"{n}.fmu") != source_hash(n)]


def _build_one(name, out):
    from pythonfmu.builder import FmuBuilder

    from orchestration.pythonfmu_patch import patch_fmu

    from dpcosim import __version__

    script = FMU_SRC / FMUS[name]
    digest = source_hash(name)
    with tempfile.TemporaryDirectory(prefix=f"dpbuild_{name}_") as tmp:
        stage = Path(tmp)
        lib = stage / f"{script.stem}_lib"
        lib.mkdir()
        (lib / "__init__.py").write_text(f'"""Private copy of dpcosim for the {name} FMU."""\n')
        for common in sorted((FMU_SRC / "common").glob("*.py")):
            shutil.copy2(common, lib / common.name)
        shutil.copytree(ROOT / "dpcosim", lib / "dpcosim", ignore=shutil.ignore_patterns("__pycache__"))
        staged_script = stage / script.name
        shutil.copy2(script, staged_script)
        info = {"fmu": name, "source_sha256": digest, "version": f"{__version__}+{digest[:12]}",
                "guid": "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "dpcosim:" + digest)) + "}"}
        (stage / "build_info.json").write_text(json.dumps(info, indent=1))
        built = stage / f"{name}.fmu"
        FmuBuilder.build_FMU(staged_script, dest=built, project_files=[lib, stage / "build_info.json"],
                             **build_options(name))
        patch_fmu(built)  # before it reaches ``out``: an unpatched FMU never looks up to date
        dest = Path(out) / f"{name}.fmu"
        shutil.move(built, dest)
    return dest


def ensure_fmus(out=DEFAULT_OUT, force=False, quiet=False):
    """Build the FMUs that are missing or stale, in a fresh interpreter; return their paths.

    The build imports every slave module; doing it in a subprocess keeps those modules out of
    the caller's ``sys.modules``, where they would shadow the FMUs it loads afterwards.
    """
    out = Path(out)
    todo = list(FMUS) if force else stale(out)
    if todo:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--out", str(out), "--only", *todo]
        if force:
            cmd.append("--force")
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL if quiet else None)
    return {n: out / f"{n}.fmu" for n in FMUS}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default build/fmus)")
    parser.add_argument("--force", action="store_true", help="rebuild even when up to date")
    parser.add_argument("--only", nargs="*", choices=list(FMUS), help="build only these FMUs")
    args = parser.parse_args(argv)
    from orchestration.errors import BuildError

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.only or list(FMUS)
    for name in names:
        fmu = out / f"{name}.fmu"
        if not args.force and built_hash(fmu) == source_hash(name):
            print(f"{fmu}: up to date")
            continue
        try:
            _build_one(name, out)
        except BuildError as exc:
            print(f"build.py: error: {exc}", file=sys.stderr)
            return 1
        print(f"{fmu}: built")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
