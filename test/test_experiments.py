"""The paper's experiments in-process (10 s, 1 ms): the claims, the fairness rules, the outputs."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from reconfig_insmc.core.controllers import INSMCGains, SMCGains
from reconfig_insmc.analysis.report_tables import (
    HELD_OFFSET_FRACTION,
    HELD_OFFSET_MIN_RAD,
    claims,
    held_offsets,
)
from reconfig_insmc.analysis.experiments import (
    SMC_GAIN_GRID,
    constraint_jacobian,
    constraint_tie,
    friction_estimates,
    metrics_for,
    sliding_ratio,
    sliding_thresholds,
    torque_estimate_errors,
    vgsta_bound,
    with_gains,
)
from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.controllers import INSMCController, JointReference, ModuleMeasurement
from reconfig_insmc.core.plant import Plant
from reconfig_insmc.core.simulation import ClosedLoop, load_timeseries, simulate
from reconfig_insmc.core.trajectory import ReferenceGenerator
from test_controllers import _one_module


def _insmc(m):
    """Return the INSMC gains of module ``m`` of an arm description."""
    return INSMCGains.from_params(m.gains["insmc"])


def _smc(m):
    """Return the SMC gains of module ``m`` of an arm description."""
    return SMCGains.from_params(m.gains["smc"])


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in ("a", "b"):
        cfg = load_arm_config(name)
        paper = with_gains(cfg, "insmc", initialization="paper")
        runs = (("smc", cfg), ("insmc", cfg), ("insmc_paper", paper))
        for label, c in runs:
            kind = label.split("_")[0]
            arrays, events, counters = simulate(c, kind, 10.0)
            assert counters["aborted"] is None
            out[(cfg.name, label)] = (
                arrays,
                metrics_for(c, kind, arrays, [e.as_dict() for e in events], 10.0),
            )
    return out


@pytest.mark.parametrize("cfg", ["A", "B"])
def test_insmc_chatters_much_less_on_every_joint(results, cfg):
    c = claims(results[(cfg, "smc")][1], results[(cfg, "insmc")][1])
    assert c["min_tv_ratio"] > 4.0


@pytest.mark.parametrize("cfg", ["A", "B"])
def test_insmc_removes_its_initial_motor_side_error(results, cfg):
    """
    Check that INSMC ends below 30 % of its initial motor-side error (the issue's acceptance).

    The mean motor-side error of the second half, on every joint that starts above 1e-4 rad
    (the static drive torsion); the paper's z(0) = -e(0) keeps nearly all of it.
    """
    arrays, m = results[(cfg, "insmc")]
    offsets = held_offsets(m)
    assert offsets, "no joint starts above the threshold: the check would be empty"
    # the initial error in metrics.json is the first sample of the series (independent check)
    theta = arrays["theta_m"][0] / np.array([100.0, 100.0])
    e0 = theta - arrays["q_ref"][0]
    for o in offsets:
        i = [j["name"] for j in m["joints"]].index(o["name"])
        assert o["initial_rad"] == pytest.approx(e0[i], rel=1e-12)
        assert abs(o["kept"]) < HELD_OFFSET_FRACTION
    assert claims(results[(cfg, "smc")][1], m)["insmc_initial_error_removed"]
    for o in held_offsets(results[(cfg, "insmc_paper")][1]):
        assert o["kept"] > 0.9  # the print's initialization holds it


def test_held_offset_threshold_is_the_documented_one():
    assert (HELD_OFFSET_FRACTION, HELD_OFFSET_MIN_RAD) == (0.3, 1e-4)


@pytest.mark.parametrize("key", [("A", "smc"), ("A", "insmc"), ("B", "smc"), ("B", "insmc")])
def test_runs_stay_on_the_constraint_without_events(results, key):
    arrays, m = results[key]
    assert m["constraint"]["max_violation_m"] < 1e-6
    assert m["events"] == []
    assert m["constraint"]["force_rms_n"] > 0.5  # the wall is really pushed against
    assert np.all(np.isfinite(arrays["u"]))


@pytest.mark.parametrize("cfg", ["A", "B"])
def test_smc_slides_at_its_shipped_gains(results, cfg):
    """Check that each module type's K slides: RMS(s) <= b K h, and not one grid step lower."""
    arrays, _ = results[(cfg, "smc")]
    c = load_arm_config(cfg.lower())
    ratios = sliding_ratio(c, arrays)
    assert all(r <= 1.0 for r in ratios), ratios
    # one grid step below the threshold the shoulder does not slide (the threshold is real)
    below = [k for k in SMC_GAIN_GRID if k < 0.99 * _smc(c.modules[0]).gain_nm][-1]
    low = with_gains(c, "smc", gain_nm=below)
    arr, _, _ = simulate(low, "smc", 10.0)
    assert sliding_ratio(low, arr)[0] > 1.0


def test_sliding_ratio_is_the_controllers_own_surface(cfg_a):
    """sliding_ratio rebuilds s = de + lambda e from the stored series as SMC computed it."""
    loop = ClosedLoop(cfg_a, "smc")
    s, rows = [], []
    for k in range(300):
        t, meas, refs = loop.observe(k)
        u = [c.step(m, r, t) for c, m, r in zip(loop.controllers, meas, refs)]
        s.append([c.terms["s"] for c in loop.controllers])
        rows.append(loop.apply(k, u, meas))
    arrays = {key: np.array([r[key] for r in rows]) for key in ("theta_m", "dtheta_m", "q_ref")}
    arrays["dq_ref"] = np.array([r["dq_ref"] for r in rows])
    s = np.array(s)
    h = cfg_a.simulation.control_period
    for i, m in enumerate(cfg_a.modules):
        expect = np.sqrt(np.mean(s[:, i] ** 2)) / (m.nominal.b * _smc(m).gain_nm * h)
        assert sliding_ratio(cfg_a, arrays)[i] == pytest.approx(expect, rel=1e-9)


def test_sliding_thresholds():
    rows = [
        {"K": k, "type": t, "ratio": r}
        for k, t, r in [
            (0.01, "x", 5.0), (0.01, "x", 3.0), (0.02, "x", 0.9), (0.02, "x", 1.2),
            (0.04, "x", 0.8), (0.04, "x", 0.9), (0.08, "x", 0.7), (0.08, "x", 0.7),
            (0.01, "y", 0.5), (0.02, "y", 1.5), (0.04, "y", 0.9), (0.08, "y", 0.9),
            (0.01, "z", 2.0), (0.02, "z", 2.0), (0.04, "z", 2.0), (0.08, "z", 1.1),
        ]
    ]
    # x: both joints slide from 0.04 on; y: slides at 0.01 but not at 0.02, so from 0.04 on
    assert sliding_thresholds(rows) == {"x": 0.04, "y": 0.04, "z": None}


def test_shipped_gains_follow_their_stated_rules():
    """docs/parameters.md, section 6: every value below is computed from its rule here."""
    for name in ("a", "b", "c3"):
        cfg = load_arm_config(name)
        h = cfg.simulation.control_period
        for m in cfg.modules:
            g = _insmc(m)
            assert h * g.sigma1 * g.epsilon1 == pytest.approx(0.2)  # the discrete s1 filter
            assert g.sigma2 == pytest.approx(cfg.task.omega / g.epsilon1)  # equal lag terms
            assert g.sigma1 > 0.55  # above the largest reference speed of A, B and C3
            gamma = (g.k3 / g.epsilon_s) ** 2 / (10.0 * m.nominal.b)
            assert g.adaptation_gain[:3] == pytest.approx((gamma,) * 3, rel=0.01)
            assert g.adaptation_gain[3] == 0.0
            assert g.initialization == "converging"
            assert _smc(m).lam == pytest.approx(g.k1 - g.k2)
            assert any(_smc(m).gain_nm == pytest.approx(k, rel=1e-3) for k in SMC_GAIN_GRID)


def test_reference_speed_stays_below_sigma1():
    """sigma1 > max |dy_r| (derivation note), checked on the references of A, B and C3."""
    for name in ("a", "b", "c3"):
        cfg = load_arm_config(name)
        ref = ReferenceGenerator(cfg)
        top = max(np.max(np.abs(ref(t)[1])) for t in np.arange(0.0, 10.0, 0.01))
        assert top < _insmc(cfg.modules[0]).sigma1 / 3


def test_constraint_jacobian_against_finite_differences(cfg_b):
    ref = ReferenceGenerator(cfg_b)
    q = ref(2.3)[0]
    n = np.asarray(cfg_b.constraint.normal)
    d = 1e-6
    fd = [
        n @ (ref.end_effector(q + d * e) - ref.end_effector(q - d * e)) / (2 * d)
        for e in np.eye(2)
    ]
    assert constraint_jacobian(cfg_b, q[None, :])[0] == pytest.approx(fd, rel=1e-7)


@pytest.mark.parametrize("cfg", ["A", "B"])
def test_the_wall_ties_the_two_link_errors(results, cfg):
    """dq1 = -(J_n2/J_n1) dq2 to first order: the residual is far below the error itself."""
    arrays, _ = results[(cfg, "insmc")]
    tie = constraint_tie(load_arm_config(cfg.lower()), arrays)
    assert tie["residual"] < 1e-2
    assert constraint_tie(load_arm_config("c3"), arrays) is None


def test_friction_estimates_replay_the_run(results, cfg_a):
    """Replayed, INSMC gives the recorded commands bit for bit: its estimates are the run's."""
    arrays, _ = results[("A", "insmc")]
    est = friction_estimates(cfg_a, arrays)
    assert np.array_equal(est["u"], arrays["u"])
    assert est["estimate"].shape == (len(arrays["t"]), 2, 3)
    # Gamma > 0: the estimates move away from the nominal values
    assert np.max(np.abs(est["estimate"][-1] - est["nominal"])) > 1e-4
    assert est["true"][0] == pytest.approx([0.020, 0.030, 0.015])


def test_end_effector_error_components(results):
    """Along the path, plus the rest, make up the norm; on planar A the error is along the path."""
    for key in (("A", "insmc"), ("B", "smc")):
        arrays, m = results[key]
        cfg = load_arm_config(key[0].lower())
        v = arrays["ee"] - arrays["ee_ref"]
        u = np.asarray(cfg.task.direction)
        along = float(np.sqrt(np.mean((v @ u) ** 2)))
        assert m["end_effector"]["along_path_rms_error_m"] == pytest.approx(along, rel=1e-12)
        assert m["end_effector"]["along_path_rms_error_m"] <= m["end_effector"]["rms_error_m"]
    ma = results[("A", "insmc")][1]["end_effector"]
    assert ma["along_path_rms_error_m"] == pytest.approx(ma["rms_error_m"], rel=1e-6)


def test_simulate_cli_writes_metrics_and_timeseries(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "reconfig_insmc.cli",
            "simulate",
            "--config",
            "b",
            "--controller",
            "smc",
            "--duration",
            "0.5",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert {
        "config",
        "controller",
        "duration_s",
        "control_period_s",
        "joints",
        "constraint",
        "end_effector",
        "events",
    } <= set(m)
    assert m["config"] == "B" and m["controller"] == "smc" and m["duration_s"] == 0.5
    for j in m["joints"]:
        assert {
            "name",
            "rms_error_rad",
            "max_error_rad",
            "motor_rms_error_rad",
            "motor_mean_error_rad",
            "motor_initial_error_rad",
            "torque_tv_nm_per_s",
            "torque_rms_nm",
        } <= set(j)
    assert {"max_violation_m", "force_rms_n", "force_max_n"} <= set(m["constraint"])
    assert {"rms_error_m", "along_path_rms_error_m"} <= set(m["end_effector"])
    arrays, meta = load_timeseries(tmp_path / "timeseries.npz")
    assert arrays["u"].shape == (500, 2) and meta["controller"] == "smc"
    # the metrics are those of the stored series (recomputed independently here)
    err = arrays["q"][:, 0] - arrays["q_ref"][:, 0]
    assert m["joints"][0]["rms_error_rad"] == pytest.approx(
        float(np.sqrt(np.mean(err**2))), rel=1e-12
    )
    tv = np.sum(np.abs(np.diff(arrays["u"][:, 1]))) / 0.5
    assert m["joints"][1]["torque_tv_nm_per_s"] == pytest.approx(tv, rel=1e-12)
    merr = arrays["theta_m"][250:, 1] / 100.0 - arrays["q_ref"][250:, 1]
    assert m["joints"][1]["motor_mean_error_rad"] == pytest.approx(float(np.mean(merr)), rel=1e-9)


def test_report_inprocess_cli_puts_the_end_effector_first(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.cli", "report", "--backend", "inprocess",
         "--duration", "0.3", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "metrics.md").read_text()
    first_row = [ln for ln in md.splitlines() if ln.startswith("| A |")][0]
    assert "end-effector RMS error" in first_row
    assert "INSMC, paper's z(0)" in md
    for f in ("fig1_smc.png", "fig2_insmc.png", "fig3_constraint.png", "fig6_adaptation.png"):
        assert (tmp_path / f).stat().st_size > 1000
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["variants"]["A"]) == {"insmc_paper"}
    v = json.loads((tmp_path / "A_insmc_paper" / "metrics.json").read_text())
    assert v["variant"] == "insmc_paper" and v["controller"] == "insmc"


def test_smc_sweep_cli(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.cli", "smc-sweep", "--configs", "a",
         "--gains", "0.01", "0.2", "--duration", "0.5", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "smc_gain_sweep.json").read_text())
    assert len(data["rows"]) == 4 and {r["K"] for r in data["rows"]} == {0.01, 0.2}
    assert set(data["thresholds"]) == {"hd25_shoulder", "hd17_elbow"}
    assert (tmp_path / "fig_smc_sweep.png").stat().st_size > 1000
    bad = subprocess.run(
        [sys.executable, "-m", "reconfig_insmc.cli", "smc-sweep", "--configs", "nosuch",
         "--out", str(tmp_path / "x")],
        capture_output=True, text=True, timeout=120,
    )
    assert bad.returncode == 2
    assert bad.stderr.startswith("error: ") and len(bad.stderr.strip().splitlines()) == 1


