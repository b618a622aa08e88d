"""
Run metrics: tracking error, chattering (torque total variation), constraint force.

Definitions (docs/outputs.md):

* end-effector error: |p_ee - p_desired| (m), the task-space error, first in every table; its
  component along the task's path direction when that direction is given;
* link error: measured link angle q minus the reference y_r (rad);
* motor-side error: theta_m/gamma - y_r (rad), the angle the controllers regulate; its mean
  over the second half of the run (``motor_mean_error_rad``) shows an offset the controller
  holds, its first sample (``motor_initial_error_rad``) what it started from;
* ``torque_tv_nm_per_s``: total variation of the motor torque command, sum |u_{k+1} - u_k|,
  divided by the run's duration (N m/s) -- the chattering measure;
* constraint violation: max |phi| (m); force: RMS and max |lambda| (N).
"""

from __future__ import annotations

import numpy as np

from reconfig_insmc.core import linalg


def rms(x: np.ndarray, axis=0) -> np.ndarray:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(x), axis=axis))


def total_variation_rate(u: np.ndarray, duration: float) -> np.ndarray:
    """Total variation of u per second, per column (units of u per s)."""
    if len(u) < 2:
        return np.zeros(u.shape[1:])
    return np.sum(np.abs(np.diff(u, axis=0)), axis=0) / duration


def second_half_mean(x: np.ndarray) -> np.ndarray:
    """Mean over the samples k >= N // 2 (the second half of a run or an episode), per column."""
    return np.mean(x[len(x) // 2:], axis=0)


def compute_metrics(
    arrays: dict,
    *,
    config: str,
    controller: str,
    joint_names: list[str],
    gear_ratios: list[float],
    control_period: float,
    duration: float,
    events: list[dict],
    task_direction=None,
) -> dict:
    """
    Compute the metrics.json document of one run (or of one episode of a re-assembled run).

    ``task_direction`` (a 3-vector in the world frame, optional) adds
    ``end_effector.along_path_rms_error_m``: the error along the desired path on the wall.
    """
    q, q_ref, u = arrays["q"], arrays["q_ref"], arrays["u"]
    theta = arrays["theta_m"] / np.asarray(gear_ratios)
    err = q - q_ref
    merr = theta - q_ref
    tv = total_variation_rate(u, duration)
    mean2 = second_half_mean(merr)
    joints = []
    for i, name in enumerate(joint_names):
        joints.append(
            {
                "name": name,
                "rms_error_rad": float(rms(err[:, i])),
                "max_error_rad": float(np.max(np.abs(err[:, i]))),
                "motor_rms_error_rad": float(rms(merr[:, i])),
                "motor_mean_error_rad": float(mean2[i]),
                "motor_initial_error_rad": float(merr[0, i]),
                "torque_tv_nm_per_s": float(tv[i]),
                "torque_rms_nm": float(rms(u[:, i])),
                "torsion_rms_rad": float(rms(theta[:, i] - q[:, i])),
            }
        )
    lam = arrays["lambda"]
    ee_vec = arrays["ee"] - arrays["ee_ref"]
    ee_err = linalg.row_norms(ee_vec)
    ee = {"rms_error_m": float(rms(ee_err)), "max_error_m": float(np.max(ee_err))}
    if task_direction is not None:
        d = np.asarray(task_direction, dtype=float)
        ee["along_path_rms_error_m"] = float(rms(linalg.rows_dot(ee_vec, d / linalg.norm(d))))
    return {
        "config": config,
        "controller": controller,
        "duration_s": float(duration),
        "control_period_s": float(control_period),
        "steps": int(len(q)),
        "joints": joints,
        "constraint": {
            "max_violation_m": float(np.max(np.abs(arrays["phi"]))),
            "force_rms_n": float(rms(lam)),
            "force_max_n": float(np.max(np.abs(lam))),
        },
        "end_effector": ee,
        "events": events,
    }
