"""Mend pythonfmu 0.7.0's use-after-free at library unload in the FMUs we build.

The bug (upstream, pythonfmu 0.7.0, ``pythonfmu-export/src/pythonfmu/PySlaveInstance.cpp``):
the export library keeps the embedded interpreter's guard in a namespace-scope
``std::shared_ptr<PyState> pyState`` and, on Linux, also resets it from an
``__attribute__((destructor))`` hook (``onLibraryUnload`` -> ``finalizePythonInterpreter()``,
which does ``pyState = nullptr``). The library holds STB_GNU_UNIQUE symbols, so it is never
unloaded before the process exits; at exit glibc runs the C++ static destructors first
(``__run_exit_handlers``: the shared_ptr releases and frees its 128-byte control block) and the
destructor hooks afterwards (``_dl_fini``): the hook then decrements the use count inside the
freed block. When that block sits in one of glibc's bins, the write lands on a free-list
pointer and the process aborts at exit with "corrupted double-linked list" (signal 6), after
all work is done; valgrind shows "Invalid read of size 4 ... finalizePythonInterpreter ...
8 bytes inside a block of size 128 free'd" on every exit. Whether it aborts depends on the heap
layout, so one host crashes on a given run and another does not.

The mend: make ``finalizePythonInterpreter`` return at once (``ret`` written after its
``endbr64``). The static destructor alone already does everything the hook was for (it
destroys the PyState, whose destructor shuts down the interpreter if pythonfmu started it),
so nothing is lost. Only the linux64 binary is touched: on Windows, DllMain(DETACH) runs before
the CRT's static destructors, in the right order. The patch is applied only to the exact
library it was analysed on (SHA-256 below) and only where the expected instruction bytes are
found; anything else is refused with an error naming the file.
"""

import hashlib
import struct
import zipfile
from pathlib import Path

from .errors import BuildError

#: SHA-256 of pythonfmu 0.7.0's linux64 libpythonfmu-export.so, the binary this fix was analysed on
KNOWN_LIBRARIES = {"4be156a552c16f30eb4395805c59855d8d4086056d0f165442565f6c5fbac0c9": "pythonfmu 0.7.0"}
SYMBOL = "finalizePythonInterpreter"
ENDBR64 = b"\xf3\x0f\x1e\xfa"
ORIGINAL = ENDBR64 + b"\x55"   # endbr64; push %rbp   (start of the function as shipped)
PATCHED = ENDBR64 + b"\xc3"    # endbr64; ret
#: bytes in our FMI loader (fmus/common/loader/fmi2_loader.c), which is not pythonfmu's library
LOADER_MARKER = b"DPCOSIM_FMI2_LOADER"


def dynamic_symbol_offset(data, name):
    """File offset of the code of dynamic symbol ``name`` in an x86-64 ELF shared library.

    Parameters
    ----------
    data : bytes
        The library file.
    name : str
        The symbol (from ``.dynsym``).

    Returns
    -------
    int
        Offset into ``data`` of the symbol's first byte.
    """
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError("not a 64-bit little-endian ELF file")
    e_shoff, = struct.unpack_from("<Q", data, 0x28)
    e_shentsize, e_shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, e_shoff + k * e_shentsize) for k in range(e_shnum)]
    SHT_DYNSYM = 11
    for sh_name, sh_type, _, _, sh_offset, sh_size, sh_link, _, _, sh_entsize in sections:
        if sh_type != SHT_DYNSYM:
            continue
        strtab_offset = sections[sh_link][4]
        for k in range(sh_size // sh_entsize):
            st_name, _, _, st_shndx, st_value, _ = struct.unpack_from("<IBBHQQ", data, sh_offset + k * sh_entsize)
            end = data.index(b"\0", strtab_offset + st_name)
            if data[strtab_offset + st_name:end].decode() == name and st_shndx:
                # map the virtual address to the file through the section that holds it
                _, _, _, sh_addr, sec_offset, sec_size, *_ = sections[st_shndx]
                if not sh_addr <= st_value < sh_addr + sec_size:
                    raise ValueError(f"{name!r} lies outside its section")
                return st_value - sh_addr + sec_offset
    raise ValueError(f"no defined dynamic symbol {name!r}")


def patch_library(data, where="library"):
    """Return ``data`` (pythonfmu's linux64 export library) with the unload hook made a no-op.

    Idempotent: an already patched library is returned unchanged. ``where`` names the file in
    error messages.
    """
    digest = hashlib.sha256(data).hexdigest()
    try:
        offset = dynamic_symbol_offset(data, SYMBOL)
    except (ValueError, IndexError, struct.error, ZeroDivisionError) as exc:  # not the ELF we know
        offset, problem = None, f"cannot locate {SYMBOL}: {exc}"
    if offset is not None and data[offset:offset + len(PATCHED)] == PATCHED:
        return data
    if digest not in KNOWN_LIBRARIES:
        raise BuildError(f"{where}: unknown pythonfmu export library (sha256 {digest}); the unload fix "
                         f"of orchestration/pythonfmu_patch.py was analysed on {sorted(KNOWN_LIBRARIES.values())} "
                         "only: review the new library's unload path before building with it")
    if offset is None:
        raise BuildError(f"{where}: {problem}")
    head = data[offset:offset + len(ORIGINAL)]
    if head != ORIGINAL:
        raise BuildError(f"{where}: {SYMBOL} starts with {head.hex()}, expected {ORIGINAL.hex()}")
    return data[:offset] + PATCHED + data[offset + len(PATCHED):]


def patch_fmu(path):
    """Apply :func:`patch_library` to the linux64 binary of the FMU at ``path``, in place.

    Returns the names of the archive members that were changed (none if already patched); an FMU
    without a linux64 binary is refused, so that no FMU passes unmended unnoticed. Our loader
    (``binaries/linux64/<id>.so`` in front of pythonfmu's ``binaries/linux64/pythonfmu/<id>.so``,
    orchestration/build.py) is no pythonfmu library and is left as it is.
    """
    path = Path(path)
    with zipfile.ZipFile(path) as z:
        members = [(info, z.read(info)) for info in z.infolist()]
    changed, found = [], []
    out = []
    for info, data in members:
        if (info.filename.startswith("binaries/linux64/") and info.filename.endswith(".so")
                and LOADER_MARKER not in data):
            found.append(info.filename)
            new = patch_library(data, where=f"{path}:{info.filename}")
            if new != data:
                changed.append(info.filename)
            data = new
        out.append((info, data))
    if not found:
        raise BuildError(f"{path}: no binaries/linux64/*.so to mend (has pythonfmu changed its layout?)")
    if changed:
        tmp = path.with_suffix(".fmu.tmp")
        with zipfile.ZipFile(tmp, "w") as z:
            for info, data in out:
                z.writestr(info, data, compress_type=info.compress_type)
        tmp.replace(path)
    return changed