def test_torque_estimate_is_exact_without_the_ripple_and_with_true_parameters(cfg_a):
    """
    Check the split of the torque-estimate error against the plant's own drive model.

    With no kinematic error in the plant, the 'ripple only' estimate (true parameters, true
    tau_w) inverts the plant's drive torque exactly; the controller's estimate does not.
    """
    mods = tuple(
        dataclasses.replace(
            m, harmonic_drive=dataclasses.replace(m.harmonic_drive, kinematic_error=0.0)
        )
        for m in cfg_a.modules
    )
    cfg = dataclasses.replace(cfg_a, modules=mods)
    arrays, _, _ = simulate(cfg, "insmc", 0.3)
    rows = torque_estimate_errors(cfg, arrays)
    for r in rows:
        assert r["kinematic_error"] < 1e-6
        assert 0.03 < r["parameters"] < 0.3  # the 10-20 % nominal mismatch of the catalogue
    with_ripple = torque_estimate_errors(cfg_a, simulate(cfg_a, "insmc", 0.3)[0])
    assert all(r["kinematic_error"] > 0.1 for r in with_ripple)


def test_replayed_perturbation_is_the_known_disturbance(cfg_a):
    """
    Check the replayed s2-channel perturbation against a known motor disturbance d.

    On one joint with truth = nominal and no coupling it is b d (the derivation note's s2
    identity); vgsta_bound's RMS of its derivative is then b * 0.05 * 25 / sqrt(2).
    """
    cfg, mod, h = _one_module(cfg_a)
    plant = Plant(cfg, constrained=False)
    ctrl = INSMCController(mod.nominal, _insmc(mod), h)
    gam, b = mod.gear_ratio, mod.nominal.b
    plant.set_state([0.0], [0.3], [0.0], [gam * 0.3 + 0.2])
    keys = ("t", "q", "dq", "theta_m", "dtheta_m", "q_ref", "dq_ref", "ddq_ref", "u")
    rec = {k: [] for k in keys}
    n = 70000  # 1.4 s at h = 2e-5; the reference never reverses (the plant's smooth sign)
    for k in range(n):
        t = k * h
        q, dq = plant.link_state()
        th, dth = plant.motor_state()
        ref = JointReference(
            0.3 * t + 0.05 * math.sin(3 * t), 0.3 + 0.15 * math.cos(3 * t), -0.45 * math.sin(3 * t)
        )
        u = ctrl.step(ModuleMeasurement(q[0], dq[0], th[0], dth[0]), ref, t)
        for key, v in zip(keys, (t, q, dq, th, dth, [ref.position], [ref.velocity],
                                 [ref.acceleration], [u])):
            rec[key].append(v)
        plant.advance([u + 0.05 * math.sin(25 * t)], t, t + h)
    arrays = {k: np.array(v, dtype=float).reshape(n, -1) for k, v in rec.items()}
    arrays["t"] = arrays["t"][:, 0]
    rep = friction_estimates(cfg, arrays)
    assert np.array_equal(rep["u"], arrays["u"])
    tmid = arrays["t"][:-1] + 0.5 * h
    expect = b * 0.05 * np.sin(25 * tmid)
    d = rep["perturbation"][:, 0]
    assert np.max(np.abs(d - expect)[100:]) < 0.02 * np.max(np.abs(expect))
    bound = vgsta_bound(cfg, rep)[0]
    assert bound["ddot_rms"] == pytest.approx(b * 0.05 * 25 / math.sqrt(2), rel=0.05)


