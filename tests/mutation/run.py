"""Mutation testing of the models, laws and master with mutmut (docs/testing.md).

Usage::

    pip install -e ".[dev]"                       # mutmut (pinned), besides the test extra
    python tests/mutation/run.py                  # every target of tests/mutation/targets.toml
    python tests/mutation/run.py vessel bcfaa     # some targets (keys of targets.toml)
    python tests/mutation/run.py --list           # the targets, their modules and tests

Each target runs in its own working copy, ``build/mutation/<key>/`` (the repository's sources,
systems and tests, with a ``[tool.mutmut]`` table written for that one module and its tests), so
that targets can run one after another or in parallel and the checkout itself is never mutated.
The mutated code is the numpy reference: the runs set ``DPCOSIM_NUMBA=0`` (the compiled kernels
are held to that reference by tests/test_kernels.py, and with numba on, the reference code would
not run at all). A target's optional ``env`` table (strings) is set on top, for the one module whose
code runs only with numba on (kernels.py: ``env = {DPCOSIM_NUMBA = "1"}``).

The score of a module is killed / (mutants - equivalent), where killed includes mutmut's
"timeout" (the mutant hung the tests, which is a failure) and a "no tests" or "survived" mutant
counts against it. Equivalent mutants are listed in ``tests/mutation/equivalent/<key>.toml``, each
with the text its mutation introduces (checked against mutmut's diff, so a stale entry after a
code change is reported, not silently trusted) and the reason no test can tell it apart.

Output: a table per target (printed, and ``build/mutation/report.md``, which keeps the targets of
earlier invocations with the time each was measured), ``build/mutation/report.json``,
and ``build/mutation/<key>/survivors.txt`` with the diff of every mutant that still survives.
The exit status is 1 when a gated module is below its threshold or an equivalence entry is stale.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
TARGETS = HERE / "targets.toml"
EQUIVALENT = HERE / "equivalent"
COPIED = ("dpcosim", "fmus", "orchestration", "systems", "tests", "benchmarks", "README.md")
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", "build", "mutants", ".pytest_cache",
                                 "*.fmu", "*.egg-info")

# mutmut's exit codes per mutant (mutmut.stats.status_by_exit_code, 3.10)
KILLED = {1, 3}
TIMEOUT = {36, -24, 24, 152, 255}
SURVIVED = {0}
NO_TESTS = {5, 33}


class MutationConfigError(ValueError):
    """A target or equivalence file is malformed (the message names the file, field and value)."""


@dataclass
class Target:
    key: str
    module: str
    tests: list[str]
    threshold: float | None = None
    env: dict[str, str] = field(default_factory=dict)


@dataclass
class Outcome:
    target: Target
    total: int = 0
    killed: int = 0
    timeout: int = 0
    survived: list[str] = field(default_factory=list)
    no_tests: list[str] = field(default_factory=list)
    equivalent: list[str] = field(default_factory=list)
    stale: list[str] = field(default_factory=list)
    other: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    measured: str = ""

    @property
    def score(self) -> float:
        counted = self.total - len(self.equivalent)
        return (self.killed + self.timeout) / counted if counted else float("nan")

    @property
    def passed(self) -> bool:
        return (self.target.threshold is None or self.score >= self.target.threshold) and not self.stale


def load_targets(path: Path = TARGETS) -> dict[str, Target]:
    with open(path, "rb") as f:
        data = tomllib.load(f)
    targets = {}
    for key, table in data.get("targets", {}).items():
        for name in ("module", "tests"):
            if name not in table:
                raise MutationConfigError(f"{path}: [targets.{key}] has no '{name}'")
        if not (ROOT / table["module"]).is_file():
            raise MutationConfigError(f"{path}: [targets.{key}] module = {table['module']!r} is not a file")
        for t in table["tests"]:
            if not (ROOT / t.split("::")[0]).exists():
                raise MutationConfigError(f"{path}: [targets.{key}] tests: {t!r} does not exist")
        thr = table.get("threshold")
        if thr is not None and not 0.0 < thr <= 1.0:
            raise MutationConfigError(f"{path}: [targets.{key}] threshold = {thr!r} is not in (0, 1]")
        env = table.get("env", {})
        if not isinstance(env, dict) or not all(isinstance(v, str) for v in env.values()):
            raise MutationConfigError(f"{path}: [targets.{key}] env = {env!r} is not a table of strings")
        targets[key] = Target(key, table["module"], list(table["tests"]), thr, dict(env))
    return targets


def load_equivalent(key: str) -> dict[str, dict]:
    """{mutant name: {'changes': text the mutation introduces, 'reason': why no test can kill it}}."""
    path = EQUIVALENT / f"{key}.toml"
    if not path.is_file():
        return {}
    with open(path, "rb") as f:
        data = tomllib.load(f)
    out = {}
    for i, entry in enumerate(data.get("mutant", [])):
        for name in ("name", "changes", "reason"):
            if not str(entry.get(name, "")).strip():
                raise MutationConfigError(f"{path}: [[mutant]] #{i + 1} has no '{name}'")
        out[entry["name"]] = entry
    return out


def mutmut_table(target: Target) -> str:
    def arr(xs):
        return "[" + ", ".join(json.dumps(x) for x in xs) + "]"

    return (
        "\n\n[tool.mutmut]\n"
        f"source_paths = {arr([target.module])}\n"
        f"also_copy = {arr([c for c in COPIED if c != 'tests'])}\n"
        f"pytest_add_cli_args = {arr(['-q', '-p', 'no:cacheprovider', '-p', 'no:randomly'])}\n"
        f"pytest_add_cli_args_test_selection = {arr(target.tests)}\n"
    )


def copy_sources(work: Path) -> None:
    """A fresh copy of the checkout's sources and tests (COPIED) in ``work`` (emptied first)."""
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, work / name, ignore=IGNORED)
        elif src.is_file():
            shutil.copy2(src, work / name)


