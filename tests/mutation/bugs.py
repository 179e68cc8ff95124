"""Plant the bugs of issues 17 and 27 one at a time and count the tests that catch each (docs/testing.md).

Usage::

    python tests/mutation/bugs.py                        # all seven bugs, full suite each (numba off)
    python tests/mutation/bugs.py quad_damping pid_gain  # some bugs (keys below)
    python tests/mutation/bugs.py --tests tests/test_vessel.py tests/test_fmus.py   # restrict the run
    python tests/mutation/bugs.py --numba                # with the compiled kernels on
    python tests/mutation/bugs.py --baseline             # also run the clean copy, to tell failures
                                                         # the bug causes from ones already there
    python tests/mutation/bugs.py --baseline-only --tests tests/test_x.py::test_y   # the clean copy only
    python tests/mutation/bugs.py --list                 # the bugs and their substitutions

Each bug is a set of exact text substitutions in one file. It is planted in a fresh working copy
``build/bugs/<key>/`` made by tests/mutation/run.py's ``prepare`` (sources, systems, tests,
benchmarks; FMUs are rebuilt there from the planted code by the suite's ``fmus`` fixture), and the
suite runs there with ``python -m pytest -q -p no:cacheprovider`` (``DPCOSIM_NUMBA=0`` unless
``--numba``: with numba on the compiled kernels of dpcosim/_kernels_jit.py run instead of the
numpy code where bugs 1 and 2 are planted, and bug 1's ``step`` is then not what runs). A
substitution whose original text is not found exactly once is an error naming the file and the
text: the code changed, and the bug must be rewritten, not silently skipped.

Printed per bug: the number of failing tests (failures and errors), their names, and which of them
are closed-loop or FMU-level (``LEVEL_FILES`` and ``LEVEL_NAMES`` below). Also written to
``build/bugs/report.md`` and ``build/bugs/report.json``.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from run import ROOT, Target, prepare  # noqa: E402  (the mutation runner's working copy)


class PlantError(RuntimeError):
    """A bug's original text is not in its file exactly once (the message names file and text)."""


@dataclass(frozen=True)
class Bug:
    key: str
    title: str
    path: str                                  # relative to the repository root
    substitutions: tuple[tuple[str, str], ...]  # (original text, planted text), each found once


# The four bugs of issue 17, as its text describes them, and issue 27's three in the new modules.
BUGS = {b.key: b for b in (
    Bug("quad_damping",
        "sign of the quadratic damping term of the mismatched vessel flipped, in rhs and in step",
        "dpcosim/vessel.py",
        (("- params.d_quad * np.abs(nu) * nu + params.bias", "+ params.d_quad * np.abs(nu) * nu + params.bias"),
         ("- q1 * fabs(U) * U + b1", "+ q1 * fabs(U) * U + b1"),
         ("- q2 * fabs(V) * V + b2", "+ q2 * fabs(V) * V + b2"),
         ("- q3 * fabs(R) * R + b3", "+ q3 * fabs(R) * R + b3"))),
    Bug("fuzzy_width",
        "Gaussian width of the fuzzy basis (eq. 21) x 1.2",
        "dpcosim/fuzzy.py",
        (('object.__setattr__(self, "width", centres[1] - centres[0])',
          'object.__setattr__(self, "width", 1.2 * (centres[1] - centres[0]))'),)),
    Bug("pid_gain",
        "KP surge of eq. 43 changed by +10 % in systems/base/pid_eq43.toml (4.6e5 -> 5.06e5)",
        "systems/base/pid_eq43.toml",
        (("KP_x = 4.6e5\n", "KP_x = 5.06e5\n"),)),
    Bug("master_extra_step",
        "the master delays every delayed element by one extra step",
        "orchestration/master.py",
        (("            g[2].append(self.system.delay_steps(c, self.h))\n",
          "            n_c = self.system.delay_steps(c, self.h)\n"
          "            g[2].append(n_c + 1 if n_c > 0 else n_c)\n"),)),
    # issue 27, item 3: one bug in each of the new modules (irregular sea, sensors, observer)
    Bug("drift_sign",
        "Newman's drift: the sign of the imaginary cross term of the factored double sum flipped",
        "dpcosim/waves.py",
        (("            out[d] = pr * zr + pi * zi\n", "            out[d] = pr * zr - pi * zi\n"),)),
    Bug("sensor_noise_scale",
        "DGNSS white noise std halved (0.2 m -> 0.1 m per axis)",
        "dpcosim/sensors.py",
        (("e = noise * (p.pos_white * normals(self.seed, SRC_GNSS_WHITE, k, 2)",
          "e = noise * (0.5 * p.pos_white * normals(self.seed, SRC_GNSS_WHITE, k, 2)"),)),
    Bug("observer_bias_gain",
        "the observer's bias gain K3 halved in its equations (not in its tuning)",
        "dpcosim/observer.py",
        (("        db = -b / p.T_b + p.K3 * yt\n", "        db = -b / p.T_b + 0.5 * p.K3 * yt\n"),)),
)}

