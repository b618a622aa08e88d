"""Figures of the paper's experiments (Fig. 1-3) from run time series."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from reconfig_insmc.core import linalg  # noqa: E402

COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
_STYLE = {"smc": dict(color="tab:red", lw=0.8), "insmc": dict(color="tab:blue", lw=1.0)}
_MORE = ("tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:olive", "tab:cyan")


class _Styles(dict):
    """A law's line style: the paper's two as in its figures, any other law a colour of its own."""

    def __missing__(self, law: str) -> dict:
        style = dict(color=_MORE[(len(self) - len(_STYLE)) % len(_MORE)], lw=0.8)
        self[law] = style
        return style


class _Labels(dict):
    def __missing__(self, law: str) -> str:
        return law.upper()


CTRL_STYLE = _Styles(_STYLE)
CTRL_LABEL = _Labels()


def _joint_names(run: dict) -> list[str]:
    return run["meta"]["joint_names"]


def _finish(fig, axes, title: str, path: Path) -> None:
    """Grid and legend on every panel, the title, then save ``fig`` to ``path`` and close it."""
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def error_torque_figure(runs: dict, controller: str, path: Path) -> None:
    """
    Fig. 1/2: link-side position error and motor torque per joint, one column per config.

    ``runs`` maps a configuration name to its run ({'arrays', 'meta'}) for this controller.
    """
    names = list(runs)
    fig, axes = plt.subplots(
        2, len(names), figsize=(6.0 * len(names), 6.5), squeeze=False, sharex=True
    )
    for c, cfg in enumerate(names):
        a, joints = runs[cfg]["arrays"], _joint_names(runs[cfg])
        t = a["t"]
        err = (a["q"] - a["q_ref"]) * 1e3
        for i, j in enumerate(joints):
            axes[0, c].plot(t, err[:, i], color=COLORS[i % 6], lw=0.8, label=j)
            axes[1, c].plot(t, a["u"][:, i], color=COLORS[i % 6], lw=0.8, label=j)
        axes[0, c].set_title(f"Configuration {cfg}, {CTRL_LABEL[controller]}")
        axes[0, c].set_ylabel("link position error q - y_r (mrad)")
        axes[1, c].set_ylabel("motor torque command u (N m)")
        axes[1, c].set_xlabel("time (s)")
    _finish(fig, axes, f"Position error and control torque under {CTRL_LABEL[controller]}", path)


def constraint_figure(runs: dict, path: Path) -> None:
    """
    Fig. 3: constraint force, and the end effector's path against the desired path.

    ``runs[cfg][controller]`` -> run. The path is drawn as the end-effector coordinate along the
    task direction against time, with the desired path dashed; an inset row gives the
    end-effector position error.
    """
    names = list(runs)
    fig, axes = plt.subplots(
        3, len(names), figsize=(6.0 * len(names), 9.0), squeeze=False, sharex=True
    )
    for c, cfg in enumerate(names):
        for ctrl, run in runs[cfg].items():
            a, meta = run["arrays"], run["meta"]
            t = a["t"]
            style = CTRL_STYLE[ctrl]
            axes[0, c].plot(t, a["lambda"], label=CTRL_LABEL[ctrl], **style)
            u = np.asarray(meta["task_direction"])
            along = linalg.rows_dot(a["ee"], u)
            axes[1, c].plot(t, along, label=f"{CTRL_LABEL[ctrl]} actual", **style)
            err = linalg.row_norms(a["ee"] - a["ee_ref"]) * 1e3
            axes[2, c].plot(t, err, label=CTRL_LABEL[ctrl], **style)
        first = next(iter(runs[cfg].values()))
        u = np.asarray(first["meta"]["task_direction"])
        desired = linalg.rows_dot(first["arrays"]["ee_ref"], u)
        axes[1, c].plot(first["arrays"]["t"], desired, "k--", lw=1.0, label="desired")
        axes[0, c].set_title(f"Configuration {cfg}")
        axes[0, c].set_ylabel("constraint force lambda (N)")
        axes[1, c].set_ylabel(f"end effector along {_axis_name(u)} (m)")
        axes[2, c].set_ylabel("end-effector position error (mm)")
        axes[2, c].set_xlabel("time (s)")
        axes[2, c].set_yscale("log")
    _finish(fig, axes, "Constraint force and end-effector trajectory tracking", path)


def _axis_name(u: np.ndarray) -> str:
    for i, n in enumerate("xyz"):
        if abs(abs(u[i]) - 1.0) < 1e-9:
            return ("-" if u[i] < 0 else "") + n
    return "task direction"


def reconfiguration_figure(episodes: list[dict], controller: str, path: Path) -> None:
    """
    Plot a re-assembled run over its whole duration.

    The link position error and motor torque of every module, and the constraint force; a
    dashed line and the configuration's name mark the
    start of each episode. ``episodes``: [{'arrays', 'meta'}] in time order.
    """
    joints = list(dict.fromkeys(j for ep in episodes for j in ep["meta"]["joint_names"]))
    fig, axes = plt.subplots(3, 1, figsize=(10.0, 8.5), sharex=True)
    labelled: set[str] = set()
    for ep in episodes:
        a, meta = ep["arrays"], ep["meta"]
        t = a["t"]
        err = (a["q"] - a["q_ref"]) * 1e3
        for i, j in enumerate(meta["joint_names"]):
            c = COLORS[joints.index(j) % 6]
            label = None if j in labelled else j
            labelled.add(j)
            axes[0].plot(t, err[:, i], color=c, lw=0.8, label=label)
            axes[1].plot(t, a["u"][:, i], color=c, lw=0.8, label=label)
        axes[2].plot(t, a["lambda"], color="k", lw=0.8)
        if len(t):
            for ax in axes:
                ax.axvline(t[0], color="0.4", ls="--", lw=0.8)
            axes[0].annotate(
                f"{meta['config']} ({len(meta['joint_names'])} modules)",
                (t[0], 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(4, -12),
                textcoords="offset points",
                fontsize=9,
            )
    axes[0].set_ylabel("link position error q - y_r (mrad)")
    axes[1].set_ylabel("motor torque command u (N m)")
    axes[2].set_ylabel("constraint force lambda (N)")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=8)
    axes[1].legend(loc="lower right", fontsize=8)
    fig.suptitle(
        f"Re-assembled during the run: {' -> '.join(ep['meta']['config'] for ep in episodes)}, "
        f"{CTRL_LABEL.get(controller, controller)}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FRICTION_LABELS = ("b_f (N m s/rad)", "f_c (N m)", "f_s (N m)")


def adaptation_figure(estimates: dict, path: Path) -> None:
    """
    Friction-parameter estimates of eq. (28) against the true values, per joint and parameter.

    ``estimates[cfg]`` is :func:`reconfig_insmc.analysis.experiments.friction_estimates` of the
    INSMC run of that configuration: one column per (configuration, joint), one row per
    parameter; the estimate (nominal + u0^2) solid, the true value dashed, the nominal dotted.
    """
    cols = [(cfg, i) for cfg, e in estimates.items() for i in range(len(e["names"]))]
    fig, axes = plt.subplots(
        3, len(cols), figsize=(3.6 * len(cols), 7.5), squeeze=False, sharex=True
    )
    for c, (cfg, i) in enumerate(cols):
        e = estimates[cfg]
        for p in range(3):
            ax = axes[p, c]
            ax.plot(e["t"], e["estimate"][:, i, p], color="tab:blue", lw=1.0, label="estimate")
            ax.axhline(e["true"][i, p], color="k", ls="--", lw=1.0, label="true")
            ax.axhline(e["nominal"][i, p], color="0.5", ls=":", lw=1.0, label="nominal")
            ax.grid(True, alpha=0.3)
            if c == 0:
                ax.set_ylabel(FRICTION_LABELS[p])
        axes[0, c].set_title(f"Configuration {cfg}, {e['names'][i]}")
        axes[2, c].set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("INSMC friction-parameter estimates (eq. 28: nominal + u0^2) against the truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def smc_sweep_figure(rows: list[dict], thresholds: dict, path: Path) -> None:
    """
    Plot SMC's K sweep: RMS(s)/(b K h) and the motor-side RMS error against K, one column per type.

    ``rows`` and ``thresholds`` as returned by
    :func:`reconfig_insmc.analysis.experiments.smc_gain_sweep`; the threshold is marked.
    """
    types = list(thresholds)
    fig, axes = plt.subplots(2, len(types), figsize=(6.0 * len(types), 7.0), squeeze=False)
    for c, typ in enumerate(types):
        series = dict.fromkeys((r["config"], r["joint"]) for r in rows if r["type"] == typ)
        for n, (cfg, joint) in enumerate(series):
            rs = [
                r for r in rows if r["type"] == typ and r["config"] == cfg and r["joint"] == joint
            ]
            k = [r["K"] for r in rs]
            style = dict(color=COLORS[n % 6], marker="o", ms=3, lw=1.0, label=f"{cfg} {joint}")
            axes[0, c].plot(k, [r["ratio"] for r in rs], **style)
            axes[1, c].plot(k, [r["motor_rms_error_rad"] for r in rs], **style)
        axes[0, c].axhline(1.0, color="k", lw=0.8)
        for ax in axes[:, c]:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
            if thresholds[typ] is not None:
                ax.axvline(thresholds[typ], color="k", ls="--", lw=0.8)
            ax.legend(loc="best", fontsize=8)
        axes[0, c].set_title(f"{typ}: threshold K = {thresholds[typ]} N m")
        axes[0, c].set_ylabel("RMS(s) / (b K h)")
        axes[1, c].set_ylabel("motor-side RMS error (rad)")
        axes[1, c].set_xlabel("K (N m)")
    fig.suptitle("SMC switching gain K: sliding (ratio <= 1) and motor-side error")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
