"""A sampled mutation score of the numba kernels, dpcosim/_kernels_jit.py (docs/testing.md, "kernels").

mutmut (3.10) makes no mutant of _kernels_jit.py: it leaves every decorated function alone (its
trampolines would replace the function the decorator compiled), and every function there is
``@njit`` or ``@intrinsic``. This script measures a random sample instead::

    python tests/mutation/jit_sample.py -n 30                 # 30 mutants, seed 17
    python tests/mutation/jit_sample.py -n 30 --seed 5 --list # the sampled mutations only

Each mutant is one simple change inside the body of an ``@njit`` function, of the kinds mutmut
makes: an arithmetic or comparison operator swapped (+ -, * /, < <=, > >=, == !=, & |, // /),
an integer constant n -> n + 1, a float constant x -> x + 1. It is written into a copy of the
repository (``build/jit_sample/<i>/``: what tests/mutation/run.py copies) with a fresh,
empty ``NUMBA_CACHE_DIR``, so that the kernels compile from the mutated source (~20 s or more per
mutant), and tests/test_kernels.py runs against it (``-x``; without the catalogue co-simulations,
whose FMUs would carry the unmutated kernels). Outcomes:

* killed: a test fails (apart: "compile error", numba refuses the mutated code at its first call,
  and "crash", the test process dies of a signal);
* survived: every test passes with the compiled kernels loaded;
* not loaded: the mutated module does not load (the loader then falls back to numpy and the
  compiled tests are skipped): reported apart, it is not a kill by a test.

First a control: the unmutated source through the same steps must load and pass (else nothing is
measured). Output: one line per mutant and the totals; ``build/jit_sample/report.json``.
"""

from __future__ import annotations

import argparse
import ast
import io
import json
import os
import random
import shutil
import subprocess
import sys
import time
import tokenize
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import copy_sources  # noqa: E402  (the runner beside this script)

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "dpcosim" / "_kernels_jit.py"
SWAP = {"+": "-", "-": "+", "*": "/", "/": "*", "<": "<=", "<=": "<", ">": ">=", ">=": ">",
        "==": "!=", "!=": "==", "&": "|", "|": "&", "//": "/"}


def njit_body_lines(text: str) -> set[int]:
    """Line numbers of the bodies of the ``@njit`` functions (docstrings excluded)."""
    lines = set()
    for node in ast.parse(text).body:
        if isinstance(node, ast.FunctionDef) and any(
                "njit" in ast.unparse(d) for d in node.decorator_list):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                body = body[1:]
            for stmt in body:
                lines.update(range(stmt.lineno, stmt.end_lineno + 1))
    return lines


def candidates(text: str) -> list[tuple[int, int, str, str]]:
    """(line, column, original token, replacement) of every simple mutation in the njit bodies."""
    inside = njit_body_lines(text)
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        line, col = tok.start
        if line not in inside:
            continue
        if tok.type == tokenize.OP and tok.string in SWAP:
            out.append((line, col, tok.string, SWAP[tok.string]))
        elif tok.type == tokenize.NUMBER:
            s = tok.string
            try:
                value = int(s, 0)
                out.append((line, col, s, str(value + 1)))
            except ValueError:
                out.append((line, col, s, repr(float(s) + 1.0)))
    return out


def apply(text: str, mutation: tuple[int, int, str, str]) -> str:
    line, col, old, new = mutation
    lines = text.splitlines(keepends=True)
    row = lines[line - 1]
    assert row[col:col + len(old)] == old, (mutation, row)
    lines[line - 1] = row[:col] + new + row[col + len(old):]
    return "".join(lines)


def prepare(work: Path, mutated: str) -> None:
    copy_sources(work)                     # what tests/mutation/run.py copies
    shutil.copy2(ROOT / "pyproject.toml", work / "pyproject.toml")
    (work / "dpcosim" / "_kernels_jit.py").write_text(mutated)