def test_friction_estimates_are_the_adaptive_term_the_controller_applies(cfg_a):
    """
    Check the sign and scale of the friction estimates against the command.

    With rho_n = 0, Y (estimate - nominal) is the term Y u0^2 that INSMC adds (eq. 24).
    """
    from reconfig_insmc.core.friction import friction_regressor

    cfg = with_gains(cfg_a, "insmc", rho_n=(0.0,) * 4)
    loop = ClosedLoop(cfg, "insmc")
    keys = ("q", "dq", "theta_m", "dtheta_m", "q_ref", "dq_ref", "ddq_ref", "u")
    rows, yu0 = [], []
    for k in range(600):
        t, meas, refs = loop.observe(k)
        u = [c.step(m, r, t) for c, m, r in zip(loop.controllers, meas, refs)]
        yu0.append([c.terms["yu0"] for c in loop.controllers])
        row = loop.apply(k, u, meas)
        row["u"] = u
        rows.append(row)
    arrays = {key: np.array([r[key] for r in rows], dtype=float) for key in keys}
    arrays["t"] = np.array([r["t"] for r in rows])
    est = friction_estimates(cfg, arrays)
    assert np.array_equal(est["u"], arrays["u"])
    yu0 = np.array(yu0)
    assert np.max(np.abs(yu0[1:])) > 1e-6  # the adaptive term is really there
    for i, m in enumerate(cfg.modules):
        fr = m.nominal.friction
        for k in range(1, 600):
            Y = friction_regressor(arrays["dtheta_m"][k, i] / m.gear_ratio, fr.f_s, fr.f_tau)
            # the estimate after step k's update is the one applied at step k + 1
            applied = est["estimate"][k - 1, i] - est["nominal"][i]
            assert float(np.dot(Y[:3], applied)) == pytest.approx(yu0[k, i], rel=1e-9, abs=1e-15)
