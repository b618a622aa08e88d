"""
The paper's experiments: configurations A and B, SMC against INSMC, figures and metrics.

Besides the four runs (through ROS 2 or in-process, bit for bit the same), the report runs
INSMC with the paper's literal initialization z(0) = -e(0) in-process (``insmc_paper``, the
variant that holds its initial error, docs/model.md D13), and replays the INSMC controllers on
their recorded inputs to show the friction-parameter estimates of eq. (28).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import numpy as np
import pinocchio as pin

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


#: a held offset counts as removed when |mean motor-side error| < this x |initial error| ...
HELD_OFFSET_FRACTION = 0.3
#: ... on every joint whose initial motor-side error is above this (rad)
HELD_OFFSET_MIN_RAD = 1e-4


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


# --------------------------------------------------------------------------- claims and tables
def held_offsets(m: dict) -> list[dict]:
    """
    List the joints whose initial motor-side error is above HELD_OFFSET_MIN_RAD.

    Each with ``kept``: the mean motor-side error of the second half over the initial error.
    """
    out = []
    for j in m["joints"]:
        e0 = j.get("motor_initial_error_rad")
        if e0 is None or abs(e0) <= HELD_OFFSET_MIN_RAD:
            continue
        out.append({"name": j["name"], "initial_rad": e0, "kept": j["motor_mean_error_rad"] / e0})
    return out


def claims(smc: dict, ins: dict) -> dict:
    """Say whether INSMC's claims hold in this pair of runs (task space first)."""
    js, ji = smc["joints"], ins["joints"]
    tv_ratio = [
        s["torque_tv_nm_per_s"] / max(i["torque_tv_nm_per_s"], 1e-300) for s, i in zip(js, ji)
    ]
    ee_s, ee_i = smc["end_effector"]["rms_error_m"], ins["end_effector"]["rms_error_m"]
    offsets = held_offsets(ins)
    return {
        "lower_end_effector_error": ee_i < ee_s,
        "end_effector_error_ratio": ee_s / max(ee_i, 1e-300),
        "lower_error_all_joints": all(
            s["rms_error_rad"] > i["rms_error_rad"] for s, i in zip(js, ji)
        ),
        "lower_motor_error_all_joints": all(
            s["motor_rms_error_rad"] > i["motor_rms_error_rad"] for s, i in zip(js, ji)
        ),
        "lower_tv_all_joints": all(r > 1 for r in tv_ratio),
        "min_tv_ratio": min(tv_ratio),
        "min_error_ratio": min(s["rms_error_rad"] / i["rms_error_rad"] for s, i in zip(js, ji)),
        "lower_force_rms": ins["constraint"]["force_rms_n"] < smc["constraint"]["force_rms_n"],
        "insmc_initial_error_removed": all(
            abs(o["kept"]) < HELD_OFFSET_FRACTION for o in offsets
        ),
    }


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}" if b > 0 else "inf"


def _events(m: dict) -> str:
    ev = m.get("events") or []
    if not ev:
        return "none"
    kinds: dict = {}
    for e in ev:
        kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
    return ", ".join(f"{k} x{v}" for k, v in kinds.items())


def _yes(b: bool) -> str:
    return "**yes**" if b else "**no**"