def prepare(target: Target, work: Path) -> None:
    """A fresh working copy for one target (the mutants/ folder of an earlier run is discarded)."""
    copy_sources(work)
    text = (ROOT / "pyproject.toml").read_text()
    if "[tool.mutmut]" in text:
        text = text.split("[tool.mutmut]")[0]
    (work / "pyproject.toml").write_text(text + mutmut_table(target))


def run_mutmut(work: Path, max_children: int, log: Path, extra_env: dict[str, str] | None = None) -> None:
    env = dict(os.environ, DPCOSIM_NUMBA="0", PYTHONDONTWRITEBYTECODE="1")
    env.update(extra_env or {})           # the target's own `env` table (targets.toml)
    env.pop("DPCOSIM_FMU_DIR", None)      # the copy builds its own FMUs from its own (mutated) code
    cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children)]
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        last = 0.0
        buf = b""
        for chunk in iter(lambda: proc.stdout.read(256), b""):
            f.write(chunk.decode("utf-8", "replace"))
            buf = (buf + chunk)[-400:]
            now = time.monotonic()
            if now - last > 10:           # progress: mutmut's own counter line, every 10 s
                tail = buf.decode("utf-8", "replace").replace("\r", "\n").strip().splitlines()
                if tail:
                    print(f"    {tail[-1].strip()[:100]}", flush=True)
                last = now
        proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"mutmut run failed with exit code {proc.returncode} in {work}; see {log}")


def diff_of(work: Path, name: str) -> str:
    env = dict(os.environ, DPCOSIM_NUMBA="0")
    r = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=work, env=env,
                       capture_output=True, text=True)
    return r.stdout.strip()


def added_lines(diff: str) -> str:
    return "\n".join(line[1:] for line in diff.splitlines() if line.startswith("+") and not line.startswith("+++"))


def collect(target: Target, work: Path) -> tuple[Outcome, dict[str, str]]:
    meta = work / "mutants" / (target.module + ".meta")
    if not meta.is_file():
        raise RuntimeError(f"{meta}: mutmut wrote no results for {target.module}")
    codes = json.loads(meta.read_text())["exit_code_by_key"]
    equivalent = load_equivalent(target.key)
    out = Outcome(target, total=len(codes))
    diffs: dict[str, str] = {}
    for name, code in sorted(codes.items()):
        if code in KILLED:
            out.killed += 1
        elif code in TIMEOUT:
            out.timeout += 1
        elif code in SURVIVED or code in NO_TESTS:
            diff = diff_of(work, name)
            if name in equivalent:
                if equivalent[name]["changes"].strip() in added_lines(diff):
                    out.equivalent.append(name)
                    continue
                out.stale.append(name)
            diffs[name] = diff
            (out.survived if code in SURVIVED else out.no_tests).append(name)
        else:
            out.other[str(code)] = out.other.get(str(code), 0) + 1
    # listed as equivalent but killed (or gone): the list is out of date
    out.stale += [n for n in equivalent if n not in codes or codes[n] in KILLED | TIMEOUT]
    return out, diffs


