"""The sensors and observer FMUs through FMPy: the same numbers as the pure modules (same seed, same
bits), FMU state round trip, refusal of non-finite inputs, the variable contract."""

import math

import numpy as np
import pytest

from dpcosim import observer, sensors, vessel
from dpcosim.variables import BIAS, ENV_LOAD_HAT, ESTIMATE, MEASUREMENT, STATE, THRUST, WF_ESTIMATE, WIND_FF

WF_IN = ("x_wf", "y_wf", "psi_wf", "wind_speed_true", "wind_direction_true")
OBS_OUT = ESTIMATE + BIAS + WF_ESTIMATE + ("obs_status",) + WIND_FF + ENV_LOAD_HAT


def truth(k, h=0.1):
    t = k * h
    return dict(x=2 * math.sin(0.01 * t), y=0.05 * t, psi=0.1 + 0.001 * t, u=0.1, v=-0.05, r=0.001,
                x_wf=0.5 * math.sin(0.7 * t), y_wf=0.3 * math.cos(0.7 * t), psi_wf=0.002 * math.sin(0.7 * t),
                wind_speed_true=13.8, wind_direction_true=0.5)


def test_sensors_fmu_equals_pure_module_and_restores_state(slave):
    s = slave("sensors", {"seed": 7, "dropout_start": 3.0, "dropout_duration": 2.0})
    pure = sensors.SensorSuite(seed=7, h=0.1, dropout=(3.0, 2.0))
    got, want = [], []
    for k in range(80):
        tr = truth(k)
        s.set(**tr)
        got.append(s.get(*MEASUREMENT))
        got.append(s.get(*MEASUREMENT))            # read twice: nothing moves
        o = pure.measure(k, [tr[n] for n in STATE], [tr["x_wf"], tr["y_wf"], tr["psi_wf"]],
                         [tr["wind_speed_true"], tr["wind_direction_true"]])
        want += [np.array([o["x"], o["y"], o["psi"], o["pos_valid"], o["wind_speed_rel"], o["wind_angle_rel"]])] * 2
        s.step(k * 0.1, 0.1)
        if k == 39:
            state = s.fmu.getFMUstate()
    np.testing.assert_array_equal(np.array(got), np.array(want))
    valid = np.array(got)[::2, 3]
    assert valid[:2].tolist() == [0, 0] and valid[35:45].tolist() == [0] * 10 and valid[60] == 1
    s.fmu.setFMUstate(state)
    again = []
    for k in range(40, 80):
        s.set(**truth(k))
        again.append(s.get(*MEASUREMENT))
        s.step(k * 0.1, 0.1)
    s.fmu.freeFMUstate(state)
    np.testing.assert_array_equal(np.array(again), np.array(got)[80::2])


def test_observer_fmu_equals_pure_module_and_restores_state(slave):
    o = slave("observer")
    p = observer.tune(vessel.M_PAPER, vessel.D_PAPER, 8.5)
    obs = observer.PassiveObserver(p, h=0.1, substeps=2)
    ff = observer.WindFeedforward(T_f=20.0)
    st, filt, started = observer.ObserverState(), np.zeros(2), False
    rng = np.random.default_rng(1)
    inputs = [dict(x_meas=1 + rng.normal(), y_meas=2 + rng.normal(), psi_meas=0.1 + 0.01 * rng.normal(),
                   pos_valid=float(k >= 3 and not 50 <= k < 60), tau_x=1e5 * rng.normal(), tau_y=1e5 * rng.normal(),
                   tau_n=1e7 * rng.normal(), wind_speed_rel=12 + rng.normal(), wind_angle_rel=0.3 + 0.1 * rng.normal())
              for k in range(100)]
    got = []
    for k, u in enumerate(inputs):
        o.set(**u)
        got.append(o.get(*OBS_OUT))
        o.step(k * 0.1, 0.1)
        if k == 49:
            state = o.fmu.getFMUstate()
    got.append(o.get(*OBS_OUT))
    got = np.array(got)
    # the pure module, step by step, as the FMU documents
    status = []
    for k, u in enumerate(inputs):
        tff = ff.load(filt) if started else np.zeros(3)
        y = np.array([u["x_meas"], u["y_meas"], u["psi_meas"]])
        valid = u["pos_valid"] >= 0.5
        if not st.started and not valid:
            st = observer.ObserverState(st.xi, np.array([0.0, 0.0, y[2]]), st.b, st.nu, False)
        st = obs.step(st, y, valid, np.array([u["tau_x"], u["tau_y"], u["tau_n"]]) + tff)
        filt = ff.update(filt, u["wind_speed_rel"], u["wind_angle_rel"], started)
        started = True
        status.append(0.0 if (st.started and valid) else 1.0)
    np.testing.assert_allclose(got[-1, :6], np.r_[st.eta, st.nu], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(got[-1, 6:9], observer.rotation(st.eta[2]).T @ st.b, rtol=1e-12)
    np.testing.assert_allclose(got[-1, 13:16], ff.load(filt), rtol=1e-13)
    np.testing.assert_allclose(got[-1, 16:19], got[-1, 13:16] + got[-1, 6:9], rtol=1e-13)
    assert got[1:, 12].tolist() == status                 # obs_status: the last step's
    assert status[:3] == [1, 1, 1] and status[50:60] == [1] * 10 and status[60] == 0
    o.fmu.setFMUstate(state)
    again = []
    for k in range(50, 100):
        o.set(**inputs[k])
        again.append(o.get(*OBS_OUT))
        o.step(k * 0.1, 0.1)
    o.fmu.freeFMUstate(state)
    np.testing.assert_array_equal(np.array(again), got[50:100])


@pytest.mark.parametrize("name, var", [("observer", "x_meas"), ("observer", "tau_y"), ("sensors", "psi")])
def test_non_finite_inputs_refused_with_a_message(slave, name, var):
    from fmpy.fmi1 import FMICallException
    s = slave(name)
    before = s.get(var)[0]
    with pytest.raises(FMICallException):        # the base logs "refused non-finite value nan for <var>"
        s.set(**{var: math.nan})
    assert s.get(var)[0] == before               # nothing was set
    if name == "observer":                       # the pure observer names them too
        p = observer.tune(vessel.M_PAPER, vessel.D_PAPER, 8.5)
        with pytest.raises(ValueError, match="refuses non-finite inputs"):
            observer.PassiveObserver(p).step(observer.ObserverState(), [math.nan, 0, 0], True, np.zeros(3))


def test_contract_no_feedthrough_in_the_observer(fmus):
    from fmpy import read_model_description
    md = read_model_description(str(fmus["observer"]))
    ins = sorted(v.name for v in md.modelVariables if v.causality == "input")
    assert ins == sorted(MEASUREMENT + THRUST)
    assert all(not u.dependencies for u in md.outputs)
    md = read_model_description(str(fmus["sensors"]))
    assert sorted(v.name for v in md.modelVariables if v.causality == "input") == sorted(STATE + WF_IN)


@pytest.mark.parametrize("name", ["sensors", "observer"])
def test_fmpy_validate_reports_no_problem(fmus, name):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmus[name])) == []
