"""Honest information (issue 23): in every catalogue system that is not marked as the paper's
true-state set-up, no controller input is wired from the vessel's state or the environment's true
load. Reads every system file through the loader (orchestration/system.py), extends resolved."""

import dataclasses

import pytest

from orchestration import system as system_mod

TRUE_STATE = "true state (paper's set-up)"
#: FMUs whose outputs a DP controller cannot measure: the plant's true state, the true loads, the sea
ORACLES = {"vessel", "environment"}
CONTROLLER_INPUTS = ("x", "y", "psi", "u", "v", "r", "tau_env_x", "tau_env_y", "tau_env_n")


def oracle_inputs(s):
    """Connections into a controller component from a vessel or environment component."""
    fmu = {name: c.fmu for name, c in s.components.items()}
    controllers = {n for n, f in fmu.items() if f.startswith("controller_")}
    bad = []
    for c in s.connections:
        src, dst = c.source.split(".", 1)[0], c.destination.split(".", 1)[0]
        if dst in controllers and fmu.get(src) in ORACLES:
            bad.append(f"{c.source} -> {c.destination}")
    return bad


def marked_true_state(s):
    return str(s.notes.get("information", "")).startswith(TRUE_STATE)


@pytest.mark.parametrize("name", system_mod.catalogue_names())
def test_unmarked_systems_give_no_controller_an_oracle_input(name):
    s = system_mod.load(name)
    if marked_true_state(s):
        assert oracle_inputs(s), f"{name} is marked as reading the true state but does not"
        return
    assert oracle_inputs(s) == [], f"{name}: controller input from the true state / true load"


def test_the_new_systems_are_honest_and_fully_wired():
    honest = [n for n in system_mod.catalogue_names() if "_sea" in n]
    assert {"bcfaa_sea", "pid_sea", "bcfaa_sea_nodelay", "pid_sea_nodelay", "bcfaa_sea_uncompensated",
            "pid_sea_uncompensated"} <= set(honest)
    for name in honest:
        s = system_mod.load(name)
        assert not marked_true_state(s), name
        assert s.notes["information"].startswith("honest"), name
        fed = {c.destination: c.source for c in s.connections}
        for var in CONTROLLER_INPUTS:                 # every controller input is wired, from the observer
            assert fed[f"controller.{var}"].startswith("observer."), (name, var)
        assert s.components["environment"].start["sea"] == "irregular"
        assert s.components["environment"].start["beaufort"] == 6
        assert fed["observer.tau_x"] == "thrusters.tau_x"          # the thrust that reaches the hull


def test_the_check_fails_on_an_oracle_wiring():
    """The checker itself: a paper system with its mark removed is caught; an honest system with its
    measurement wired back to the vessel is caught."""
    s = system_mod.load("bcfaa_svd")
    unmarked = dataclasses.replace(s, notes={})
    assert not marked_true_state(unmarked)
    assert "vessel.x -> controller.x" in oracle_inputs(unmarked)
    assert "environment.tau_env_x -> controller.tau_env_x" in oracle_inputs(unmarked)
    h = system_mod.load("pid_sea")
    rewired = tuple(dataclasses.replace(c, source="vessel.u") if c.destination == "controller.u" else c
                    for c in h.connections)
    assert oracle_inputs(dataclasses.replace(h, connections=rewired)) == ["vessel.u -> controller.u"]
    assert all(marked_true_state(system_mod.load(n)) for n in ("bcfaa_svd", "pid_sf_nodelay", "bcfaa_svd_thrusters"))
