"""The FMU slave classes imported from the source tree, driven in Python without an FMU binary.

An FMU runs its *bundled* copy of the slave code (``dp_<name>_lib.fmu_base``, ``dp_<name>``, built
by orchestration/build.py), so a test through the FMU exercises that copy, not the module of the
source tree: a mutation-testing tool that mutates ``fmus/common/fmu_base.py`` and activates its
mutants by module name (mutmut 3: ``fmus.common.fmu_base.x...``) never sees them run inside an
FMU (docs/testing.md, "master and delay line"). Here the slave modules are imported under their
source-tree names (``fmus.common.fmu_base``, ``fmus.delay_line.dp_delay_line``) and called the
way pythonfmu's C wrapper calls them (setup_experiment, set_real, exit_initialization_mode,
do_step, get_real ...), so those tests hold the source code itself.

The ``dp_<name>_lib`` aliases that the slave module's imports need exist only while it is
imported; they are removed afterwards, so that an FMU loaded later in the session still finds
its own bundled package.
"""

import importlib
import sys
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import dpcosim  # noqa: E402
from dpcosim import bcfaa, environment, pid, predictor, thrusters, variables, vessel  # noqa: E402,F401

# what the bundled ``from .dpcosim ...`` of fmus/common/*.py finds (the project's dpcosim)
sys.modules.setdefault("fmus.common.dpcosim", dpcosim)
for _name, _mod in list(sys.modules.items()):
    if _name.startswith("dpcosim."):
        sys.modules.setdefault("fmus.common." + _name, _mod)


def slave_module(name, script):
    """Import ``fmus/<name>/<script>.py`` as ``fmus.<name>.<script>`` with its ``dp_<script>_lib``
    imports pointing at ``fmus.common`` and ``dpcosim`` of the source tree."""
    full = f"fmus.{name}.{script}"
    if full in sys.modules:
        return sys.modules[full]
    lib = f"{script}_lib"
    common = {m: importlib.import_module(f"fmus.common.{m}") for m in ("fmu_base", "controller_base")}
    aliases = {lib: types.ModuleType(lib), f"{lib}.dpcosim": dpcosim,
               **{f"{lib}.{m}": mod for m, mod in common.items()},
               **{f"{lib}.{n}": sys.modules[n] for n in list(sys.modules) if n.startswith("dpcosim.")}}
    aliases[lib].__path__ = []
    saved = {k: sys.modules.get(k) for k in aliases}
    sys.modules.update(aliases)
    try:
        return importlib.import_module(full)
    finally:
        for k, old in saved.items():
            if old is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = old


class Driver:
    """A slave instance addressed by variable name, called as pythonfmu's C wrapper calls it."""

    def __init__(self, cls, resources=None, instance_name="s"):
        self.s = cls(instance_name=instance_name, resources=None if resources is None else str(resources),
                     visible=False)
        self.vr = {v.name: v.value_reference for v in self.s.vars.values()}

    def set(self, **values):
        for name, value in values.items():
            kind = type(self.s.vars[self.vr[name]]).__name__
            getattr(self.s, f"set_{kind.lower()}")([self.vr[name]], [value])

    def get(self, *names):
        return self.s.get_real([self.vr[n] for n in names])

    def init(self, t0=0.0, **start):
        self.set(**start)
        self.s.setup_experiment(t0, None, None)
        self.s.enter_initialization_mode()
        self.s.exit_initialization_mode()
        return self

    def step(self, t, h):
        return self.s.do_step(t, h)
