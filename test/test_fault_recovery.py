"""A module's fault in one process: the held torque, the restart, the outcome, the CLI."""

import numpy as np
import pytest

from reconfig_insmc.analysis import fault_recovery as fr
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.law import BUMPLESS_BOUND_NM
from reconfig_insmc.core.simulation import clear_shared_tracks, simulate

STEPS = 300


@pytest.fixture(scope="module")
def cfg():
    return load_arm_config("a")


@pytest.fixture(scope="module")
def plain(cfg):
    clear_shared_tracks()
    arrays, _, _ = simulate(cfg, "insmc", STEPS * cfg.simulation.control_period)
    return arrays


def test_without_a_hold_or_a_restart_it_is_the_plain_closed_loop(cfg, plain):
    r = fr.restart_after_hold(cfg, "insmc", 1, 0, 0, None, STEPS)
    gamma = cfg.modules[1].nominal.gear_ratio
    assert r.aborted is None and len(r.error) == STEPS
    assert np.array_equal(r.u, plain["u"][:, 1])
    assert np.array_equal(r.error, plain["theta_m"][:, 1] / gamma - plain["q_ref"][:, 1])


def test_the_held_torque_is_the_last_command_before_the_fault(cfg, plain):
    k_lost, k_back = 100, 200
    r = fr.restart_after_hold(cfg, "insmc", 1, k_lost, k_back, "insmc", STEPS)
    assert np.array_equal(r.u[:k_lost], plain["u"][:k_lost, 1])  # the same run before it
    assert np.all(r.u[k_lost:k_back] == plain["u"][k_lost - 1, 1])
    # a bumpless restart (issue 28): its first command is the held torque, then its own
    assert abs(r.u[k_back] - r.u[k_back - 1]) <= BUMPLESS_BOUND_NM
    assert r.u[k_back + 1] != r.u[k_back]  # its controller commands again


def test_the_restart_is_a_fresh_controller_at_its_step(cfg, plain):
    """No hold, a restart at step 150: the same run before, another command at 150 (z(0))."""
    r = fr.restart_after_hold(cfg, "insmc", 1, 150, 150, "insmc", STEPS)
    assert np.array_equal(r.u[:150], plain["u"][:150, 1])
    assert r.u[150] != plain["u"][150, 1]
    smc = fr.restart_after_hold(cfg, "insmc", 1, 150, 150, "smc", STEPS)
    assert np.array_equal(smc.u[:150], r.u[:150]) and smc.u[150] != r.u[150]


def test_outcomes():
    err = np.array([0.5, 0.2, 0.01, 5e-4, -9e-4])
    assert fr.HeldRestart(0, 1, err, err, None).outcome(2) == "recovered"
    assert fr.HeldRestart(0, 1, err, err, None).outcome(1) == "not recovered"
    assert fr.HeldRestart(0, 1, err, err, None).outcome(9) == "not recovered"  # nothing left
    assert fr.HeldRestart(0, 1, err, err, object()).outcome(2) == "aborted"


def test_bad_steps_are_refused(cfg):
    with pytest.raises(ValueError, match="k_lost <= k_back"):
        fr.restart_after_hold(cfg, "insmc", 1, 20, 10, None, STEPS)


@pytest.mark.parametrize("argv,needle", [
    (["--config", "/nonexistent.yaml"], "nonexistent"),
    (["--module", "2"], "--module"),
    (["--hold", "0"], "--hold"),
])
def test_the_cli_names_a_bad_argument(argv, needle, capsys):
    assert fr.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
