"""Bad input: refused with an error status and a log message, never a crash, never silently taken.

Everything here runs in a child process (``driver.py``). What pythonfmu 0.7.0 lets an FMU return
(docs/fmu-conformance.md): a setter can only fail by raising, which the host sees as fmi2Fatal; a
doStep can only fail by returning False, which the host sees as fmi2Discard. Both are refusals an
FMI host must act on (FMPy raises FMICallException); the FMU logs the reason with fmi2Error status
first. The FMU itself stays consistent: the refused call changed nothing and the run goes on.
"""

import math

import pytest

from .fmiharness import DISCARD, ERROR, FATAL, OK

SETTER_REFUSAL = FATAL   # pythonfmu 0.7.0: an exception in a setter -> fmi2Fatal
STEP_REFUSAL = DISCARD   # pythonfmu 0.7.0: do_step returning False -> fmi2Discard


@pytest.fixture
def bad(built, name, driver):
    return driver("bad_input", fmu=str(built[name]))


def _error_logged(log, *words):
    """An fmi2Error message containing all ``words``."""
    return any(status == ERROR and all(w in msg for w in words) for status, _, msg in log)


def _cases(bad, prefix):
    cases = {k: v for k, v in bad.items() if k.startswith(prefix)}
    assert cases, f"no {prefix!r} cases"
    return cases


def test_non_finite_inputs_are_refused(bad):
    for label, r in _cases(bad, "setReal ").items():
        if "fixed parameter" in label:
            continue
        assert r["status"] == SETTER_REFUSAL, label
        assert _error_logged(r["log"], "refused non-finite value"), (label, r["log"])
        assert r["unchanged"], f"{label}: the refused value was applied"
        assert r["continues"] and r["finite"], label


def test_fixed_parameters_are_refused_after_initialisation(bad):
    (label, r), = [(k, v) for k, v in bad.items() if "fixed parameter" in k]
    assert r["status"] == SETTER_REFUSAL
    assert _error_logged(r["log"], "refused to set fixed parameter", "after initialisation"), r["log"]
    assert r["unchanged"] and r["continues"]


def test_non_positive_and_non_finite_steps_are_refused(bad):
    cases = _cases(bad, "doStep h=")
    assert set(cases) == {f"doStep h={h}" for h in (0.0, -0.1, math.nan, math.inf)}
    for label, r in cases.items():
        assert r["status"] == STEP_REFUSAL, label
        assert _error_logged(r["log"], "refused step size"), (label, r["log"])
        assert r["unchanged"] and r["continues"], label
        assert r["last_successful_time"] == pytest.approx(0.2), label  # nothing was done


def test_wrong_current_time_is_refused(bad):
    cases = _cases(bad, "doStep t=")
    assert len(cases) == 4
    for label, r in cases.items():
        assert r["status"] == STEP_REFUSAL, label
        assert _error_logged(r["log"], "refused doStep at t ="), (label, r["log"])
        assert r["unchanged"] and r["continues"], label


def test_step_before_initialisation_is_refused(bad):
    r = bad["doStep before initialisation"]
    assert r["status"] == STEP_REFUSAL
    assert _error_logged(r["log"], "refused doStep before initialisation"), r["log"]


PERCENT = "%s%s%s%s%s%s%s%s%n%%"  # a printf format: garbage or a crash if it ever reaches one raw


def test_percent_in_log_messages_is_safe(built, name, fmu, driver):
    """'%' reaches the log through the instance name (every refusal names it) and, for the
    environment, through its String parameter, refused at initialisation and by getReal before it
    with a message quoting the value: the message arrives literally, the process survives."""
    strings = {v.name: f"bad{PERCENT}" for v in fmu.md.modelVariables
               if v.type == "String" and v.causality == "parameter"}
    result = driver("percent", fmu=str(built[name]), instance_name=f"inst{PERCENT}", string_values=strings)
    status, log = result["step"]
    assert status == STEP_REFUSAL
    assert any(msg.startswith(f"inst{PERCENT}: refused step size") for _, _, msg in log), log
    for var, value in strings.items():
        for when in ("init", "get"):
            status, log = result[f"{when}:{var}"]
            assert status == SETTER_REFUSAL, when
            assert _error_logged(log, repr(value)), (when, log)
    if name == "environment":
        assert strings == {"disturbance": f"bad{PERCENT}", "wave_amplitude_rule": f"bad{PERCENT}",
                           "sea": f"bad{PERCENT}"}


def test_extraction_to_a_path_with_spaces(built, name, fmu, instance, tmp_path, driver):
    where = tmp_path / "tmp dir with spaces" / f"{name} fmu"
    result = driver("extract_to", fmu=str(built[name]), unzipdir=str(where))
    assert result["dir"] == str(where)
    from .fmiharness import run, signals

    assert result["rows"] == run(instance(fmu).start(), [0.1] * 5, signals(fmu.inputs))[1]


@pytest.mark.parametrize("special", ["#", "%41", "\u00e9"], ids=["hash", "percent", "e-acute"])
def test_other_percent_encoded_path_characters_crash_instantiate(built, name, tmp_path, special):
    """Known limitation (SPEC 8, docs/fmu-conformance.md): pythonfmu 0.7.0 decodes only '%20' of the
    resource URI, so a folder whose URI needs any other escape ('#' -> %23, '%' -> %25, non-ASCII)
    makes fmi2Instantiate look in a folder that does not exist, and the process dies (SIGSEGV).
    This test demonstrates the documented behaviour in a child process; if it ever fails because
    the child survives, pythonfmu has fixed it: update the documentation."""
    from .conftest import run_driver

    where = tmp_path / f"dir{special}x" / name
    code, result, stderr = run_driver("extract_to", fmu=str(built[name]), unzipdir=str(where))
    assert code != 0 and result is None, "instantiate now works here: update docs/fmu-conformance.md"
    assert code < 0, f"expected a crash by signal, got exit status {code}: {stderr[-2000:]}"


def test_refusals_by_exception_do_not_corrupt_the_process(built, name, driver):
    """pythonfmu 0.7.0 can fail a setter or setFMUstate only through a Python exception, after
    which it releases the slave instance, its class and its log queue once too often: without the
    base class's compensation 40 refusals free the live instance and the process segfaults. Here:
    120 refusals (non-finite input, fixed parameter after initialisation, bytes that are no FMU
    state), all fmi2Fatal with a log message, reference counts unchanged, the run goes on."""
    result = driver("refcounts", fmu=str(built[name]), n=40)
    assert result["statuses"] == [SETTER_REFUSAL]
    assert result["calls"] == 120
    assert result["after"] == result["before"]
    assert len(result["rows"]) == 4
