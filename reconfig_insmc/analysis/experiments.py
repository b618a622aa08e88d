"""
The paper's experiments: configurations A and B, SMC against INSMC, figures and metrics.

Besides the four runs (through ROS 2 or in-process, bit for bit the same), the report runs
INSMC with the paper's literal initialization z(0) = -e(0) in-process (``insmc_paper``, the
variant that holds its initial error, docs/model.md D13), and replays the INSMC controllers on
their recorded inputs to show the friction-parameter estimates of eq. (28). The tables of
metrics.md are in :mod:`reconfig_insmc.analysis.report_tables`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import numpy as np
import pinocchio as pin

from reconfig_insmc.analysis.report_tables import claims, diagnostics_table, metrics_table
from reconfig_insmc.core import linalg
from reconfig_insmc.core.arm import build_arm_model
from reconfig_insmc.core.config import ArmConfig, load_arm_config
from reconfig_insmc.core.controllers import (
    INSMCController,
    INSMCGains,
    JointReference,
    ModuleMeasurement,
    VGSTAGains,
    vgsta_gains,
)
from reconfig_insmc.core.harmonic_drive import torque_estimate_clamped
from reconfig_insmc.core.registry import check_law_gains, law_names
from reconfig_insmc.core.metrics import compute_metrics
from reconfig_insmc.core.simulation import load_timeseries, save_timeseries, simulate

EXPERIMENT_CONFIGS = ("a", "b")
#: in-process variants run next to the experiments: name -> (law, changes to that law's gains)
VARIANTS = {"insmc_paper": ("insmc", {"initialization": "paper"})}


def experiment_controllers() -> tuple[str, ...]:
    """Return the laws the experiments and the Monte-Carlo run: every installed law."""
    return law_names()


def run_meta(cfg: ArmConfig, controller: str, duration: float, backend: str) -> dict:
    """Describe a run, for storage with its time series."""
    return {
        "config": cfg.name,
        "config_path": cfg.path,
        "controller": controller,
        "duration_s": duration,
        "control_period_s": cfg.simulation.control_period,
        "plant_step_s": cfg.simulation.plant_step,
        "backend": backend,
        "joint_names": [m.name for m in cfg.modules],
        "gear_ratios": [m.gear_ratio for m in cfg.modules],
        "task_direction": list(cfg.task.direction),
        "constraint_normal": list(cfg.constraint.normal),
    }


def metrics_for(
    cfg: ArmConfig, controller: str, arrays: dict, events: list[dict], duration: float
) -> dict:
    """Compute the metrics.json document of a run of ``cfg``."""
    return compute_metrics(
        arrays,
        config=cfg.name,
        controller=controller,
        joint_names=[m.name for m in cfg.modules],
        gear_ratios=[m.gear_ratio for m in cfg.modules],
        control_period=cfg.simulation.control_period,
        duration=duration,
        events=events,
        task_direction=cfg.task.direction,
    )


def write_run(
    out: Path,
    cfg: ArmConfig,
    controller: str,
    arrays: dict,
    events: list[dict],
    duration: float,
    backend: str,
    extra: dict | None = None,
) -> dict:
    """Write ``out/metrics.json`` and ``out/timeseries.npz``; return the metrics."""
    out.mkdir(parents=True, exist_ok=True)
    metrics = metrics_for(cfg, controller, arrays, events, duration)
    if extra:
        metrics.update(extra)
    meta = run_meta(cfg, controller, duration, backend)
    save_timeseries(out / "timeseries.npz", arrays, meta)
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    tmp.replace(out / "metrics.json")
    return metrics


def simulate_to(
    out: Path,
    cfg: ArmConfig,
    controller: str,
    duration: float,
    progress: Callable[[float, float], None] | None = None,
    extra: dict | None = None,
) -> dict:
    """Run one experiment in-process into ``out``."""
    arrays, events, counters = simulate(cfg, controller, duration, progress=progress)
    extra = dict(extra or {}, counters=counters)
    if counters["aborted"]:
        extra["aborted"] = True
    return write_run(
        out, cfg, controller, arrays, [e.as_dict() for e in events], duration, "inprocess", extra
    )


def load_run(out: Path) -> dict:
    """Read a run directory: {'arrays', 'meta', 'metrics'}."""
    arrays, meta = load_timeseries(out / "timeseries.npz")
    metrics = json.loads((out / "metrics.json").read_text())
    return {"arrays": arrays, "meta": meta, "metrics": metrics}


def with_gains(cfg: ArmConfig, law: str, **changes) -> ArmConfig:
    """Return ``cfg`` with ``changes`` (by parameter name) to every module's gains of ``law``."""
    mods = []
    for m in cfg.modules:
        g = check_law_gains(law, {**m.gains[law], **changes})
        mods.append(dataclasses.replace(m, gains={**m.gains, law: g}))
    return dataclasses.replace(cfg, modules=tuple(mods))