def metrics_table(results: dict, variants: dict | None = None, ties: dict | None = None) -> str:
    """
    Markdown tables: task space first, then per joint.

    ``results[cfg][controller]`` -> metrics; ``variants[cfg][name]`` -> metrics of an in-process
    variant (``insmc_paper``); ``ties[cfg]`` -> :func:`constraint_tie` of the INSMC run.
    """
    variants = variants or {}
    ties = ties or {}
    paper = {c: v.get("insmc_paper") for c, v in variants.items()}
    has_paper = any(paper.values())
    pcol = " INSMC, paper's z(0) |" if has_paper else ""
    psep = "---|" if has_paper else ""
    lines = [
        "# Metrics: SMC against INSMC",
        "",
        "Task space first: the end-effector error is the independent measure of tracking on the "
        "wall. Ratios are SMC / INSMC: above 1 means INSMC is better. Torque TV = total "
        "variation of the motor torque command per second (chattering). The column "
        "\"INSMC, paper's z(0)\" is INSMC with the print's z(0) = -e(0), run in-process "
        "(docs/model.md, D13): it holds its initial error.",
        "",
        "## Task space",
        "",
        f"| config | quantity | SMC | INSMC | ratio |{pcol}",
        f"|---|---|---|---|---|{psep}",
    ]

    def row(cfg, label, key, fmt, sub="end_effector"):
        s, i = results[cfg]["smc"], results[cfg]["insmc"]
        if key not in s[sub] or key not in i[sub]:
            return
        p = paper.get(cfg)
        pv = f" {format(p[sub][key], fmt)} |" if has_paper and p and key in p[sub] else ""
        if has_paper and not pv:
            pv = " - |"
        lines.append(
            f"| {cfg} | {label} | {format(s[sub][key], fmt)} | {format(i[sub][key], fmt)} | "
            f"{_ratio(s[sub][key], i[sub][key])} |{pv}"
        )

    for cfg in results:
        row(cfg, "**end-effector RMS error (m)**", "rms_error_m", ".3e")
        row(cfg, "end-effector RMS error along the path (m)", "along_path_rms_error_m", ".3e")
        row(cfg, "end-effector max error (m)", "max_error_m", ".3e")
        row(cfg, "constraint force RMS (N)", "force_rms_n", ".2f", "constraint")
        row(cfg, "constraint force max (N)", "force_max_n", ".2f", "constraint")
        row(cfg, "constraint violation max (m)", "max_violation_m", ".1e", "constraint")
    lines.append("")
    lines += every_law_table(results)
    for cfg, by_ctrl in results.items():
        smc, ins = by_ctrl["smc"], by_ctrl["insmc"]
        p = paper.get(cfg)
        lines += [
            f"## Configuration {cfg}: per joint ({smc['duration_s']:g} s, control period "
            f"{smc['control_period_s'] * 1e3:g} ms)",
            "",
        ]
        tie = ties.get(cfg)
        if tie:
            lines += [
                "The joints are not independent: on the wall, n . p(q) = d(t) holds for the arm "
                "and for the reference, so to first order J_n dq = 0, and a 2-module arm has one "
                "free coordinate: dq1 = -(J_n2/J_n1) dq2. Here J_n2/J_n1 is "
                f"{tie['ratio_rms']:.2f} RMS, and RMS(dq1 + (J_n2/J_n1) dq2) is "
                f"{tie['residual']:.1e} of RMS(dq1) under INSMC: the two link errors are one "
                "error seen twice, so a per-joint win counts once, and the end-effector row "
                "above is the measure. The motor-side errors (what each controller regulates) "
                "are not tied; their difference to the link errors is the drive torsion.",
                "",
            ]
        else:
            lines += [
                "Under the wall the link errors are tied by J_n dq = 0 (to first order); the "
                "end-effector rows above are the independent measure.",
                "",
            ]
        lines += [
            "| joint | link RMS SMC (rad) | INSMC | ratio | motor-side RMS SMC | INSMC | ratio "
            "| motor-side mean, 2nd half, SMC | INSMC |"
            + (" INSMC, paper's z(0) |" if p else "")
            + " initial motor-side error | torque TV SMC (N m/s) | INSMC | ratio "
            "| torque RMS SMC (N m) | INSMC |",
            "|---|---|---|---|---|---|---|---|---|"
            + ("---|" if p else "")
            + "---|---|---|---|---|---|",
        ]
        pj = p["joints"] if p else [None] * len(ins["joints"])
        for js, ji, jp in zip(smc["joints"], ins["joints"], pj):
            lines.append(
                f"| {js['name']} | {js['rms_error_rad']:.3e} | {ji['rms_error_rad']:.3e} | "
                f"{_ratio(js['rms_error_rad'], ji['rms_error_rad'])} | "
                f"{js['motor_rms_error_rad']:.3e} | {ji['motor_rms_error_rad']:.3e} | "
                f"{_ratio(js['motor_rms_error_rad'], ji['motor_rms_error_rad'])} | "
                f"{js['motor_mean_error_rad']:.2e} | {ji['motor_mean_error_rad']:.2e} | "
                + (f"{jp['motor_mean_error_rad']:.2e} | " if jp else "")
                + f"{ji['motor_initial_error_rad']:.2e} | "
                f"{js['torque_tv_nm_per_s']:.2f} | {ji['torque_tv_nm_per_s']:.2f} | "
                f"{_ratio(js['torque_tv_nm_per_s'], ji['torque_tv_nm_per_s'])} | "
                f"{js['torque_rms_nm']:.4f} | {ji['torque_rms_nm']:.4f} |"
            )
        v = claims(smc, ins)
        lines += [
            "",
            f"Events: SMC {_events(smc)}; INSMC {_events(ins)}"
            + (f"; INSMC, paper's z(0) {_events(p)}" if p else "")
            + ".",
            "",
            f"INSMC lower end-effector RMS error: {_yes(v['lower_end_effector_error'])} "
            f"(SMC/INSMC {v['end_effector_error_ratio']:.2f}); lower motor-side RMS error on "
            f"every joint: {_yes(v['lower_motor_error_all_joints'])}; lower link RMS error on "
            f"every joint: {_yes(v['lower_error_all_joints'])}; lower torque TV on every joint: "
            f"{_yes(v['lower_tv_all_joints'])} (smallest TV ratio {v['min_tv_ratio']:.1f}); lower "
            f"constraint force RMS: {_yes(v['lower_force_rms'])}; INSMC's mean motor-side error "
            f"below {HELD_OFFSET_FRACTION:.0%} of its initial error on every joint that starts "
            f"above {HELD_OFFSET_MIN_RAD:g} rad: {_yes(v['insmc_initial_error_removed'])}"
            + _kept_note(ins, p)
            + ".",
            "",
        ]
    return "\n".join(lines)


