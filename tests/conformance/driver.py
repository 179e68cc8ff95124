"""Child-process scenarios of the conformance suite: ``python driver.py SCENARIO JSON_ARGS``.

pythonfmu FMUs run inside the host's interpreter, so an FMU defect that segfaults takes the host
down. The tests run every scenario that could crash (100 life cycles, freeing with messages in the
queue, '%' in messages, odd extraction paths, bad inputs) here, in a child interpreter: a crash
then fails one test (non-zero return code) instead of killing pytest. The scenario's result is the
last line of stdout, as JSON.
"""

import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fmpy.fmi2 import fmi2LastSuccessfulTime  # noqa: E402

from fmiharness import (DISCARD, FATAL, OK, Instance, Unzipped, grid, run, signals)  # noqa: E402


def say(result):
    print(json.dumps(result), flush=True)


def cycles(fmu, n, start=None):
    """n full life cycles in this process, logging on; every cycle must give the same run."""
    u = Unzipped(fmu)
    runs, log_lines = [], 0
    for k in range(n):
        inst = Instance(u, name=f"cycle{k}")
        inst.start(start)
        _, rows = run(inst, [0.1] * 5, signals(u.inputs))
        inst.close()
        log_lines += len(inst.log)
        runs.append(rows)
    say({"cycles": n, "identical": all(r == runs[0] for r in runs), "log_lines": log_lines})


def free_queued(fmu):
    """Free instances at every point where messages may still be queued (SPEC section 8)."""
    u = Unzipped(fmu)
    done = []
    first_input = u.inputs[0] if u.inputs else None

    inst = Instance(u, name="free_after_instantiate")
    inst.close(terminate=False)
    done.append("instantiate-free")

    inst = Instance(u, name="free_after_get")
    inst.get(u.outputs)
    inst.close(terminate=False)
    done.append("getReal-free")

    inst = Instance(u, name="free_after_refused_step").start()
    inst.status_of("doStep", currentCommunicationPoint=0.0, communicationStepSize=-1.0)
    inst.close(terminate=False)
    done.append("refused doStep-free")

    if first_input:
        inst = Instance(u, name="free_after_refused_set").start()
        inst.status_of("setReal", [inst.vr[first_input]], [math.nan])
        inst.close(terminate=False)
        done.append("refused setReal-free")

    inst = Instance(u, name="free_after_reset").start()
    run(inst, [0.1] * 3, signals(u.inputs))
    inst.fmu.reset()
    inst.close(terminate=False)
    done.append("reset-free")

    inst = Instance(u, name="free_after_state").start()
    inst.fmu.getFMUstate()  # never freed by us: fmi2FreeInstance must cope
    inst.close()
    done.append("getFMUstate-terminate-free")
    say({"done": done})


def percent(fmu, instance_name, string_values):
    """'%' in an instance name and in String parameters that end up in log and error messages."""
    u = Unzipped(fmu)
    out = {}
    inst = Instance(u, name=instance_name).start()
    out["step"] = inst.status_of("doStep", currentCommunicationPoint=0.0, communicationStepSize=0.0)
    inst.close()
    for name, value in string_values.items():
        # refused at exitInitializationMode, its message naming the value
        inst = Instance(u, name=instance_name)
        inst.fmu.setupExperiment(startTime=0.0)
        inst.set_start({name: value})
        inst.fmu.enterInitializationMode()
        out[f"init:{name}"] = inst.status_of("exitInitializationMode")
        inst.close(terminate=False)
        # refused by getReal before initialisation (the output of the start values)
        inst = Instance(u, name=instance_name)
        inst.set_start({name: value})
        out[f"get:{name}"] = inst.status_of("getReal", [inst.vr[u.outputs[0]]])
        inst.close(terminate=False)
    say(out)


