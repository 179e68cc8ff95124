"""Build the test FMUs of this folder (issue 15): ``python tests/fmus/build.py OUT``.

pythonfmu's builder, then two edits of the model description that pythonfmu 0.7.0 cannot express
(it writes no min/max and no Enumeration): ``gain`` gets min 0 / max 10, ``offset`` min -5 / max 5,
and ``mode``, ``e_in``, ``e_out`` become an Enumeration ``Mode`` (items a = 1, b = 2, c = 3). The
FMU still calls get/setInteger for them (FMI 2.0: an Enumeration is exchanged as an Integer). Then
the linux64 binary gets the project's exit fix (orchestration/pythonfmu_patch.py). The FMI 3.0
test FMU (``fmi3_gain``) is built with pythonfmu3 when it is installed, as it comes. Run it in a
subprocess of the test session (``build_all``): building imports the slave modules, which would
otherwise shadow the FMUs' own copies in the session's ``sys.modules``.
"""

import re
import shutil
import subprocess
import tempfile
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
SCRIPTS = {"types_counter": "cosim_types_counter.py", "types_feedthrough": "cosim_types_feedthrough.py",
           "real_acc": "cosim_real_acc.py", "stair_stop": "cosim_stair_stop.py"}
#: FMI 3.0 test FMUs, built with pythonfmu3 when it is installed (test extra)
SCRIPTS3 = {"fmi3_gain": "cosim_fmi3_gain.py"}
ENUM_TYPE = ('<TypeDefinitions>\n\t\t<SimpleType name="Mode">\n\t\t\t<Enumeration>\n'
             '\t\t\t\t<Item name="a" value="1"/>\n\t\t\t\t<Item name="b" value="2"/>\n'
             '\t\t\t\t<Item name="c" value="3"/>\n\t\t\t</Enumeration>\n\t\t</SimpleType>\n'
             '\t</TypeDefinitions>\n\t')   # schema order: before LogCategories
BOUNDS = {"gain": ("Real", 'min="0" max="10"'), "offset": ("Integer", 'min="-5" max="5"')}
ENUMS = ("mode", "e_in", "e_out")


def edit_model_description(xml):
    """The model description with the bounds and the Enumeration declared (see module docstring)."""
    for name, (kind, attrs) in BOUNDS.items():
        xml, n = re.subn(rf'(name="{name}"[^>]*>\s*<{kind})', rf'\1 {attrs}', xml)
        assert n <= 1, name
    for name in ENUMS:
        xml, n = re.subn(rf'(name="{name}"[^>]*>\s*)<Integer', r'\1<Enumeration declaredType="Mode"', xml)
        assert n <= 1, name
    if any(f'name="{e}"' in xml for e in ENUMS):
        xml = xml.replace("<LogCategories>", ENUM_TYPE + "<LogCategories>", 1)
    return xml


def _rewrite(fmu):
    with zipfile.ZipFile(fmu) as z:
        entries = [(i, z.read(i.filename)) for i in z.infolist()]
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            if info.filename == "modelDescription.xml":
                data = edit_model_description(data.decode()).encode()
            z.writestr(info, data)


def build(out):
    sys.path.insert(0, str(ROOT))
    from pythonfmu.builder import FmuBuilder
    from orchestration.pythonfmu_patch import patch_fmu
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, script in SCRIPTS.items():
        dest = out / f"{name}.fmu"
        FmuBuilder.build_FMU(HERE / script, dest=dest)
        _rewrite(dest)
        patch_fmu(dest)
        paths[name] = dest
    try:
        from pythonfmu3.builder import FmuBuilder as Fmu3Builder
    except ImportError:
        return paths
    for name, script in SCRIPTS3.items():
        with tempfile.TemporaryDirectory() as tmp:
            built = Fmu3Builder.build_FMU(HERE / script, dest=tmp)
            dest = out / f"{name}.fmu"
            shutil.move(str(built), dest)
        paths[name] = dest
    return paths


def build_all(out):
    """Build every test FMU into ``out`` in a fresh interpreter; return {name: path}."""
    subprocess.run([sys.executable, str(Path(__file__).resolve()), str(out)], check=True,
                   stdout=subprocess.DEVNULL)
    return {name: Path(out) / f"{name}.fmu" for name in (*SCRIPTS, *SCRIPTS3)
            if (Path(out) / f"{name}.fmu").is_file()}


def ensure(out=ROOT / "build" / "test_fmus"):
    """:func:`build_all` unless every test FMU in ``out`` is newer than its sources; {name: path}."""
    out = Path(out)
    newest = max(p.stat().st_mtime for p in [Path(__file__).resolve(),
                                             *(HERE / s for s in (*SCRIPTS.values(), *SCRIPTS3.values()))])
    paths = {name: out / f"{name}.fmu" for name in SCRIPTS}
    try:
        import pythonfmu3  # noqa: F401
        paths.update({name: out / f"{name}.fmu" for name in SCRIPTS3})
    except ImportError:
        pass
    if all(p.is_file() and p.stat().st_mtime > newest for p in paths.values()):
        return paths
    return build_all(out)


if __name__ == "__main__":
    build(sys.argv[1])
