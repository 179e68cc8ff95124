"""FMU state: getFMUstate / setFMUstate and serialisation continue a run bit-identically.

Every FMU declares canGetAndSetFMUstate and canSerializeFMUstate, so both must be true, internal
state included (SPEC 8: pythonfmu saves only registered variables unless told otherwise): the
vessel's integrator state, the PID integral, BCFAA's theta after adaptation. Each check compares
with ``==`` the outputs after continuing from a restored state against the uninterrupted run.
The same run restarted at t1 from the start values must differ, for every FMU with internal state:
otherwise the round trip would prove nothing.
"""

import pytest

from .fmiharness import run, signals
from .test_lifecycle import START

K1, K2 = 15, 15  # steps before the snapshot, steps after it
H = 0.1
HAS_INTERNAL_STATE = {"vessel": True, "environment": False, "controller_pid": True, "controller_bcfaa": True,
                      "thrusters": True}


def _reference(fmu, name, instance):
    """(instance at t1 with its state, t1, outputs of the uninterrupted run from t1 on)."""
    u = signals(fmu.inputs)
    inst = instance(fmu, name="original").start(START[name])
    times, _ = run(inst, [H] * K1, u)
    t1 = times[-1]
    state = inst.fmu.getFMUstate()
    after = _continue(inst, t1, u)
    return inst, state, t1, after, u


def _continue(inst, t1, u):
    return run(inst, [H] * K2, u, t0=t1)[1]


@pytest.fixture(autouse=True)
def _declared(fmu):
    cs = fmu.md.coSimulation
    if not (cs.canGetAndSetFMUstate and cs.canSerializeFMUstate):
        pytest.skip("the FMU does not declare the FMU-state capabilities")


def test_set_state_continues_identically(fmu, name, instance):
    inst, state, t1, after, u = _reference(fmu, name, instance)
    inst.fmu.setFMUstate(state)
    assert _continue(inst, t1, u) == after
    inst.fmu.setFMUstate(state)  # a state can be set again and again
    assert _continue(inst, t1, u) == after
    inst.fmu.freeFMUstate(state)


def test_serialized_state_continues_identically_in_another_instance(fmu, name, instance):
    """Serialise, deserialise into a second instance and continue there: the second instance has
    default start values and is only instantiated (the state brings the parameters along)."""
    inst, state, t1, after, u = _reference(fmu, name, instance)
    data = inst.fmu.serializeFMUstate(state)
    assert isinstance(data, (bytes, bytearray)) and len(data) > 0

    other = instance(fmu, name="restored")  # instantiated only
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(data))
    assert _continue(other, t1, u) == after

    initialised = instance(fmu, name="restored_initialised").start()  # default start values
    initialised.fmu.setFMUstate(initialised.fmu.deSerializeFMUstate(data))
    assert _continue(initialised, t1, u) == after

    same = inst  # and back into the original, which has run on meanwhile
    same.fmu.setFMUstate(same.fmu.deSerializeFMUstate(data))
    assert _continue(same, t1, u) == after


def test_state_includes_internal_state(fmu, name, instance):
    """A fresh start at t1 with the same start values and inputs is *not* the continued run for
    FMUs with internal state (integrator, integral, theta): the state carries it."""
    _, _, t1, after, u = _reference(fmu, name, instance)
    fresh = instance(fmu, name="fresh_at_t1").start(START[name], t0=t1)
    restarted = _continue(fresh, t1, u)
    if HAS_INTERNAL_STATE[name]:
        assert restarted != after
    else:
        assert restarted == after  # memoryless: nothing to carry


def test_state_taken_before_initialisation(fmu, name, instance):
    """A state taken in Instantiated (start values set, not initialised) restores there too."""
    u = signals(fmu.inputs)
    a = instance(fmu, name="pre")
    a.set_start(START[name])
    state = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
    b = instance(fmu, name="pre_restored")
    b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(state))
    for inst in (a, b):
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
    expected = run(instance(fmu, name="plain").start(START[name]), [H] * 5, u)[1]
    assert run(a, [H] * 5, u)[1] == expected
    assert run(b, [H] * 5, u)[1] == expected