def bad_input(fmu):
    """Every kind of bad input on a fresh, initialised, stepped instance: status, log, aftermath."""
    u = Unzipped(fmu)
    outputs = u.outputs
    fixed = [v.name for v in u.md.modelVariables
             if v.causality == "parameter" and v.variability == "fixed" and v.type == "Real"]
    cases = {}
    for name in u.inputs[:1] + u.inputs[-1:]:
        for value in (math.nan, math.inf, -math.inf):
            cases[f"setReal {name}={value}"] = ("setReal", ([name], [value]))
    cases["setReal all inputs, one nan"] = ("setReal", (u.inputs, [1.0] * (len(u.inputs) - 1) + [math.nan]))
    if fixed:
        cases[f"setReal fixed parameter {fixed[0]} after init"] = ("setReal", ([fixed[0]], [1.0]))
    for h in (0.0, -0.1, math.nan, math.inf):
        cases[f"doStep h={h}"] = ("doStep", (0.2, h))
    for t in (0.3, 0.1, 1e6, math.nan):
        cases[f"doStep t={t} (FMU at 0.2)"] = ("doStep", (t, 0.1))
    cases["doStep before initialisation"] = ("doStep-uninit", (0.0, 0.1))

    results = {}
    for label, (call, args) in cases.items():
        inst = Instance(u, name="bad")
        if call == "doStep-uninit":
            inst.fmu.setupExperiment(startTime=0.0)
            status, log = inst.status_of("doStep", currentCommunicationPoint=args[0],
                                         communicationStepSize=args[1])
            results[label] = {"status": status, "log": log}
            inst.close(terminate=False)
            continue
        inst.start()
        extra = {}
        _, rows = run(inst, [0.1, 0.1], signals(u.inputs))  # now at t = 0.2
        before = inst.get(outputs + u.inputs)
        if call == "setReal":
            names, values = args
            status, log = inst.status_of("setReal", [inst.vr[n] for n in names], values)
        else:
            status, log = inst.status_of("doStep", currentCommunicationPoint=args[0],
                                         communicationStepSize=args[1])
            extra["last_successful_time"] = inst.fmu.getRealStatus(fmi2LastSuccessfulTime)
        # the refused call must have changed nothing: same outputs, and the run goes on from 0.2
        after = inst.get(outputs + u.inputs)
        step_status, _ = inst.status_of("doStep", currentCommunicationPoint=0.2, communicationStepSize=0.1)
        results[label] = {"status": status, "log": log, "unchanged": after == before,
                          "finite": all(math.isfinite(x) for x in after),
                          "continues": step_status == OK, **extra}
        inst.close()
    say(results)


def refcounts(fmu, n):
    """Refuse ``n`` times each kind of call that pythonfmu can only fail by an exception, then
    collect garbage: the slave instance, its class and its log queue must keep their reference
    counts (pythonfmu 0.7.0 releases each once per exception; the FMU gives them back)."""
    import gc

    u = Unzipped(fmu)
    inst = Instance(u, name="refcounts").start()
    slave = next(o for o in gc.get_objects() if type(o).__name__ == u.md.modelName
                 and getattr(o, "instance_name", None) == "refcounts")
    objects = {"instance": slave, "class": type(slave), "log queue": slave.log_queue}
    before = {k: sys.getrefcount(o) for k, o in objects.items()}
    fixed = [v.name for v in u.md.modelVariables if v.causality == "parameter" and v.variability == "fixed"
             and v.type == "Real"]
    statuses = []
    for _ in range(n):
        if u.inputs:
            statuses.append(inst.status_of("setReal", [inst.vr[u.inputs[0]]], [math.nan])[0])
        if fixed:
            statuses.append(inst.status_of("setReal", [inst.vr[fixed[0]]], [1.0])[0])
        state = inst.fmu.deSerializeFMUstate(b"not a state")
        statuses.append(inst.status_of("setFMUstate", state)[0])
        inst.fmu.freeFMUstate(state)
    gc.collect()
    after = {k: sys.getrefcount(o) for k, o in objects.items()}
    _, rows = run(inst, [0.1] * 3, signals(u.inputs))  # and it still works
    del slave, objects
    inst.close()
    gc.collect()
    say({"before": before, "after": after, "statuses": sorted(set(statuses)), "calls": len(statuses),
         "rows": rows})


def extract_to(fmu, unzipdir):
    """Extract to ``unzipdir`` (spaces, '#', non-ASCII ...), instantiate, run 5 steps."""
    u = Unzipped(fmu, unzipdir=unzipdir)
    inst = Instance(u, name="path").start()
    _, rows = run(inst, [0.1] * 5, signals(u.inputs))
    inst.close()
    say({"dir": u.dir, "rows": rows})


def together(specs):
    """Several FMUs instantiated at once in this one process, stepped interleaved.

    ``specs`` = [{"fmu": path, "start": {...}}, ...]. Each instance gets the test signals of its own
    inputs; returns every instance's outputs and where its Python modules were loaded from.
    """
    units = [Unzipped(s["fmu"]) for s in specs]
    insts = [Instance(u, name=f"together{k}").start(s.get("start")) for k, (u, s) in enumerate(zip(units, specs))]
    rows = [[] for _ in insts]
    t = 0.0
    for k in range(6):
        for i, (u, inst) in enumerate(zip(units, insts)):
            inst.set(signals(u.inputs)(t))
            rows[i].append(inst.get(u.outputs))
        if k == 5:
            break
        for inst in insts:
            inst.step(t, 0.1)
        t += 0.1
    modules = {name: getattr(mod, "__file__", None) for name, mod in list(sys.modules.items())
               if name.split(".")[0].startswith("dp_")}
    for inst in insts:
        inst.close()
    say({"rows": rows, "dirs": [u.dir for u in units], "modules": modules})


SCENARIOS = {"refcounts": refcounts, "cycles": cycles, "free_queued": free_queued, "percent": percent, "bad_input": bad_input,
             "extract_to": extract_to, "together": together}

if __name__ == "__main__":
    scenario, args = sys.argv[1], json.loads(sys.argv[2])
    SCENARIOS[scenario](**args)
