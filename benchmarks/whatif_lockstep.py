#!/usr/bin/env python3
"""
Lockstep steps/s of the unchanged system and of what-if variants, side by side in one run.

    . .venv/bin/activate
    export AMENT_PREFIX_PATH=$PWD/.venv ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    python benchmarks/whatif_lockstep.py                        # config A, 2 s per run, 2 rounds
    python benchmarks/whatif_lockstep.py --config c6 --rounds 1
    python benchmarks/whatif_lockstep.py --variants free_plant free_plant,no_outputs,no_clock

Each variant runs the real recorder and module processes with a plant_simulator patched by
benchmarks/_whatif_simulator.py (free_plant: no IK and no integration; no_outputs: no
per-step output topics; no_clock: no /clock). Rounds interleave the variants, and each
variant's best round is compared with the baseline's best, so slow phases of a shared machine
hit all variants alike. Answers "how fast could lockstep be if X cost nothing"; the patched
runs are timing experiments, not results.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ros_env_defaults, write_six_module_config  # noqa: E402
from profile_lockstep import run_profiled  # noqa: E402

DEFAULT_VARIANTS = [
    "",
    "free_plant",
    "no_outputs",
    "no_clock",
    "no_outputs,no_clock",
    "free_plant,no_outputs,no_clock",
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument(
        "--config", default="a", help="a, b, c3, c6 (generated 6-module arm) or a path"
    )
    ap.add_argument("--controller", default="insmc", help="an installed law")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument(
        "--variants",
        nargs="+",
        default=None,
        help="comma-separated patch sets; the baseline (no patch) is always included",
    )
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    ros_env_defaults()
    out = args.out or Path(tempfile.mkdtemp(prefix="whatif_lockstep_"))
    config = str(write_six_module_config(out / "c6")) if args.config == "c6" else args.config
    from reconfig_insmc.core.config import load_arm_config

    h = load_arm_config(config).simulation.control_period
    variants = [""] + [v for v in (args.variants or DEFAULT_VARIANTS) if v]
    best: dict[str, float] = {}
    runs: dict[str, list] = {v: [] for v in variants}
    for r in range(max(1, args.rounds)):
        for v in variants:
            name = v or "baseline"
            res = run_profiled(
                config,
                args.controller,
                args.duration,
                "lockstep",
                out / f"r{r}_{name.replace(',', '+')}",
                "none",
                whatif=v,
            )
            try:
                sps = float(res["status"].get("steps_per_s", "nan"))
            except (TypeError, ValueError):
                sps = float("nan")
            ok = res.get("simulator_exit") == 0
            runs[v].append(sps if ok else None)
            if ok and sps == sps:
                best[v] = max(best.get(v, 0.0), sps)
            print(
                f"round {r + 1}: {name:32s} {sps:7.0f} steps/s"
                + (
                    ""
                    if ok
                    else f"  (simulator exit {res.get('simulator_exit')}, logs in "
                    f"{res['out']}/logs)"
                ),
                file=sys.stderr,
                flush=True,
            )
    base = best.get("")
    print(
        f"lockstep what-if, config {args.config}, {args.duration:g} s per run, best of "
        f"{args.rounds} "
        f"round(s); run dirs in {out}"
    )
    print(f"{'variant':34s} {'steps/s':>8s} {'x RT':>6s} {'us/step':>8s} {'vs baseline':>11s}")
    for v in variants:
        b = best.get(v)
        name = v or "baseline (unchanged)"
        if b is None:
            print(f"{name:34s} {'failed':>8s}")
            continue
        ratio = f"{b / base:.2f}x" if base else "n/a"
        print(f"{name:34s} {b:8.0f} {b * h:6.2f} {1e6 / b:8.0f} {ratio:>11s}")
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "config": args.config,
                    "duration_s": args.duration,
                    "runs": runs,
                    "best_steps_per_s": best,
                },
                indent=2,
            )
            + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
