"""Count and time every FMI call the master makes: one wrapper for the benchmarks (run.py's breakdown,
realistic.py's per-FMU share, ceiling.py's calls per step).

Each figure includes the FMU's own work behind the call (its doStep's physics, its getters), so the
sum over an FMU's calls is what that FMU costs the loop; the master's own time is the loop's time
minus the sum over all FMUs.
"""

import time

#: the master's FMI calls on a slave (orchestration.fmu.Slave): Real values, the step, typed values
FMI_METHODS = ("get_real", "set_real", "do_step", "get_typed", "set_typed")


def time_fmi_calls(master, methods=FMI_METHODS, clock=time.perf_counter):
    """Wrap the ``methods`` of every slave of ``master`` (an orchestration.master.Master before its
    run) so that each call is counted and timed.

    Returns
    -------
    dict
        ``{(fmu, method): [seconds, calls]}``, filled while the master runs; a method a slave does
        not have is left out.
    """
    calls = {}
    for name, slave in master.slaves.items():
        for meth in methods:
            orig = getattr(slave, meth, None)
            if orig is None:
                continue
            acc = calls.setdefault((name, meth), [0.0, 0])

            def timed(*args, _orig=orig, _acc=acc):
                t = clock()
                out = _orig(*args)
                _acc[0] += clock() - t
                _acc[1] += 1
                return out
            setattr(slave, meth, timed)
    return calls


def per_fmu_seconds(calls):
    """``{fmu: seconds}``: the time of all of an FMU's calls, from :func:`time_fmi_calls`' record."""
    out = {}
    for (name, _), (seconds, _) in calls.items():
        out[name] = out.get(name, 0.0) + seconds
    return out
