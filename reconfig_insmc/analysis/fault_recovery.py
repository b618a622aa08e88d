"""
A module's fault in one process: its torque held for a while, then its controller restarted.

What a distributed run does when a module node is killed and a new node takes its place, without
ROS: the simulator's ``hold`` timeout policy keeps the module's last command on its motor from
the step it is lost to the step the new node rejoins at, and the new node's controller starts
afresh there (docs/interfaces.md, "Faults"). :func:`restart_after_hold` runs that on the
in-process closed loop; the restarted controller may follow another law than the one that ran
before, so that both laws start from the same held state. :func:`sweep` does it at a range of
fault times. docs/model.md, "Recovery from a large error", gives what it found.

    python -m reconfig_insmc.analysis.fault_recovery --config a --hold 2
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from reconfig_insmc.core.config import ArmConfig, ConfigError, load_arm_config
from reconfig_insmc.core.plant import PlantEvent, SimulationAborted
from reconfig_insmc.core.registry import build_law, law_names
from reconfig_insmc.core.simulation import ClosedLoop

#: the motor-side error (rad) below which a restarted module counts as recovered
RECOVERED_RAD = 1e-3


@dataclass(frozen=True)
class HeldRestart:
    """
    One fault: module ``module`` held from step ``k_lost`` to ``k_back``, restarted there.

    ``error`` (rad): the module's motor-side error theta_m/gamma - y_r at every step run;
    ``u`` (N m): its applied motor torque at every step; ``aborted``: the plant's event if it
    stopped (a drive overload), else None.
    """

    k_lost: int
    k_back: int
    error: np.ndarray
    u: np.ndarray
    aborted: PlantEvent | None

    def outcome(self, settle_steps: int) -> str:
        """
        Return 'recovered', 'not recovered' or 'aborted'.

        Recovered: |error| < :data:`RECOVERED_RAD` from step k_back + settle_steps to the end.
        """
        if self.aborted is not None:
            return "aborted"
        tail = self.error[self.k_back + settle_steps:]
        return "recovered" if len(tail) and np.max(np.abs(tail)) < RECOVERED_RAD else (
            "not recovered"
        )


def restart_after_hold(
    cfg: ArmConfig,
    kind: str,
    module: int,
    k_lost: int,
    k_back: int,
    restart_kind: str | None,
    steps: int,
) -> HeldRestart:
    """
    Run ``steps`` steps of ``cfg`` under ``kind``, module ``module`` held on [k_lost, k_back).

    The held torque is the module's last command before k_lost (the ``hold`` policy). At
    k_back the module gets a fresh controller of ``restart_kind`` (None: its own controller
    goes on, as if nothing had been lost; with k_lost == k_back that is the plain closed loop,
    the numbers of :func:`~reconfig_insmc.core.simulation.simulate`).
    """
    if not 0 <= k_lost <= k_back <= steps:
        raise ValueError(f"need 0 <= k_lost <= k_back <= steps, got {k_lost}, {k_back}, {steps}")
    loop = ClosedLoop(cfg, kind)
    spec = cfg.modules[module]
    gamma = spec.nominal.gear_ratio
    error = np.empty(steps)
    u_applied = np.empty(steps)
    held = None
    aborted = None
    k = 0
    for k in range(steps):
        t, meas, refs = loop.observe(k)
        if k == 0:
            loop.reset_laws(meas, refs, t)
        if k == k_back and restart_kind is not None:
            law = loop.controllers[module] = build_law(
                restart_kind, spec.nominal, spec.gains[restart_kind], loop.h
            )
            law.reset(meas[module], refs[module], t, held)
        u = []
        for i, (c, m, r) in enumerate(zip(loop.controllers, meas, refs)):
            if i == module and k_lost <= k < k_back:
                held = c.last_u if held is None else held
                u.append(held)
            else:
                u.append(c.step(m, r, t))
        error[k] = meas[module].theta_m / gamma - refs[module].position
        u_applied[k] = u[module]
        try:
            loop.apply(k, u, meas)
        except SimulationAborted as exc:
            aborted = exc.event
            break
    n = k + 1
    return HeldRestart(k_lost, k_back, error[:n], u_applied[:n], aborted)


def sweep(
    cfg: ArmConfig, hold_s: float, module: int = 1, start_s: float = 0.5, step_s: float = 0.25,
    after_s: float = 3.0, settle_s: float = 2.0,
) -> list[dict]:
    """
    Hold module ``module`` for ``hold_s`` at a range of fault times; restart it with each law.

    The fault times are start_s, start_s + step_s, ... (s). INSMC runs before the fault and
    during the hold, so both laws restart from the same state. A row per fault time: its time
    (s), the error at the restart (rad) and each law's outcome ``after_s`` after the restart
    (recovered: below :data:`RECOVERED_RAD` from ``settle_s`` on).
    """
    h = cfg.simulation.control_period
    hold, after, settle = (int(round(x / h)) for x in (hold_s, after_s, settle_s))
    steps_total = int(round(cfg.simulation.duration / h))
    rows = []
    k_lost = int(round(start_s / h))
    while k_lost + hold + after <= steps_total:
        row = {"t_lost_s": k_lost * h}
        for law in law_names():
            r = restart_after_hold(cfg, "insmc", module, k_lost, k_lost + hold, law,
                                   k_lost + hold + after)
            ok = len(r.error) > r.k_back  # not aborted during the hold
            row["error_at_restart_rad"] = float(r.error[r.k_back]) if ok else float("nan")
            row[law] = r.outcome(settle)
        rows.append(row)
        k_lost += int(round(step_s / h))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Print the sweep's table and its counts; 2 for a bad argument or configuration."""
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--config", default="a", help="a, b, c3, c6 or a YAML path (default a)")
    ap.add_argument("--hold", type=float, default=2.0, help="seconds the torque is held")
    ap.add_argument("--module", type=int, default=1, help="index of the faulty module (0-based)")
    ap.add_argument("--after", type=float, default=3.0, help="seconds run after the restart")
    args = ap.parse_args(argv)
    try:
        cfg = load_arm_config(args.config)
    except ConfigError as exc:
        print(f"fault_recovery: error: {exc}", file=sys.stderr)
        return 2
    if not 0 <= args.module < cfg.n or not args.hold > 0 or not args.after > 2.0:
        print(f"fault_recovery: error: need 0 <= --module < {cfg.n}, --hold > 0 and --after > 2",
              file=sys.stderr)
        return 2
    rows = sweep(cfg, args.hold, args.module, after_s=args.after)
    name = cfg.modules[args.module].name
    print(f"{cfg.name}: {name} held {args.hold:g} s, then restarted with each law "
          f"(INSMC before); outcome {args.after:g} s later")
    laws = law_names()
    print("| fault at (s) | error at restart (rad) | " + " | ".join(laws) + " |")
    print("|---|---|" + "---|" * len(laws))
    for r in rows:
        print(f"| {r['t_lost_s']:.2f} | {r['error_at_restart_rad']:.4f} | "
              + " | ".join(r[law] for law in laws) + " |")
    for law in laws:
        outcomes = ("recovered", "not recovered", "aborted")
        counts = {o: sum(r[law] == o for r in rows) for o in outcomes}
        print(f"{law}: " + ", ".join(f"{v} {k}" for k, v in counts.items()) + f" of {len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