# --------------------------------------------------------------------------- the constraint tie
def constraint_jacobian(cfg: ArmConfig, q_link: np.ndarray) -> np.ndarray:
    """
    Return J_n = n^T J_p(q) (m/rad) at each row of ``q_link`` (shape (N, n)), the wall's row.

    On the wall n . p(q) = d(t), and the reference satisfies it too, so to first order the link
    errors obey J_n dq = 0: a 2-module arm has one free coordinate, dq1 = -(J_n2/J_n1) dq2.
    """
    arm = build_arm_model(cfg, with_rotors=False)
    model, data = arm.model, arm.model.createData()
    normal = np.asarray(cfg.constraint.normal, dtype=float)
    li = np.asarray(arm.link_q, dtype=int)
    out = np.empty_like(np.asarray(q_link, dtype=float))
    q = np.zeros(model.nq)
    for k, row in enumerate(np.asarray(q_link, dtype=float)):
        q[li] = row
        J = pin.computeFrameJacobian(model, data, q, arm.ee_frame, pin.LOCAL_WORLD_ALIGNED)
        out[k] = linalg.rows_dot(J[:3, li].T, normal)
    return out


def constraint_tie(cfg: ArmConfig, arrays: dict) -> dict | None:
    """
    For a 2-module arm: how tightly the wall ties joint 1's link error to joint 2's.

    Returns {'ratio_rms': RMS of J_n2/J_n1, 'residual': RMS(dq1 + (J_n2/J_n1) dq2) / RMS(dq1)}
    (a residual much below 1 means joint 1's error is joint 2's, seen through the wall), or
    None for other arms (C3 has two free coordinates, less one joint-space rule).
    """
    if cfg.n != 2:
        return None
    step = max(1, len(arrays["q"]) // 2000)  # 2000 samples are plenty for two RMS values
    q, dq = arrays["q"][::step], (arrays["q"] - arrays["q_ref"])[::step]
    jn = constraint_jacobian(cfg, q)
    ratio = jn[:, 1] / jn[:, 0]
    res = dq[:, 0] + ratio * dq[:, 1]
    return {
        "ratio_rms": float(np.sqrt(np.mean(ratio**2))),
        "residual": float(np.sqrt(np.mean(res**2)) / max(np.sqrt(np.mean(dq[:, 0] ** 2)), 1e-300)),
    }


# --------------------------------------------------------------------------- adaptation (eq. 28)
def friction_estimates(cfg: ArmConfig, arrays: dict) -> dict:
    """
    Replay every module's INSMC on its recorded inputs; return its friction estimates (eq. 28).

    The controller is deterministic, so fed the recorded measurements and references it runs
    through the same states as in the run. The estimate of the parameters that enter f
    linearly, [b_f, f_c, f_s], is the nominal value plus u0^2 = -Gamma int Y^T s2 dt (eq. 24,
    28). Returns {'t': (N,), 'estimate': (N, n, 3), 'nominal': (n, 3), 'true': (n, 3),
    'names': [...], 'u': (N, n) the replayed commands (equal to the recorded ones),
    's2': (N, n), 'perturbation': (N - 1, n)}: the lumped perturbation on the s2 channel,
    ds2/dt + k3 sat(s2/eps_s) + kappa1 phi1(s2) + int kappa2 phi2 (rad/s^2), i.e. everything
    the reaching and super-twisting terms of eq. (29), (35) work against.
    """
    h = cfg.simulation.control_period
    ctrls = [INSMCController(m.nominal, m.gains["insmc"], h) for m in cfg.modules]
    gam = np.array([m.gains["insmc"]["adaptation_gain"][:3] for m in cfg.modules])
    cols = [arrays[k] for k in ("q", "dq", "theta_m", "dtheta_m", "q_ref", "dq_ref", "ddq_ref")]
    t = arrays["t"]
    est = np.empty((len(t), cfg.n, 3))
    u = np.empty((len(t), cfg.n))
    s2 = np.empty((len(t), cfg.n))
    fb = np.empty((len(t), cfg.n))
    for k in range(len(t)):
        for i, c in enumerate(ctrls):
            q, dq, th, dth, yr, dyr, ddyr = (float(a[k, i]) for a in cols)
            meas, ref = ModuleMeasurement(q, dq, th, dth), JointReference(yr, dyr, ddyr)
            u[k, i] = c.step(meas, ref, float(t[k]))
            est[k, i] = -gam[i] * np.asarray(c.w[:3])
            T = c.terms
            s2[k, i] = T["s2"]
            fb[k, i] = T["reach"] + T["st_prop"] + T["st_int"]
    nominal = np.array(
        [[m.nominal.friction.b_f, m.nominal.friction.f_c, m.nominal.friction.f_s]
         for m in cfg.modules]
    )
    true = np.array([[m.friction.b_f, m.friction.f_c, m.friction.f_s] for m in cfg.modules])
    return {
        "t": t,
        "estimate": nominal[None] + est,
        "nominal": nominal,
        "true": true,
        "names": [m.name for m in cfg.modules],
        "u": u,
        "s2": s2,
        "perturbation": np.diff(s2, axis=0) / h + fb[:-1],
    }


def vgsta_bound(cfg: ArmConfig, replay: dict, s2_level: float = 1e-3) -> list[dict]:
    """
    Measure the bound that eq. (32) asks of the s2 channel's perturbation, per module.

    With the whole perturbation d taken as g2 (g1 = 0), eq. (32) needs
    |dd/dt| <= zeta2 |phi2(s2)|, and |phi2| >= 1/2, so zeta2 >= 2 |dd/dt|; we take the 99th
    percentile of |dd/dt| after the first second (the ramp-in). Returns, per module, the
    measured RMS of d and of dd/dt, that zeta2, the smallest kappa1 of eq. (36) at that zeta2
    over epsilon2 (rho_v = zeta1 = phi = 1), and the torque kappa1 b^-1 |s2|^(1/2) at
    |s2| = ``s2_level`` rad/s, against the shipped kappa1 and the torque limit.
    """
    h = cfg.simulation.control_period
    d = replay["perturbation"]
    skip = min(len(d) - 2, int(round(1.0 / h)))
    out = []
    for i, m in enumerate(cfg.modules):
        g = INSMCGains.from_params(m.gains["insmc"])
        di = d[skip:, i]
        dd = np.diff(di) / h
        zeta2 = 2.0 * float(np.percentile(np.abs(dd), 99))
        k1 = min(
            vgsta_gains(VGSTAGains(1.0, e2, 1.0, zeta2, 1.0, g.vgsta.kappa3))[0]
            for e2 in np.geomspace(0.05, 50.0, 400)
        )
        binv = 1.0 / m.nominal.b
        out.append(
            {
                "name": m.name,
                "d_rms": float(np.sqrt(np.mean(di**2))),
                "ddot_rms": float(np.sqrt(np.mean(dd**2))),
                "zeta2_needed": zeta2,
                "kappa1_needed": float(k1),
                "kappa1_shipped": float(vgsta_gains(g.vgsta)[0]),
                "torque_at_level_nm": float(k1 * binv * np.sqrt(s2_level)),
                "torque_limit_nm": m.nominal.torque_limit,
            }
        )
    return out


def torque_estimate_errors(cfg: ArmConfig, arrays: dict) -> list[dict]:
    """
    Split the closed-loop error of the position-only torque estimate (eq. 2) per module.

    Returns, per module, RMS(tau_fc) (N m) and RMS errors relative to it: ``total`` (the
    controller's estimate: nominal parameters, tau_w = the last command), ``kinematic_error``
    (the true parameters and the true tau_w = tau_fc/gamma: only the ripple e_k the estimate
    cannot see is left) and ``parameters`` (nominal against true parameters, both with the true
    tau_w).
    """
    out = []
    for i, m in enumerate(cfg.modules):
        g = m.gear_ratio
        tors = arrays["theta_m"][:, i] / g - arrays["q"][:, i]
        u_last = np.concatenate([[0.0], arrays["u"][:-1, i]])
        tau = arrays["tau_fc"][:, i]
        tw = tau / g
        true_hd, nom_hd = m.harmonic_drive, m.nominal.harmonic_drive
        ctrl = np.array([torque_estimate_clamped(x, w, nom_hd)[0] for x, w in zip(tors, u_last)])
        ripple = np.array([torque_estimate_clamped(x, w, true_hd)[0] for x, w in zip(tors, tw)])
        nominal = np.array([torque_estimate_clamped(x, w, nom_hd)[0] for x, w in zip(tors, tw)])
        ref = max(float(np.sqrt(np.mean(tau**2))), 1e-300)

        def rel(x):
            return float(np.sqrt(np.mean(x**2))) / ref

        out.append(
            {
                "name": m.name,
                "tau_rms_nm": ref,
                "total": rel(ctrl - tau),
                "kinematic_error": rel(ripple - tau),
                "parameters": rel(nominal - ripple),
            }
        )
    return out


# --------------------------------------------------------------------------- the report
def make_report(
    out: Path, runs: dict, variants: dict | None = None, configs: dict | None = None
) -> dict:
    """
    Write the figures, metrics.md and summary.json.

    ``runs[cfg][controller]`` = {'arrays', 'meta', 'metrics'}; ``variants[cfg][name]`` the same
    for the in-process variants; ``configs[cfg]`` the ArmConfig (for the constraint tie and the
    adaptation replay).
    """
    # matplotlib takes ~0.6 s to import; only the report draws
    from reconfig_insmc.analysis.plotting import (
        adaptation_figure,
        constraint_figure,
        error_torque_figure,
    )

    variants = variants or {}
    configs = configs or {}
    out.mkdir(parents=True, exist_ok=True)
    for ctrl, fig in (("smc", "fig1_smc.png"), ("insmc", "fig2_insmc.png")):
        error_torque_figure({cfg: r[ctrl] for cfg, r in runs.items()}, ctrl, out / fig)
    constraint_figure(runs, out / "fig3_constraint.png")
    results = {cfg: {ctrl: r["metrics"] for ctrl, r in by.items()} for cfg, by in runs.items()}
    vres = {cfg: {n: r["metrics"] for n, r in by.items()} for cfg, by in variants.items()}
    ties = {
        cfg: constraint_tie(configs[cfg], runs[cfg]["insmc"]["arrays"])
        for cfg in runs
        if cfg in configs
    }
    diag: dict = {}
    if configs:
        est = {cfg: friction_estimates(configs[cfg], runs[cfg]["insmc"]["arrays"]) for cfg in runs}
        adaptation_figure(est, out / "fig6_adaptation.png")
        for cfg in runs:
            c = configs[cfg]
            diag[cfg] = {
                "vgsta_bound": vgsta_bound(c, est[cfg]),
                "torque_estimate": {
                    ctrl: torque_estimate_errors(c, runs[cfg][ctrl]["arrays"])
                    for ctrl in runs[cfg]
                },
                "friction_estimate_final": {
                    "names": est[cfg]["names"],
                    "estimate": est[cfg]["estimate"][-1].tolist(),
                    "true": est[cfg]["true"].tolist(),
                    "nominal": est[cfg]["nominal"].tolist(),
                },
            }
    text = metrics_table(results, vres, ties) + "\n"
    if diag:
        text += diagnostics_table(diag) + "\n"
    (out / "metrics.md").write_text(text)
    summary = {cfg: claims(by["smc"], by["insmc"]) for cfg, by in results.items()}
    doc = {"results": results, "variants": vres, "constraint_tie": ties, "claims": summary}
    doc["diagnostics"] = diag
    (out / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    return summary


def run_experiments(
    out: Path,
    run_one: Callable[[str, str, Path], dict],
    configs=EXPERIMENT_CONFIGS,
    progress: Callable[[str], None] | None = None,
    controllers: tuple[str, ...] | None = None,
) -> dict:
    """
    Run the experiments, ``run_one(config, controller, run_dir)`` -> run, then the report.

    ``controllers``: the laws (default: every installed law); smc and insmc must be among them.

    The variants of VARIANTS run in-process (``out/<cfg>_<variant>``) whatever the backend.
    """
    runs: dict = {}
    variants: dict = {}
    cfgs: dict = {}
    for c in configs:
        cfg = load_arm_config(c)
        cfgs[cfg.name] = cfg
        runs[cfg.name] = {
            ctrl: run_one(c, ctrl, out / f"{cfg.name}_{ctrl}")
            for ctrl in (controllers or experiment_controllers())
        }
        duration = runs[cfg.name]["insmc"]["metrics"]["duration_s"]
        variants[cfg.name] = {}
        for name, (ctrl, changes) in VARIANTS.items():
            if progress:
                progress(f"simulating configuration {cfg.name} with {name} in-process")
            d = out / f"{cfg.name}_{name}"
            vcfg = with_gains(cfg, ctrl, **changes)
            simulate_to(d, vcfg, ctrl, duration, extra={"variant": name})
            variants[cfg.name][name] = load_run(d)
    return make_report(out, runs, variants, cfgs)


def report_inprocess(
    out: Path,
    duration: float,
    configs=EXPERIMENT_CONFIGS,
    progress: Callable[[str], None] | None = None,
    controllers: tuple[str, ...] | None = None,
) -> dict:
    """Run the experiments with the in-process reference simulation, then the report."""

    def one(c: str, ctrl: str, d: Path) -> dict:
        cfg = load_arm_config(c)
        if progress:
            progress(f"simulating configuration {cfg.name} with {ctrl.upper()} for {duration:g} s")
        simulate_to(d, cfg, ctrl, duration)
        return load_run(d)

    return run_experiments(out, one, configs, progress, controllers)


# --------------------------------------------------------------------------- SMC's K
#: K grid of the sliding-threshold sweep: 0.01 x 2^(i/4) N m (steps of 19 %), 0.01 to 0.16
SMC_GAIN_GRID = tuple(round(0.01 * 2 ** (i / 4), 5) for i in range(17))
SWEEP_CONFIGS = ("a", "b", "c3")


def sliding_ratio(cfg: ArmConfig, arrays: dict) -> list[float]:
    """
    Return RMS(s) / (b K h) per module of an SMC run, s = de + lambda e on the motor side.

    A sign law sampled at h moves s by about b K h per step, so in (quasi-)sliding s stays
    within that band: a ratio below 1 means the module slides, far above 1 that K is below
    the perturbation and s drifts.
    """
    g = np.asarray([m.gear_ratio for m in cfg.modules])
    e = arrays["theta_m"] / g - arrays["q_ref"]
    de = arrays["dtheta_m"] / g - arrays["dq_ref"]
    h = cfg.simulation.control_period
    out = []
    for i, m in enumerate(cfg.modules):
        lam, gain = m.gains["smc"]["lambda"], m.gains["smc"]["gain_nm"]
        s = de[:, i] + lam * e[:, i]
        out.append(float(np.sqrt(np.mean(s**2)) / (m.nominal.b * gain * h)))
    return out


def sliding_thresholds(rows: list[dict]) -> dict:
    """
    Return, per module type, the smallest K from which on every joint of that type slides.

    ``rows``: {'K', 'type', 'ratio', ...} per K, configuration and joint. A type slides at K
    when every row of that type has ratio <= 1; the threshold is the smallest grid K at which
    the type slides at that K and at every larger K of the grid (None if it never does).
    """
    out = {}
    for typ in dict.fromkeys(r["type"] for r in rows):
        ks = sorted({r["K"] for r in rows if r["type"] == typ})
        ok = [all(r["ratio"] <= 1.0 for r in rows if r["type"] == typ and r["K"] == k) for k in ks]
        thr = None
        for j in range(len(ks) - 1, -1, -1):
            if not ok[j]:
                break
            thr = ks[j]
        out[typ] = thr
    return out


def smc_sweep_report(rows: list[dict]) -> tuple[str, dict]:
    """
    Return the SMC K sweep's markdown table and {'rows', 'thresholds'} from its ``rows``.

    ``rows``: per K, configuration and joint, {'K', 'config', 'joint', 'type', 'ratio'
    (:func:`sliding_ratio`, inf for a run that aborted), 'motor_rms_error_rad',
    'rms_error_rad', 'torque_tv_nm_per_s', 'end_effector_rms_error_m' (None when aborted),
    'events'}; the runs are ``reconfig-insmc sweep``'s (``analysis.sweep.smc_threshold_sweep``).
    Judged per module type on the motor-side sliding variable, the quantity SMC controls.
    """
    thr = sliding_thresholds(rows)
    lines = [
        "| K (N m) | config | joint | type | RMS(s)/(b K h) | motor-side RMS error (rad) "
        "| link RMS error (rad) | torque TV (N m/s) | end-effector RMS error (m) | events |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["end_effector_rms_error_m"] is None:
            lines.append(f"| {r['K']:g} | {r['config']} | {r['joint']} | {r['type']} | aborted "
                         f"| - | - | - | - | {r['events']} |")
            continue
        lines.append(
            f"| {r['K']:g} | {r['config']} | {r['joint']} | {r['type']} | {r['ratio']:.2f} | "
            f"{r['motor_rms_error_rad']:.2e} | {r['rms_error_rad']:.2e} | "
            f"{r['torque_tv_nm_per_s']:.1f} | {r['end_effector_rms_error_m']:.2e} | "
            f"{r['events']} |"
        )
    lines += ["", "Sliding threshold per module type (smallest K from which on every joint of "
              "the type has RMS(s) <= b K h):", ""]
    lines += [
        f"- {t}: {'none on this grid' if k is None else f'{k:g} N m'}" for t, k in thr.items()
    ]
    return "\n".join(lines) + "\n", {"rows": rows, "thresholds": thr}
