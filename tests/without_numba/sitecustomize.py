"""Simulate an install without numba (issue 27): ``PYTHONPATH=tests/without_numba python -m pytest ...``.

Python imports ``sitecustomize`` at start-up from the path; this one puts a finder first on
``sys.meta_path`` that refuses ``numba`` and ``llvmlite`` (and their submodules) with the
ModuleNotFoundError of a missing package, in this process and in every subprocess that inherits
PYTHONPATH. Nothing is uninstalled: the shared site-packages keep numba.
"""

import sys

BLOCKED = ("numba", "llvmlite")


class _NoNumba:
    @staticmethod
    def find_spec(name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (numba absent: tests/without_numba)", name=name)
        return None


sys.meta_path.insert(0, _NoNumba())