def every_law_table(results: dict) -> list[str]:
    """
    Return Markdown lines: every law run, side by side, per configuration (task space, joints).

    ``results[cfg][law]`` -> metrics. The laws in their run order (SMC, INSMC, the baselines of
    docs/parameters.md and any installed law): the same quantities for each.
    """
    lines = [
        "## Every law",
        "",
        "The same runs with every law (the baselines' tuning rules: docs/parameters.md). "
        "Motor-side RMS error and torque TV per joint, in the arm's joint order.",
        "",
        "| config | law | end-effector RMS (m) | end-effector max (m) | force RMS (N) "
        "| motor-side RMS per joint (rad) | torque TV per joint (N m/s) | events |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cfg, by_law in results.items():
        for law, m in by_law.items():
            ee, c = m["end_effector"], m["constraint"]
            motor = ", ".join(f"{j['motor_rms_error_rad']:.3e}" for j in m["joints"])
            tv = ", ".join(f"{j['torque_tv_nm_per_s']:.2f}" for j in m["joints"])
            lines.append(
                f"| {cfg} | {law.upper()} | {ee['rms_error_m']:.3e} | {ee['max_error_m']:.3e} | "
                f"{c['force_rms_n']:.2f} | {motor} | {tv} | {_events(m)} |"
            )
    return lines + [""]


def _kept(offsets: list[dict]) -> str:
    return ", ".join(
        f"{o['name']} keeps {o['kept']:+.1%} of {o['initial_rad']:.2e} rad" for o in offsets
    )


def _kept_note(ins: dict, paper: dict | None) -> str:
    if not held_offsets(ins):
        return ""
    note = _kept(held_offsets(ins))
    if paper:
        note += f"; paper's z(0): {_kept(held_offsets(paper))}"
    return f" ({note})"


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


def diagnostics_table(diag: dict) -> str:
    """Markdown: what does the work inside INSMC (torque estimate, adaptation, VGSTA bound)."""
    lines = [
        "## What the model-based terms achieve (INSMC runs, replayed)",
        "",
        "Torque estimate of eq. (2) in closed loop: RMS error relative to RMS(tau_fc); "
        "'ripple only' uses the true parameters and the true tau_w, so only the kinematic-error "
        "ripple is left; 'parameters only' compares nominal and true parameters.",
        "",
        "| config | joint | controller | RMS tau_fc (N m) | estimate error | ripple only "
        "| parameters only |",
        "|---|---|---|---|---|---|---|",
    ]
    for cfg, d in diag.items():
        for ctrl, rows in d["torque_estimate"].items():
            for r in rows:
                lines.append(
                    f"| {cfg} | {r['name']} | {ctrl.upper()} | {r['tau_rms_nm']:.2f} | "
                    f"{r['total']:.0%} | {r['kinematic_error']:.0%} | {r['parameters']:.0%} |"
                )
    lines += [
        "",
        "Friction estimates of eq. (28) at the end of the run (nominal + u0^2; b_f, f_c, f_s) "
        "against the true values (fig6_adaptation.png):",
        "",
        "| config | joint | estimate | true | nominal |",
        "|---|---|---|---|---|",
    ]
    for cfg, d in diag.items():
        f = d["friction_estimate_final"]
        for i, name in enumerate(f["names"]):
            fmt = ", ".join
            lines.append(
                f"| {cfg} | {name} | {fmt(f'{x:.4f}' for x in f['estimate'][i])} | "
                f"{fmt(f'{x:.4f}' for x in f['true'][i])} | "
                f"{fmt(f'{x:.4f}' for x in f['nominal'][i])} |"
            )
    lines += [
        "",
        "VGSTA (eq. 32, 36): the perturbation d on the s2 channel (everything the reaching and "
        "super-twisting terms work against), the zeta2 that eq. (32) needs (2 x the 99th "
        "percentile of |dd/dt|, since |phi2| >= 1/2), the smallest kappa1 of eq. (36) at that "
        "zeta2, and the torque it asks at |s2| = 1e-3 rad/s:",
        "",
        "| config | joint | RMS d (rad/s^2) | RMS dd/dt (rad/s^3) | zeta2 needed | kappa1 needed "
        "| kappa1 shipped | torque at 1e-3 rad/s (N m) | torque limit (N m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cfg, d in diag.items():
        for r in d["vgsta_bound"]:
            lines.append(
                f"| {cfg} | {r['name']} | {r['d_rms']:.2f} | {r['ddot_rms']:.0f} | "
                f"{r['zeta2_needed']:.0f} | {r['kappa1_needed']:.3g} | "
                f"{r['kappa1_shipped']:.2f} | {r['torque_at_level_nm']:.2f} | "
                f"{r['torque_limit_nm']:g} |"
            )
    return "\n".join(lines)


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
