"""
The Markdown of the experiments' report (``metrics.md``): the claims, the tables, the notes.

:func:`claims` says whether INSMC's claims hold in a pair of runs (task space first);
:func:`metrics_table` and :func:`every_law_table` set the runs' metrics side by side;
:func:`diagnostics_table` the replayed model-based terms of INSMC
(:func:`~reconfig_insmc.analysis.experiments.make_report` computes them). Text only: no run,
no numerics beyond ratios.
"""

from __future__ import annotations

#: a held offset counts as removed when |mean motor-side error| < this x |initial error| ...
HELD_OFFSET_FRACTION = 0.3
#: ... on every joint whose initial motor-side error is above this (rad)
HELD_OFFSET_MIN_RAD = 1e-4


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
    variant (``insmc_paper``); ``ties[cfg]`` -> the INSMC run's
    :func:`~reconfig_insmc.analysis.experiments.constraint_tie`.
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