def row(o: Outcome) -> dict:
    """One target's result as report.json keeps it."""
    return {"target": o.target.key, "module": o.target.module, "mutants": o.total, "killed": o.killed,
            "timeout": o.timeout, "survived": o.survived, "no_tests": o.no_tests,
            "equivalent": o.equivalent, "stale": o.stale, "other": o.other, "score": o.score,
            "threshold": o.target.threshold, "passed": o.passed, "wall_s": round(o.wall_s, 1),
            "measured": o.measured}


def report(rows: list[dict]) -> str:
    lines = ["| target | module | mutants | killed | timeout | survived | no tests | equivalent | score | gate | measured |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        thr = r["threshold"]
        gate = "-" if thr is None else f"{'pass' if r.get('passed') else 'FAIL'} (>= {thr:.0%})"
        lines.append(f"| {r['target']} | `{r['module']}` | {r['mutants']} | {r['killed']} | {r['timeout']} | "
                     f"{len(r['survived'])} | {len(r['no_tests'])} | {len(r['equivalent'])} | {r['score']:.1%} | "
                     f"{gate} | {r.get('measured', '?')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("targets", nargs="*", help="keys of tests/mutation/targets.toml (default: all)")
    p.add_argument("--max-children", type=int, default=os.cpu_count() or 1,
                   help="mutants tested in parallel (default: the machine's cores)")
    p.add_argument("--out", type=Path, default=ROOT / "build" / "mutation", help="working folder")
    p.add_argument("--list", action="store_true", help="print the targets and exit")
    args = p.parse_args(argv)
    try:
        import mutmut  # noqa: F401
    except ImportError:
        p.error('mutmut is not installed: pip install -e ".[dev]"')
    targets = load_targets()
    if args.list:
        for t in targets.values():
            gate = "" if t.threshold is None else f"  (gate {t.threshold:.0%})"
            env = "".join(f"  {k}={v}" for k, v in t.env.items())
            print(f"{t.key:16s} {t.module}{gate}{env}\n{'':16s} tests: {' '.join(t.tests)}")
        return 0
    unknown = [k for k in args.targets if k not in targets]
    if unknown:
        p.error(f"unknown target(s) {', '.join(unknown)}; {TARGETS} has: {', '.join(targets)}")
    chosen = [targets[k] for k in (args.targets or targets)]
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        previous = json.loads((args.out / "report.json").read_text())
    except (OSError, ValueError):
        previous = []
    outcomes = []
    for i, t in enumerate(chosen, 1):
        work = args.out / t.key
        print(f"[{i}/{len(chosen)}] {t.key}: {t.module} against {' '.join(t.tests)}", flush=True)
        t0 = time.monotonic()
        prepare(t, work)
        run_mutmut(work, args.max_children, args.out / f"{t.key}.log", t.env)
        o, diffs = collect(t, work)
        o.wall_s = time.monotonic() - t0
        o.measured = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        (work / "survivors.txt").write_text("\n\n".join(diffs[n] for n in sorted(diffs)) + "\n")
        print(f"    {o.total} mutants, score {o.score:.1%} ({o.killed + o.timeout} killed, "
              f"{len(o.survived)} survived, {len(o.no_tests)} no tests, {len(o.equivalent)} equivalent"
              f"{', STALE equivalence entries: ' + ', '.join(o.stale) if o.stale else ''}) "
              f"in {o.wall_s:.0f} s; survivors: {work / 'survivors.txt'}", flush=True)
        outcomes.append(o)
        # written after every target, so an interrupted run keeps what it measured; targets run
        # in earlier invocations stay in the report (each row says when it was measured)
        rows = {r["target"]: r for r in previous}
        rows.update({r["target"]: r for r in map(row, outcomes)})
        ordered = [rows[k] for k in targets if k in rows]
        (args.out / "report.md").write_text(report(ordered) + "\n")
        (args.out / "report.json").write_text(json.dumps(ordered, indent=1))
    print("\n" + report([row(o) for o in outcomes]))
    return 0 if all(o.passed for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