def run_one(work: Path, timeout: float) -> tuple[str, float, str]:
    cache = work / "numba_cache"
    cache.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("DPCOSIM_NUMBA", "DPCOSIM_FMU_DIR")}
    env.update(NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1")
    t0 = time.monotonic()
    probe = subprocess.run([sys.executable, "-c", "import dpcosim.kernels as k; print(k.ENABLED); print(k.REASON)"],
                           cwd=work, env=env, capture_output=True, text=True, timeout=timeout)
    lines = probe.stdout.strip().splitlines()
    if probe.returncode != 0 or not lines or lines[0] != "True":
        detail = (lines[1] if len(lines) > 1 else probe.stderr.strip().splitlines()[-1:] or ["?"])
        return "not loaded", time.monotonic() - t0, str(detail)[:200]
    cmd = [sys.executable, "-m", "pytest", "tests/test_kernels.py", "-x", "-q", "-rfE", "-p", "no:randomly",
           "-p", "no:cacheprovider", "-k", "not catalogue"]
    try:
        r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "killed (timeout)", time.monotonic() - t0, f"> {timeout:.0f} s"
    tail = [ln for ln in r.stdout.splitlines() if ln.strip()][-1:] or [r.stderr.strip()[-200:]]
    failed = [ln.split(" ")[1] for ln in r.stdout.splitlines() if ln.startswith(("FAILED ", "ERROR "))]
    if r.returncode == 0:
        if " skipped" in tail[0]:
            return "not loaded", time.monotonic() - t0, tail[0]
        return "survived", time.monotonic() - t0, tail[0]
    how = "killed"
    if r.returncode < 0:
        how = "killed (crash)"               # the test process died (a signal): a failure all the same
    elif "TypingError" in r.stdout or "LoweringError" in r.stdout:
        how = "killed (compile error)"       # numba refuses the mutated code at its first call
    return how, time.monotonic() - t0, (failed[0] if failed else tail[0])[:200]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-n", type=int, default=30, help="mutants in the sample (default 30)")
    p.add_argument("--seed", type=int, default=17)
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant before it counts as killed")
    p.add_argument("--out", type=Path, default=ROOT / "build" / "jit_sample")
    p.add_argument("--list", action="store_true", help="print the sample and exit")
    p.add_argument("--keep", action="store_true", help="keep each mutant's working copy")
    args = p.parse_args(argv)
    text = SOURCE.read_text()
    pool = candidates(text)
    sample = random.Random(args.seed).sample(pool, min(args.n, len(pool)))
    print(f"{len(pool)} candidate mutations in the @njit bodies of {SOURCE.relative_to(ROOT)}; "
          f"sample of {len(sample)} (seed {args.seed})", flush=True)
    src_lines = text.splitlines()
    if args.list:
        for m in sample:
            print(f"  line {m[0]}: {m[2]!r} -> {m[3]!r}   {src_lines[m[0] - 1].strip()[:90]}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    t_all = time.monotonic()
    # the control: the unmutated source through the same steps must load and pass
    prepare(args.out / "control", text)
    outcome, secs, detail = run_one(args.out / "control", args.timeout)
    print(f"[control] the unmutated source: {outcome} in {secs:.0f} s ({detail})", flush=True)
    shutil.rmtree(args.out / "control", ignore_errors=True)
    if outcome != "survived":
        print("the control does not pass: no sample measured", flush=True)
        return 1
    for i, m in enumerate(sample, 1):
        work = args.out / str(i)
        prepare(work, apply(text, m))
        outcome, secs, detail = run_one(work, args.timeout)
        results.append({"line": m[0], "col": m[1], "from": m[2], "to": m[3], "code": src_lines[m[0] - 1].strip(),
                        "outcome": outcome, "seconds": round(secs, 1), "detail": detail})
        print(f"[{i}/{len(sample)}] line {m[0]}: {m[2]!r} -> {m[3]!r}: {outcome} in {secs:.0f} s ({detail})"
              f"   {src_lines[m[0] - 1].strip()[:70]}", flush=True)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        (args.out / "report.json").write_text(json.dumps(results, indent=1))
    killed = sum(r["outcome"].startswith("killed") for r in results)
    survived = sum(r["outcome"] == "survived" for r in results)
    unloaded = sum(r["outcome"] == "not loaded" for r in results)
    counted = killed + survived
    print(f"\n{len(results)} mutants of {len(pool)}: {killed} killed, {survived} survived, {unloaded} not loaded; "
          f"score killed / (killed + survived) = {killed / counted:.1%}" if counted else "no mutant loaded",
          f"in {time.monotonic() - t_all:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
