#!/usr/bin/env python3
"""
Mutation check of the control laws and of eqs. (2) and (3), in the controller and the plant.

Each mutant flips the sign of one term, or drops it, in a temporary copy of the package (the
working tree is never touched), and runs the relevant non-ROS test files on that copy with
``pytest -x``. A mutant is *killed* when a test fails, and *survives* when they all pass. The
table lists each mutant, its result and the first failing test.

The copy is taken from a commit (``git archive``, default HEAD) or, with ``--worktree``, from
the files as they are in the working tree. ``PYTHONPATH`` points at the copy; a small pytest
plugin stops a run (exit 97, reported as an error of the check, not as a kill) if any
``reconfig_insmc`` module comes from anywhere else, so an editable install cannot shadow it.

Mutants are found by pattern: a snippet of source, matched with any whitespace between its
tokens (so reformatting does not lose it), with the number of matches it must have. A mutant
whose snippet is not found that many times is reported as ``not applied``, never skipped.

Usage::

    .venv/bin/python benchmarks/mutation_check.py [--rev REV | --worktree] [--only SUBSTR]
        [--markdown FILE] [--all] [--tests FILES] [--keep]

A mutant listed with the reason it cannot change behaviour (an equivalent mutant) is reported
as ``survived (equivalent)`` when no test kills it; that does not count as a survivor.

Exit status: 0 if no mutant survived (equivalent ones aside) and all were applied, 1
otherwise, 2 on a usage error or if the unmutated copy does not pass its tests.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COPIED = ("reconfig_insmc", "config", "test", "setup.cfg", "examples", "docs")

CTRL = "reconfig_insmc/core/controllers.py"
LAW = "reconfig_insmc/core/law.py"
BASE = "reconfig_insmc/core/baselines.py"
PLANT = "reconfig_insmc/core/plant.py"
HD = "reconfig_insmc/core/harmonic_drive.py"
FRIC = "reconfig_insmc/core/friction.py"
TRAJ = "reconfig_insmc/core/trajectory.py"
KERNEL = "reconfig_insmc/core/plant_kernel.py"
LOOP = "reconfig_insmc/core/loop_kernel.py"

# test files per group, fastest and most specific first (pytest -x stops at the first failure)
TESTS = {
    "controller": ["test/test_control_laws.py", "test/test_controllers.py"],
    # the baselines (PID, ADRC) against the closed forms of their designs
    "baselines": ["test/test_baselines.py"],
    # the interface of a law: its failures are events (laws installed as distributions)
    "law": ["test/test_plugin_laws.py"],
    "plant": ["test/test_plant_terms.py", "test/test_dynamics.py", "test/test_harmonic_drive.py"],
    "reference": ["test/test_trajectory.py", "test/test_dynamics.py"],
    # the compiled constrained dynamics, against the oracle's Pinocchio calls
    "kernel": ["test/test_plant_kernel.py"],
    # the compiled closed loop, against the loop stepped in Python
    "loop": ["test/test_loop_kernel.py"],
    "shared": [
        "test/test_control_laws.py",
        "test/test_plant_terms.py",
        "test/test_harmonic_drive.py",
        "test/test_friction.py",
        "test/test_dynamics.py",
        "test/test_controllers.py",
    ],
}


@dataclass(frozen=True)
class Edit:
    """Replace match ``index`` of ``snippet`` by ``replacement``; ``count`` matches expected."""

    snippet: str
    replacement: str
    count: int = 1
    index: int = 0


@dataclass(frozen=True)
class Mutant:
    """One mutation of one file: one or more edits, all applied or none."""

    name: str
    path: str
    group: str
    edits: tuple[Edit, ...]
    equivalent: str = ""  # why it cannot change behaviour, if it cannot (docs/testing.md)


def _m(name, path, group, snippet, replacement, count=1, index=0, equivalent=""):
    return Mutant(name, path, group, (Edit(snippet, replacement, count, index),), equivalent)


C, S, B = "controller", "shared", "baselines"
SIGMOID = "sech2 * (sigma1 * th + dy_r)"  # in u1 (first) and in z2' (second)
SIM = "reconfig_insmc/core/simulation.py"
#: (P1)'s error terms: the bumpless seed of z has the same terms in another order
PID_TAIL = "- self.kd * de - self.kp * e - self.ki"
SMC_U = "fhat + tau_hat / c[GAMMA] + c[BINV] * (d2y_r"
SMC_EQ = "c[BINV] * (d2y_r - lam * de)"
Y_RET = "return (dtheta, s, e * s, -f_s * dtheta * dtheta * e * s)"
F_LAW = "f = b_f * dtheta + (f_c"  # eq. (3), friction.friction_law
F_STRIBECK = "(f_c + f_s * math.exp(-f_tau * dtheta * dtheta)) * s"
SLOPE = "slope = 1.0 / (k * g) + e * wg_slope"  # drive_root: the first step, the iteration

# --------------------------------------------------------------------------- the mutants
MUTANTS = [
    # INSMC, u0 (eqs. 24, 25, 28)
    _m("insmc u0: drop f_hat", CTRL, C, "u0 = fhat + u01 + yu", "u0 = u01 + yu"),
    _m("insmc u0: flip f_hat", CTRL, C, "u0 = fhat + u01 + yu", "u0 = -fhat + u01 + yu"),
    _m("insmc u0: drop u0^1", CTRL, C, "u0 = fhat + u01 + yu", "u0 = fhat + yu"),
    _m(
        "insmc u0^1: flip",
        CTRL,
        C,
        "u01 = -c[RHOF]",
        "u01 = c[RHOF]",
    ),
    _m("insmc u0: drop Y (u0^2 + u0^3)", CTRL, C, "u0 = fhat + u01 + yu", "u0 = fhat + u01"),
    _m("insmc u0: flip Y (u0^2 + u0^3)", CTRL, C, "yu += Y[n] *", "yu -= Y[n] *"),
    _m("insmc u0: drop u0^2", CTRL, C, "Y[n] * (u02 + u03)", "Y[n] * (u03)"),
    _m("insmc u0: drop u0^3", CTRL, C, "Y[n] * (u02 + u03)", "Y[n] * (u02)"),
    _m("insmc u0^2: flip", CTRL, C, "u02 = -c[ADAPT + n]", "u02 = c[ADAPT + n]"),
    _m("insmc u0^3: flip", CTRL, C, "u03 = -c[RHON + n]", "u03 = c[RHON + n]"),
    # INSMC, u1 (eq. 29 as corrected, D1)
    _m("insmc u1: drop tau_fc_hat/gamma", CTRL, C, "u1 = tau_hat / gamma +", "u1 ="),
    _m(
        "insmc u1: flip tau_fc_hat/gamma",
        CTRL,
        C,
        "u1 = tau_hat / gamma +",
        "u1 = -tau_hat / gamma +",
    ),
    _m("insmc u1: flip -(k1-k2) de1", CTRL, C, "(-(k1 - k2) * de1", "((k1 - k2) * de1"),
    _m("insmc u1: drop -(k1-k2) de1", CTRL, C, "(-(k1 - k2) * de1 + drive", "(drive"),
    _m(
        "insmc u1: flip the sigmoid term",
        CTRL,
        C,
        "* de1 + drive - reach",
        "* de1 - drive - reach",
    ),
    _m("insmc u1: drop the sigmoid term", CTRL, C, "* de1 + drive - reach", "* de1 - reach"),
    _m(
        "insmc u1: flip dy_r in the sigmoid term",
        CTRL,
        C,
        SIGMOID,
        SIGMOID.replace("+ dy_r", "- dy_r"),
        count=2,
        index=0,
    ),
    _m(
        "insmc u1: sigma1 - sigma2 -> sigma1 + sigma2",
        CTRL,
        C,
        "drive = (sigma1 - sigma2)",
        "drive = (sigma1 + sigma2)",
    ),
    _m(
        "insmc u1: flip sigma1 tanh in the sigmoid term",
        CTRL,
        C,
        SIGMOID,
        SIGMOID.replace("(sigma1", "(-sigma1"),
        count=2,
        index=0,
    ),
    _m(
        "insmc u1: drop eps1 sech^2 from the sigmoid term",
        CTRL,
        C,
        "drive = (sigma1 - sigma2) * eps1 * sech2 *",
        "drive = (sigma1 - sigma2) *",
    ),
    _m(
        "insmc: sech^2 = 1 - tanh^2 -> 1 + tanh^2",
        CTRL,
        C,
        "sech2 = 1.0 - th * th",
        "sech2 = 1.0 + th * th",
    ),
    _m("insmc u1: flip -k3 sat", CTRL, C, "+ drive - reach)", "+ drive + reach)"),
    _m("insmc u1: drop -k3 sat", CTRL, C, "+ drive - reach)", "+ drive)"),
    # INSMC, u2 (eqs. 33, 35, 36)
    _m(
        "insmc u2: flip kappa1 phi1",
        CTRL,
        C,
        "(kappa1 * phi1 + v)",
        "(-kappa1 * phi1 + v)",
    ),
    _m("insmc u2: drop kappa1 phi1", CTRL, C, "(kappa1 * phi1 + v)", "(v)"),
    _m(
        "insmc u2: flip int kappa2 phi2",
        CTRL,
        C,
        "(kappa1 * phi1 + v)",
        "(kappa1 * phi1 - v)",
    ),
    _m(
        "insmc u2: drop int kappa2 phi2",
        CTRL,
        C,
        "(kappa1 * phi1 + v)",
        "(kappa1 * phi1)",
    ),
    _m(
        "insmc eq. 33: flip kappa3 s in phi1",
        CTRL,
        C,
        "phi1 = r * sg + kappa3 * s",
        "phi1 = r * sg - kappa3 * s",
    ),
    _m("insmc eq. 33: flip 1/2 sgn in phi2", CTRL, C, "phi2 = 0.5 * sg +", "phi2 = -0.5 * sg +"),
    _m(
        "insmc eq. 33: flip kappa3^2 s in phi2",
        CTRL,
        C,
        "+ kappa3 * kappa3 * s",
        "- kappa3 * kappa3 * s",
    ),
    _m("insmc eq. 36: flip phi in kappa1", CTRL, C, ") + g.phi", ") - g.phi"),
    _m(
        "insmc eq. 36: flip 2 eps2 kappa1 in kappa2",
        CTRL,
        C,
        "+ 2.0 * e2 * k1",
        "- 2.0 * e2 * k1",
    ),
    # INSMC, surfaces and integrators (eqs. 8, 10, 15, 17, 22, 28, 35)
    _m("insmc z1(0): flip -e1(0)", CTRL, C, "z1 = -e1", "z1 = e1"),
    _m(
        "insmc z2(0), converging (D13): flip -k2 e1(0)",
        CTRL,
        C,
        "return z1, -k2 * e1",
        "return z1, k2 * e1",
    ),
    _m(
        "insmc z2(0), paper (eq. 10): flip k1 e1(0)",
        CTRL,
        C,
        "-(theta_rate + k1 * e1)",
        "-(theta_rate - k1 * e1)",
    ),
    _m(
        "insmc z2(0), paper (eq. 10): drop dtheta(0)",
        CTRL,
        C,
        "-(theta_rate + k1 * e1)",
        "-(k1 * e1)",
    ),
    _m("insmc s1: flip z1", CTRL, C, "s1 = e1 + z1", "s1 = e1 - z1"),
    _m("insmc s2: flip z2", CTRL, C, "s2 = e2 + z2", "s2 = e2 - z2"),
    _m("insmc y_r2: flip -k1 e1", CTRL, C, "yr2 = -k1 * e1", "yr2 = k1 * e1"),
    _m("insmc y_r2: flip -sigma1 tanh", CTRL, C, "e1 - sigma1 * th", "e1 + sigma1 * th"),
    _m(
        "insmc z1': flip -e2",
        CTRL,
        C,
        "st[Z1] = z1 + h * (-e2 + k1 * e1)",
        "st[Z1] = z1 + h * (e2 + k1 * e1)",
    ),
    _m(
        "insmc z1': flip k1 e1",
        CTRL,
        C,
        "st[Z1] = z1 + h * (-e2 + k1 * e1)",
        "st[Z1] = z1 + h * (-e2 - k1 * e1)",
    ),
    _m(
        "insmc z1': drop k1 e1",
        CTRL,
        C,
        "st[Z1] = z1 + h * (-e2 + k1 * e1)",
        "st[Z1] = z1 + h * (-e2)",
    ),
    _m("insmc z2': flip -k2 de1", CTRL, C, "-k2 * de1 + sigma2", "k2 * de1 + sigma2"),
    _m("insmc z2': drop -k2 de1", CTRL, C, "-k2 * de1 + sigma2", "sigma2"),
    _m(
        "insmc z2': flip the sigma2 term",
        CTRL,
        C,
        "-k2 * de1 + sigma2",
        "-k2 * de1 - sigma2",
    ),
    _m(
        "insmc z2': drop the sigma2 term",
        CTRL,
        C,
        "-k2 * de1 + sigma2 * eps1 * " + SIGMOID,
        "-k2 * de1",
    ),
    _m(
        "insmc z2': flip dy_r in the sigma2 term",
        CTRL,
        C,
        SIGMOID,
        SIGMOID.replace("+ dy_r", "- dy_r"),
        count=2,
        index=1,
    ),
    _m("insmc w': flip", CTRL, C, "st[W + n] += h * Y[n] * s2", "st[W + n] -= h * Y[n] * s2"),
    _m(
        "insmc v': flip",
        CTRL,
        C,
        "st[V] = v + h * c[KAPPA2] * phi2",
        "st[V] = v - h * c[KAPPA2] * phi2",
    ),
    _m(
        "sat: flip the lower bound",
        CTRL,
        C,
        "(-1.0 if x < -1.0 else x)",
        "(1.0 if x < -1.0 else x)",
    ),
    _m(
        "limit: the upper clip to -lim",
        LAW,
        C,
        "u = u if u < lim else lim",
        "u = u if u < lim else -lim",
    ),
    _m(
        "limit: the lower clip to +lim",
        LAW,
        C,
        "return u if u > -lim else -lim",
        "return u if u > -lim else lim",
    ),
    # SMC (derivation note)
    _m("smc s: flip lambda e", CTRL, C, "s = de + lam * e", "s = de - lam * e"),
    _m("smc: drop f_hat", CTRL, C, SMC_U, SMC_U.replace("fhat + ", "")),
    _m("smc: flip f_hat", CTRL, C, SMC_U, "-" + SMC_U),
    _m("smc: drop tau_fc_hat/gamma", CTRL, C, SMC_U, SMC_U.replace("tau_hat / c[GAMMA] + ", "")),
    _m("smc: flip tau_fc_hat/gamma", CTRL, C, SMC_U, SMC_U.replace("+ tau_hat", "- tau_hat")),
    _m("smc: drop d2y_r", CTRL, C, SMC_EQ, "c[BINV] * (-lam * de)"),
    _m("smc: flip d2y_r", CTRL, C, SMC_EQ, "c[BINV] * (-d2y_r - lam * de)"),
    _m("smc: flip -lambda de", CTRL, C, SMC_EQ, "c[BINV] * (d2y_r + lam * de)"),
    _m("smc: drop -lambda de", CTRL, C, SMC_EQ, "c[BINV] * (d2y_r)"),
    _m("smc: flip -K sgn s", CTRL, C, "- c[NNOM + 1] * sgn(s)", "+ c[NNOM + 1] * sgn(s)"),
    _m("smc: drop -K sgn s", CTRL, C, "- c[NNOM + 1] * sgn(s)", ""),
    # eq. (2) in the controller (the estimate)
    _m(
        "ctrl eq. 2: tau_w = 0 instead of the command",
        CTRL,
        C,
        "theta - q, last_u,",
        "theta - q, 0.0,",
    ),
    # eq. (2), written once (harmonic_drive.py): the controller's estimate and the true drive
    _m(
        "eq. 2: flip sgn(tau_w) in the offset",
        HD,
        S,
        "return (off if tau_w >= 0.0 else -off), e",
        "return (-off if tau_w >= 0.0 else off), e",
    ),
    _m(
        "eq. 2: flip c_w in exp(-c_w abs(tau_w))",
        HD,
        S,
        "e = math.exp(-c_w * abs(tau_w))",
        "e = math.exp(c_w * abs(tau_w))",
    ),
    _m(
        "eq. 2: flip the offset in the forward law (the controllers' estimate)",
        HD,
        S,
        "arg = cfk * (dtheta - offset_law(",
        "arg = cfk * (dtheta + offset_law(",
    ),
    _m(
        "eq. 2: drop the offset in the inverse (the true drive)",
        HD,
        S,
        "return math.atan(cf * tau_fc) / cfk + off, e",
        "return math.atan(cf * tau_fc) / cfk, e",
    ),
    _m(
        "eq. 2: flip the stiffening in the inverse",
        HD,
        S,
        "return math.atan(cf * tau_fc) / cfk + off, e",
        "return math.atan(-cf * tau_fc) / cfk + off, e",
    ),
    # eq. (2)'s Newton root (harmonic_drive.drive_root): the plant's true drive
    _m(
        "eq. 2 Newton: accept the first step unchecked",
        HD,
        "plant",
        "if abs(new - tau) > 1e-9 * (1.0 + abs(tau)):",
        "if False:",
    ),
    Mutant(
        "eq. 2 Newton: flip the slope's wave-generator term",
        HD,
        "plant",
        (
            Edit(SLOPE, SLOPE.replace("+ e", "- e"), 2, 0),
            Edit(SLOPE, SLOPE.replace("+ e", "- e"), 1, 0),  # the other, after the first
        ),
    ),
    _m(
        "eq. 2 Newton: the bracket's sides swapped",
        HD,
        "plant",
        "if r > 0.0:",
        "if r < 0.0:",
    ),
    _m(
        "eq. 2 Newton: the residual of the iteration without the torsion",
        HD,
        "plant",
        "r -= dtheta",
        "r -= 0.0",
        2,
        1,
    ),
    # eq. (3), written once (friction.friction_law): the plant's friction and the
    # controllers' nominal friction f_hat (eq. 24); and the regressor Y (eq. 25)
    _m("eq. 3: flip b_f dtheta", FRIC, S, F_LAW, "f = -b_f * dtheta + (f_c"),
    _m("eq. 3: flip Coulomb + Stribeck", FRIC, S, F_LAW, "f = b_f * dtheta - (f_c"),
    _m("eq. 3: drop Stribeck", FRIC, S, F_STRIBECK, "(f_c) * s"),
    _m("eq. 3: flip the Stribeck exponent", FRIC, S, F_STRIBECK,
       F_STRIBECK.replace("(-f_tau", "(f_tau")),
    _m("eq. 3: flip f_theta", FRIC, S, "f += f_theta * math.sin(", "f -= f_theta * math.sin("),
    _m("eq. 3: drop f_theta", FRIC, S, "f += f_theta * math.sin(cycles * theta) * s", "pass"),
    _m("eq. 3: flip the smooth sign", FRIC, S, "s = math.tanh(dtheta / sign_velocity)",
       "s = -math.tanh(dtheta / sign_velocity)"),
    _m("eq. 3: flip the true sign", FRIC, S,
       "s = 1.0 if dtheta > 0.0 else (-1.0 if dtheta < 0.0 else 0.0)",
       "s = -1.0 if dtheta > 0.0 else (1.0 if dtheta < 0.0 else 0.0)"),
    _m("ctrl eq. 25: flip Y1", FRIC, S, Y_RET, Y_RET.replace("(dtheta, s,", "(-dtheta, s,")),
    _m("ctrl eq. 25: flip Y2", FRIC, S, Y_RET, Y_RET.replace("(dtheta, s,", "(dtheta, -s,")),
    _m("ctrl eq. 25: flip Y3", FRIC, S, Y_RET, Y_RET.replace("e * s, -f_s", "-e * s, -f_s")),
    _m("ctrl eq. 25: flip Y4", FRIC, S, Y_RET, Y_RET.replace("-f_s", "f_s")),
    # the plant: generalized forces (plant_kernel.forces, docs/model.md)
    _m("plant: flip the drive torque on the link", KERNEL, "plant", "gen[li] = tau",
       "gen[li] = -tau"),
    _m("plant: flip the motor torque", KERNEL, "plant", "gen[ri] = tau_motor[i] -",
       "gen[ri] = -tau_motor[i] -"),
    _m("plant: flip friction", KERNEL, "plant", "tau_motor[i] - fric -", "tau_motor[i] + fric -"),
    _m("plant: drop friction", KERNEL, "plant", "tau_motor[i] - fric -", "tau_motor[i] -"),
    _m("plant: friction at the link's rate", KERNEL, "plant", "xs[nq + ri] / gam",
       "xs[nq + li] / gam"),
    _m("plant: flip the drive's reaction on the rotor", KERNEL, "plant",
       "- tau * (p[INV_GAM] - dek)", "+ tau * (p[INV_GAM] - dek)"),
    _m("plant: flip the ripple's reaction e_k'", KERNEL, "plant", "(p[INV_GAM] - dek)",
       "(p[INV_GAM] + dek)"),
    _m("plant: drop the ripple's reaction e_k'", KERNEL, "plant", "(p[INV_GAM] - dek)",
       "(p[INV_GAM])"),
    _m("plant: flip e_k in the torsion", KERNEL, "plant", "dtheta = theta - xs[li] - ek",
       "dtheta = theta - xs[li] + ek"),
    _m("plant: drop e_k in the torsion", KERNEL, "plant", "dtheta = theta - xs[li] - ek",
       "dtheta = theta - xs[li]"),
    _m("plant: flip the torsion", KERNEL, "plant", "dtheta = theta - xs[li] - ek",
       "dtheta = -(theta - xs[li] - ek)"),
    # the kinematic error of the drive (harmonic_drive.ripple_law): plant, energy, initial state
    _m("plant: flip the ripple e_k", HD, "plant", "return amplitude * math.sin(arg),",
       "return -amplitude * math.sin(arg),"),
    _m("plant: flip the ripple slope e_k'", HD, "plant", "2.0 * amplitude * math.cos(arg)",
       "-2.0 * amplitude * math.cos(arg)"),
    # the task's references between the IK's knots (trajectory.KnotReference)
    _m("reference: flip a term of the Hermite basis", TRAJ, "reference",
       "10.0 * s3 - 15.0 * s4 + 6.0 * s5,", "10.0 * s3 + 15.0 * s4 + 6.0 * s5,"),
    _m("reference: flip a term of the basis's rate", TRAJ, "reference",
       "1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s4,", "1.0 - 18.0 * s2 - 32.0 * s3 - 15.0 * s4,"),
    _m("reference: flip a term of the basis's acceleration", TRAJ, "reference",
       "1.0 - 9.0 * s + 18.0 * s2 - 10.0 * s3,", "1.0 - 9.0 * s + 18.0 * s2 + 10.0 * s3,"),
    _m("reference: the knots' rates unscaled", TRAJ, "reference", "y0, T * d0,", "y0, d0,"),
    _m("reference: the accelerations scaled by T, not T^2", TRAJ, "reference",
       "b2 / (self.T * self.T)", "b2 / self.T"),
    _m("reference: no check of the interval", TRAJ, "reference",
       "if not max(map(abs, F.tolist())) < self.check_tol:", "if False:"),
    _m("reference: the knot sample interpolated, not copied", TRAJ, "reference",
       "Y[0], D[0], A[0] = y0, d0, a0", "pass"),
    # the compiled constrained dynamics (plant_kernel.acceleration)
    _m("plant kernel: flip the velocity-product acceleration", KERNEL, "kernel",
       "- geo[BB] * phi - ndrift", "- geo[BB] * phi + ndrift"),
    _m("plant kernel: flip the Baumgarte position term", KERNEL, "kernel",
       "- geo[BB] * phi - ndrift", "+ geo[BB] * phi - ndrift"),
    _m("plant kernel: flip the Baumgarte rate term", KERNEL, "kernel",
       "b = ddd - 2.0 * geo[ALPHA]", "b = ddd + 2.0 * geo[ALPHA]"),
    _m("plant kernel: drop the wall's acceleration", KERNEL, "kernel",
       "b = ddd - 2.0", "b = -2.0"),
    _m("plant kernel: n x p for p x n in the Jacobian", KERNEL, "kernel",
       "m0, m1, m2 = p1 * n2 - p2 * n1, p2 * n0 - p0 * n2, p0 * n1 - p1 * n0",
       "m0, m1, m2 = p2 * n1 - p1 * n2, p0 * n2 - p2 * n0, p1 * n0 - p0 * n1"),
    _m("plant kernel: the Jacobian off the support", KERNEL, "kernel",
       "jn[j] = geo[SUPPORT + j] * (", "jn[j] = ("),
    _m("plant kernel: drop omega x u in the classical acceleration", KERNEL, "kernel",
       "- al[5] * t1 + w1 * u2 - w2 * u1", "- al[5] * t1"),
    _m("plant kernel: drop alpha x t in the classical acceleration", KERNEL, "kernel",
       "c0 = al[0] + al[4] * t2 - al[5] * t1", "c0 = al[0]"),
    _m("plant kernel: R for R^T in p_ee", KERNEL, "kernel",
       "p0 = op[0] + rt[0, 0] * t0 + rt[1, 0] * t1 + rt[2, 0] * t2",
       "p0 = op[0] + rt[0, 0] * t0 + rt[0, 1] * t1 + rt[0, 2] * t2"),
    _m("plant kernel: flip the Cholesky update", KERNEL, "kernel",
       "s -= lf[i, k] * x[k]", "s += lf[i, k] * x[k]"),
    _m("plant kernel: M's lower triangle for its upper", KERNEL, "kernel",
       "s = mt[i, j]", "s = mt[j, i]",
       equivalent="M is symmetric: rigid_body_terms fills both triangles"),
    _m("plant kernel: flip lambda", KERNEL, "kernel",
       "lam = (b - ja) / jy", "lam = (b + ja) / jy"),
    _m("plant kernel: no constraint", KERNEL, "kernel",
       "if geo[CONSTRAINED] == 0.0:", "if True:"),
    # the stages the plant calls (one argument: the context of its arrays)
    _m("plant kernel context: the stage's time dropped", KERNEL, "kernel",
       "t if s == 1 else t + hh, lf)", "0.0, lf)"),
    _m("plant kernel context: the last stage's weight doubled", KERNEL, "kernel",
       "last_stage(w, h6, geo, ctx, t + h, lf)", "last_stage(w, 2.0 * h6, geo, ctx, t + h, lf)"),
    # the rigid-body terms (plant_kernel.rigid_body_terms), against Pinocchio's
    _m("terms: flip sin in the joint's rotation", KERNEL, "kernel",
       "oc * a0 * a1 - s * a2", "oc * a0 * a1 + s * a2"),
    _m("terms: w x p for p x w in S", KERNEL, "kernel",
       "_cross_add(r, RS, r[RP], r[RP + 1], r[RP + 2], r[RS + 3], r[RS + 4], r[RS + 5])",
       "_cross_add(r, RS, r[RS + 3], r[RS + 4], r[RS + 5], r[RP], r[RP + 1], r[RP + 2])"),
    _m("terms: drop v x s_ang in the velocity product", KERNEL, "kernel",
       "_cross_add(r, RA, r[RV], r[RV + 1], r[RV + 2], t0, t1, t2)", "pass"),
    _m("terms: flip gravity", KERNEL, "kernel",
       "r0[RA + k] = -body[0, G0 + k]", "r0[RA + k] = body[0, G0 + k]"),
    _m("terms: drop the parallel-axis term", KERNEL, "kernel",
       "ri + m_ * ((cc if m == n else 0.0) - cw[m] * cw[n])", "ri"),
    _m("terms: drop w x H of V x* I V", KERNEL, "kernel",
       "_cross_add(f, 3, w0, w1, w2, g0, g1, g2)", "pass"),
    _m("terms: flip w x h in I v", KERNEL, "kernel",
       "f[0] = m * v0 + (w1 * h2 - w2 * h1)", "f[0] = m * v0 - (w1 * h2 - w2 * h1)"),
    _m("terms: drop h x v0 in I v", KERNEL, "kernel",
       "_cross_add(f, 3, h0, h1, h2, v0, v1, v2)", "pass"),
    _m("terms: the subtree's force kept from the parent", KERNEL, "kernel",
       "pr[RF + k] += r[RF + k]", "pr[RF + k] += 0.0"),
    _m("terms: the composite inertia kept from the parent", KERNEL, "kernel",
       "pr[k] += r[k]", "pr[k] += 0.0"),
    _m("terms: no coupling to the ancestors in M", KERNEL, "kernel",
       "mt[j - 1, i - 1] = mt[i - 1, j - 1] = _dot6(rb[i], RS, fc, 0)",
       "mt[j - 1, i - 1] = mt[i - 1, j - 1] = 0.0"),
    _m("terms: gravity left in the end effector's acceleration", KERNEL, "kernel",
       "_to_local(r, RA, 1.0, body, al)", "_to_local(r, RA, 0.0, body, al)"),
    # the compiled closed loop (loop_kernel): which steps it takes, what it records
    _m("loop: a clipped command taken", LOOP, "loop",
       "if out or not abs(u_raw) <= lim:", "if out:"),
    _m("loop: the plant's own limit ignored", LOOP, "loop",
       "lim = min(c[i, ctl.LIM], plant_limit[i])", "lim = c[i, ctl.LIM]"),
    _m("loop: an estimate out of its domain taken", LOOP, "loop",
       "if out or not abs(u_raw) <= lim:", "if not abs(u_raw) <= lim:"),
    _m("loop: the position reference for the rate", LOOP, "loop",
       "y, dy, d2y = ref[k, i], ref[k, n + i]", "y, dy, d2y = ref[k, i], ref[k, i]"),
    _m("loop: the plant's open clipping not waited for", LOOP, "loop",
       "if self.loop.plant._open_sat:", "if False:"),
    _m("loop: a law's open clipping not waited for", LOOP, "loop",
       "law._transfer is not None or law._sat_on or law._hd_out",
       "law._transfer is not None or law._hd_out"),
    _m("loop: the laws' states not handed back", LOOP, "loop",
       "law._st[:] = st[i, :len(law._st)].tolist()", "pass"),
    _m("loop: the last command not handed back", LOOP, "loop",
       "law.last_u = float(last_u[i])", "pass"),
    _m("loop: the recorded drive torque of module 0 for all", LOOP, "loop",
       "row[col[C_TAU] + i] = rep[kn.PEE + 3 + i]", "row[col[C_TAU] + i] = rep[kn.PEE + 3]"),
    # PID (core/baselines.py, eq. P1)
    _m("pid: flip -kp e", BASE, B, "- self.kp * e - self.ki", "+ self.kp * e - self.ki"),
    _m("pid: drop -kp e", BASE, B, "- self.kp * e - self.ki", "- self.ki"),
    _m("pid: flip -kd de", BASE, B, PID_TAIL, "+" + PID_TAIL[1:]),
    _m("pid: drop -kd de", BASE, B, PID_TAIL, PID_TAIL.replace("- self.kd * de ", "")),
    _m("pid: flip -ki z", BASE, B, "- self.ki * self.z", "+ self.ki * self.z"),
    _m("pid: drop -ki z", BASE, B, "- self.ki * self.z", ""),
    _m("pid: flip d2y_r", BASE, B, "ref.acceleration " + PID_TAIL,
       "-ref.acceleration " + PID_TAIL),
    _m("pid: drop d2y_r", BASE, B, "ref.acceleration " + PID_TAIL, PID_TAIL),
    _m("pid: drop f_hat", BASE, B, "u_raw = fhat + tau_hat", "u_raw = tau_hat"),
    _m("pid: flip f_hat", BASE, B, "u_raw = fhat + tau_hat", "u_raw = -fhat + tau_hat"),
    _m("pid: drop tau_fc_hat/gamma", BASE, B, "fhat + tau_hat / gamma + binv", "fhat + binv"),
    _m("pid: flip the integrator", BASE, B, "self.z += self.h * e", "self.z -= self.h * e"),
    _m(
        "pid: integrate always (no anti-windup)",
        BASE,
        B,
        "if not (self.saturated and e * u_raw < 0.0):",
        "if True:",
    ),
    _m(
        "pid: never integrate while clipped",
        BASE,
        B,
        "if not (self.saturated and e * u_raw < 0.0):",
        "if not self.saturated:",
    ),
    _m("pid: flip the windup condition", BASE, B, "e * u_raw < 0.0", "e * u_raw > 0.0"),
    # ADRC (core/baselines.py, eq. A1, A2)
    _m("adrc eso: flip l1", BASE, B, "(z2 + self.l1 * eo)", "(z2 - self.l1 * eo)"),
    _m("adrc eso: drop z2 in z1'", BASE, B, "(z2 + self.l1 * eo)", "(self.l1 * eo)"),
    _m("adrc eso: flip l2", BASE, B, "z3 + self.l2 * eo +", "z3 - self.l2 * eo +"),
    _m("adrc eso: drop z3 in z2'", BASE, B, "(z3 + self.l2 * eo +", "(self.l2 * eo +"),
    _m("adrc eso: drop b0 u", BASE, B, "+ self.b0 * self.last_u)", ")"),
    _m("adrc eso: flip b0 u", BASE, B, "+ self.b0 * self.last_u)", "- self.b0 * self.last_u)"),
    _m("adrc eso: flip l3", BASE, B, "z3 + h * self.l3 * eo", "z3 - h * self.l3 * eo"),
    _m("adrc eso: l2 = 2 wo^2", BASE, B, "3.0 * wo, 3.0 * wo * wo,", "3.0 * wo, 2.0 * wo * wo,"),
    _m("adrc: drop -z3", BASE, B, "(u0 - self.z3) / self.b0", "u0 / self.b0"),
    _m("adrc: flip -z3", BASE, B, "(u0 - self.z3) / self.b0", "(u0 + self.z3) / self.b0"),
    _m(
        "adrc: flip wc^2 (y_r - z1)",
        BASE,
        B,
        "self.kp * (ref.position - self.z1)",
        "self.kp * (self.z1 - ref.position)",
    ),
    _m("adrc: flip 2 wc (dy_r - z2)", BASE, B, "ref.velocity - self.z2", "self.z2 - ref.velocity"),
    _m("adrc: kd = wc", BASE, B, "wc * wc, 2.0 * wc", "wc * wc, wc"),
    _m("adrc: drop d2y_r", BASE, B, "u0 = ref.acceleration + self.kp", "u0 = self.kp"),
    _m(
        "adrc reset: ignore the held torque",
        BASE,
        B,
        "self.last_u = 0.0 if held_torque is None else float(held_torque)",
        "self.last_u = 0.0",
    ),
    # the interface of a law (core/law.py, core/simulation.py): a failure is a named event
    _m("law: a non-finite torque passes", LAW, "law", "if not math.isfinite(u):", "if False:"),
    _m(
        "law: a torque of another type passes",
        LAW,
        "law",
        "if isinstance(u, bool) or not isinstance(u, numbers.Real):",
        "if False:",
    ),
    _m(
        "simulate: a law's exception escapes",
        SIM,
        "law",
        'self._failed(len(out), t, f"step raised {type(exc).__name__}: {exc}")',
        "raise",
    ),
]

# --------------------------------------------------------------------------- the machinery
TOKEN = re.compile(r"\w+|\S")

GUARD = '''"""Pytest plugin of the mutation check: each reconfig_insmc module is from the copy."""
import os
import sys

import pytest


def pytest_collection_finish(session):
    root = os.path.realpath(os.environ["MUTATION_COPY_ROOT"])
    bad = [
        name
        for name, mod in list(sys.modules.items())
        if name.split(".")[0] == "reconfig_insmc"
        and not os.path.realpath(getattr(mod, "__file__", None) or root).startswith(root)
    ]
    if bad or "reconfig_insmc" not in sys.modules:
        pytest.exit(f"not imported from the copy: {bad or 'reconfig_insmc missing'}", 97)
'''


GROUP = "(...)"  # in a snippet: one parenthesized group without nested parentheses


def pattern(snippet: str) -> re.Pattern:
    """
    Return the regex of ``snippet``: its tokens in order, any whitespace between them.

    Each ``(...)`` in the snippet matches one parenthesized group without nested parentheses,
    captured so that the replacement can reuse it.
    """
    regex = ""
    for k, lit in enumerate(snippet.split(GROUP)):
        tokens = [re.escape(t) for t in TOKEN.findall(lit)]
        if k:
            regex += r"\s*(\([^()]*\))" + (r"\s*" if tokens else "")
        regex += r"\s*".join(tokens)
    return re.compile(regex)


def apply(text: str, m: Mutant) -> tuple[str | None, str]:
    """Return (mutated text, "") or (None, why it was not applied)."""
    for e in m.edits:
        hits = list(pattern(e.snippet).finditer(text))
        if len(hits) != e.count:
            return None, f"{e.snippet!r} found {len(hits)} times, expected {e.count}"
        h = hits[e.index]
        rep = e.replacement
        for grp in h.groups():  # each (...) of the replacement is the matched group, in order
            rep = rep.replace(GROUP, grp, 1)
        text = text[: h.start()] + rep + text[h.end():]
    try:
        compile(text, m.path, "exec")
    except SyntaxError as exc:
        return None, f"the mutated file does not compile: {exc.msg} (line {exc.lineno})"
    return text, ""


def make_copy(dest: Path, rev: str | None) -> str:
    """Copy the package, its tests and setup.cfg into dest; return what was copied (a label)."""
    if rev is None:
        for name in COPIED:
            src = REPO / name
            if src.is_dir():
                shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy2(src, dest / name)
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", *COPIED],
            cwd=REPO,
            capture_output=True,
            text=True,
        ).stdout.strip()
        return f"working tree at {head}" + (" (with uncommitted changes)" if dirty else "")
    sha = subprocess.run(
        ["git", "rev-parse", "--short", rev], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.strip()
    archive = subprocess.run(
        ["git", "archive", "--format=tar", sha, *COPIED], cwd=REPO, capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return f"commit {sha}"


def run_tests(
    root: Path, files: list[str], timeout: float, stop: bool = True
) -> tuple[int, str, float]:
    """
    Run pytest on files in the copy (``-x`` unless ``stop`` is False).

    Returns (exit code, the first failing test, and how many more failed without -x, seconds).
    """
    env = dict(os.environ)
    env.update(
        PYTHONPATH=str(root),
        PYTHONDONTWRITEBYTECODE="1",
        MUTATION_COPY_ROOT=str(root),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        AMENT_PREFIX_PATH=env.get("AMENT_PREFIX_PATH", sys.prefix),
        MPLBACKEND="Agg",
    )
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        *(["-x"] if stop else []),
        "-q",
        "-rfE",
        "-p",
        "no:cacheprovider",
        "-p",
        "_mutation_guard",
        "-m",
        "not ros",
        *files,
    ]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, "(timeout)", time.perf_counter() - t0
    failed = [
        line.split(" ", 1)[1].split(" - ", 1)[0]
        for line in r.stdout.splitlines()
        if line.startswith(("FAILED ", "ERROR "))
    ]
    first = failed[0] if failed else ""
    if len(failed) > 1:
        first += f" (+{len(failed) - 1} more)"
    if r.returncode == 97:
        sys.exit("mutation check: " + (r.stdout + r.stderr).strip().splitlines()[-1])
    return r.returncode, first, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--rev", default="HEAD", help="commit to copy (default HEAD)")
    src.add_argument("--worktree", action="store_true", help="copy the working tree instead")
    ap.add_argument("--only", default="", help="run only mutants whose name contains this")
    ap.add_argument("--markdown", type=Path, help="also write the table to this file")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per pytest run")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy")
    ap.add_argument(
        "--all", action="store_true", help="run every test of a mutant (no -x): count the kills"
    )
    ap.add_argument(
        "--tests",
        default="",
        help="comma-separated test files to run for every mutant, instead of the groups' files",
    )
    args = ap.parse_args(argv)
    mutants = [m for m in MUTANTS if args.only in m.name]
    if args.tests:
        files = [f for f in args.tests.split(",") if f]
        for grp in TESTS:
            TESTS[grp] = files
    if not mutants:
        print(f"mutation_check: no mutant matches {args.only!r}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # so the copy is removed
    tmp = Path(tempfile.mkdtemp(prefix="insmc_mutation_"))
    try:
        label = make_copy(tmp, None if args.worktree else args.rev)
        (tmp / "_mutation_guard.py").write_text(GUARD)
        print(f"mutation check on a copy of the {label} in {tmp}", flush=True)
        probe = subprocess.run(
            [sys.executable, "-c", "import reconfig_insmc; print(reconfig_insmc.__file__)"],
            cwd=tmp,
            env={**os.environ, "PYTHONPATH": str(tmp), "PYTHONDONTWRITEBYTECODE": "1"},
            capture_output=True,
            text=True,
        ).stdout.strip()
        if not probe.startswith(str(tmp)):
            print(f"mutation_check: reconfig_insmc is imported from {probe!r}", file=sys.stderr)
            return 2
        print(f"reconfig_insmc imported from {probe} (and checked in every pytest run)")
        groups = sorted({m.group for m in mutants})
        for grp in groups:  # the unmutated copy must pass
            code, first, sec = run_tests(tmp, TESTS[grp], args.timeout)
            print(f"baseline {grp}: exit {code} in {sec:.1f} s {first}", flush=True)
            if code != 0:
                print("mutation_check: the unmutated copy fails its tests", file=sys.stderr)
                return 2
        rows = []
        for i, m in enumerate(mutants, 1):
            target = tmp / m.path
            original = target.read_text()
            mutated, why = apply(original, m)
            if mutated is None:
                rows.append((m, "not applied", why, 0.0))
            else:
                target.write_text(mutated)
                try:
                    code, first, sec = run_tests(tmp, TESTS[m.group], args.timeout, not args.all)
                finally:
                    target.write_text(original)
                if code == 0 and m.equivalent:
                    rows.append((m, "survived (equivalent)", m.equivalent, sec))
                elif code == 0:
                    rows.append((m, "SURVIVED", "", sec))
                elif code == 1:
                    rows.append((m, "killed", first, sec))
                elif code == -1:
                    rows.append((m, "killed (timeout)", "", sec))
                else:
                    rows.append((m, f"killed (pytest exit {code})", first, sec))
            r = rows[-1]
            print(f"[{i:3d}/{len(mutants)}] {r[1]:<12} {m.name}  {r[2]}", flush=True)
    finally:
        if args.keep:
            print(f"copy kept in {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    killed = sum(r[1].startswith("killed") for r in rows)
    survived = sum(r[1] == "SURVIVED" for r in rows)
    equivalent = sum(r[1] == "survived (equivalent)" for r in rows)
    skipped = sum(r[1] == "not applied" for r in rows)
    lines = [
        f"Mutation check on the {label}: {len(rows)} mutants, {killed} killed, "
        f"{survived} survived, {equivalent} survived as documented equivalent mutants, "
        f"{skipped} not applied.",
        "",
        "| # | mutant | file | result | killed by (first failing test), or why not |",
        "|---|---|---|---|---|",
    ]
    for i, (m, res, info, _) in enumerate(rows, 1):
        cells = [str(i), m.name, Path(m.path).name, res, info]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    table = "\n".join(lines)
    print()
    print(table)
    if args.markdown:
        args.markdown.write_text(table + "\n")
    return 0 if survived == 0 and skipped == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