# Closed-loop or FMU-level tests: every test of these files runs FMUs, the master, a co-simulation
# or a closed loop of the pure functions (glob patterns on the path relative to the repository).
LEVEL_FILES = (
    "tests/conformance/*",                 # FMUs driven through FMI by our harnesses
    "tests/test_fmus.py",                  # the FMUs against typed oracles
    "tests/test_master_contract.py",       # the master on catalogue systems and test FMUs
    "tests/test_typed_master.py",
    "tests/test_cosim_cli.py",             # cosim.py co-simulations
    "tests/test_other_tools.py",           # other FMI hosts running our FMUs
    "tests/test_dp_declaration.py",
    "tests/test_export.py",
    "tests/test_sweep.py",
    "tests/test_robustness.py",
    "tests/test_capability.py",
    "tests/test_benchmarks.py",
    "tests/test_robust_compensation.py",   # pure closed loop, nonlinear vessel
    "tests/test_compensated_analysis.py",  # pure closed loop against the linear analysis
    "tests/test_*physics*.py",
    "tests/test_*closed_loop*.py",
)
# ... and in the other (unit-level) files, the tests whose name says they run a closed loop, an FMU
# or a co-simulation (substrings of the test function's name, case-insensitive) ...
LEVEL_NAMES = ("closed_loop", "cosim", "co_simulation", "settles", "fmu")
# ... except in these files, whose tests check values and files only (a name with "fmu" there reads
# a modelDescription or a system file, it runs nothing)
STATIC_FILES = ("tests/test_paper_numbers.py", "tests/test_system_file.py")


def is_level(nodeid: str) -> bool:
    """True for a closed-loop or FMU-level test (LEVEL_FILES, or LEVEL_NAMES outside STATIC_FILES)."""
    path, _, name = nodeid.partition("::")
    if any(fnmatch.fnmatch(path, pat) for pat in LEVEL_FILES):
        return True
    if path in STATIC_FILES:
        return False
    return any(s in name.lower() for s in LEVEL_NAMES)


def plant(bug: Bug, work: Path) -> None:
    """Apply the bug's substitutions to the working copy (PlantError if an original is not found once)."""
    f = work / bug.path
    text = f.read_text()
    for old, new in bug.substitutions:
        n = text.count(old)
        if n != 1:
            raise PlantError(f"{bug.path}: bug {bug.key!r}: the original text {old!r} occurs {n} times "
                             f"(expected exactly once); the code changed, rewrite the bug in {__file__}")
        text = text.replace(old, new)
    f.write_text(text)


def check_all(bugs) -> None:
    """Every bug's originals are in the checkout, before any long run starts."""
    for bug in bugs:
        text = (ROOT / bug.path).read_text()
        for old, _ in bug.substitutions:
            if text.count(old) != 1:
                raise PlantError(f"{bug.path}: bug {bug.key!r}: the original text {old!r} occurs "
                                 f"{text.count(old)} times (expected exactly once)")


def failing_tests(junit: Path) -> tuple[int, list[str]]:
    """(tests run, node ids of the failed or errored tests) from pytest's junit XML."""
    root = ET.parse(junit).getroot()
    total, failed = 0, []
    for case in root.iter("testcase"):
        total += 1
        if case.find("failure") is not None or case.find("error") is not None:
            cls = case.get("classname", "")
            # classname is the dotted module path (plus class); turn it back into a node id
            parts = cls.split(".")
            mod = []
            for p in parts:
                mod.append(p)
                if p.startswith("test_") or p == "conftest":
                    break
            rest = parts[len(mod):]
            nodeid = "/".join(mod) + ".py" + "".join(f"::{r}" for r in rest) + f"::{case.get('name')}"
            failed.append(nodeid)
    return total, sorted(set(failed))


def run_suite(work: Path, tests: list[str], numba: bool, log: Path) -> tuple[int, list[str], float, int]:
    env = dict(os.environ, DPCOSIM_NUMBA="1" if numba else "0", PYTHONDONTWRITEBYTECODE="1")
    env.pop("DPCOSIM_FMU_DIR", None)      # the copy builds its own FMUs from its own (planted) code
    junit = work.resolve() / "junit.xml"    # pytest runs in the copy: an absolute path
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={junit}", *tests]
    t0 = time.monotonic()
    with open(log, "w") as f:
        proc = subprocess.run(cmd, cwd=work, env=env, stdout=f, stderr=subprocess.STDOUT)
    wall = time.monotonic() - t0
    if not junit.is_file():
        raise RuntimeError(f"pytest wrote no results in {work} (exit code {proc.returncode}); see {log}")
    total, failed = failing_tests(junit)
    return total, failed, wall, proc.returncode


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bugs", nargs="*", help=f"bugs to plant (default: all): {', '.join(BUGS)}")
    p.add_argument("--tests", nargs="+", default=[], help="restrict the run to these test files/node ids")
    p.add_argument("--numba", action="store_true", help="run with the compiled kernels on (DPCOSIM_NUMBA=1)")
    p.add_argument("--baseline", action="store_true",
                   help="also run the unplanted copy; failures it has are reported apart")
    p.add_argument("--baseline-only", action="store_true",
                   help="run the unplanted copy only (with --tests: are these failures there without a bug?)")
    p.add_argument("--out", type=Path, default=ROOT / "build" / "bugs", help="working folder")
    p.add_argument("--list", action="store_true", help="print the bugs and their substitutions and exit")
    args = p.parse_args(argv)
    if args.list:
        for b in BUGS.values():
            print(f"{b.key}: {b.title}\n  {b.path}")
            for old, new in b.substitutions:
                print(f"    - {old.strip()}\n    + {new.strip()}")
        print("closed-loop / FMU-level: files " + " ".join(LEVEL_FILES)
              + "; elsewhere (not in " + " ".join(STATIC_FILES) + ") test names containing "
              + ", ".join(LEVEL_NAMES))
        return 0
    unknown = [k for k in args.bugs if k not in BUGS]
    if unknown:
        p.error(f"unknown bug(s) {', '.join(unknown)}; known: {', '.join(BUGS)}")
    chosen = [BUGS[k] for k in (args.bugs or BUGS)]
    try:
        check_all(chosen)
    except PlantError as e:
        print(f"bugs.py: {e}", file=sys.stderr)
        return 2
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    runs = ([None] if args.baseline or args.baseline_only else []) + ([] if args.baseline_only else chosen)
    results, baseline_failed = [], set()
    for i, bug in enumerate(runs, 1):
        key = "baseline" if bug is None else bug.key
        work = args.out / key
        print(f"[{i}/{len(runs)}] {key}: {'no bug' if bug is None else bug.title} ({'' if bug is None else bug.path})",
              flush=True)
        prepare(Target(key, bug.path if bug else "dpcosim/vessel.py", args.tests), work)
        if bug is not None:
            plant(bug, work)
        total, failed, wall, rc = run_suite(work, args.tests, args.numba, args.out / f"{key}.log")
        if bug is None:
            baseline_failed = set(failed)
            print(f"    {total} tests, {len(failed)} failing without a bug in {wall:.0f} s"
                  + "".join(f"\n      {n}" for n in failed), flush=True)
            continue
        caught = [n for n in failed if n not in baseline_failed]
        level = [n for n in caught if is_level(n)]
        results.append({"bug": bug.key, "title": bug.title, "file": bug.path, "tests": total,
                        "failing": len(caught), "failing_tests": caught, "level": level,
                        "also_failing_without_bug": sorted(set(failed) & baseline_failed),
                        "wall_s": round(wall, 1), "numba": args.numba, "selection": args.tests})
        print(f"    {total} tests, {len(caught)} failing ({len(level)} closed-loop/FMU-level) in {wall:.0f} s",
              flush=True)
        for n in caught:
            print(f"      {'[L] ' if n in level else '    '}{n}", flush=True)
        write_report(args.out, results, baseline_failed if args.baseline else None)
    ok = all(r["failing"] >= 3 and r["level"] for r in results)
    print("\n" + summary(results))
    return 0 if ok else 1


def summary(results) -> str:
    lines = ["| bug | file | failing tests | closed-loop/FMU-level | wall [s] |", "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['bug']} | `{r['file']}` | {r['failing']} of {r['tests']} | {len(r['level'])} | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def write_report(out: Path, results, baseline_failed) -> None:
    md = [summary(results), ""]
    for r in results:
        md.append(f"### {r['bug']}: {r['title']}\n")
        md += [f"- {'**[L]** ' if n in r['level'] else ''}`{n}`" for n in r["failing_tests"]]
        md.append("")
    if baseline_failed:
        md.append("Failing without any bug (not counted): " + ", ".join(f"`{n}`" for n in sorted(baseline_failed)))
    (out / "report.md").write_text("\n".join(md) + "\n")
    (out / "report.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    sys.exit(main())
