"""
The study verbs, in-process runs over many plants: smc-sweep, montecarlo, sweep, compare.

``smc-sweep`` is the sweep that set SMC's K. The module also holds the arguments the studies
share, and :func:`run_study`, which runs one and prints and writes its outputs. ``analysis`` is
imported when a verb runs, not when its parser is built: it takes about 1 s to import (numpy,
scipy, matplotlib), and ``--help`` takes 0.1 s.
"""

from __future__ import annotations

import json

from reconfig_insmc.cli.common import (
    UserError,
    duration,
    controllers_argument,
    load,
    positive_float,
    spread,
    study_executor,
    whole_number,
    writable_dir,
)


def run_study(args, module, label: str, run) -> int:
    """
    Run a study in ``--out``, print its summary and the files written; exit code 0.

    ``run(out=, resume=, progress=, jobs=, scheduler=)`` runs it; ``module`` (an ``analysis``
    study module) has its ``write_outputs(out, result)`` and ``format_summary(result)``. A
    :class:`~reconfig_insmc.analysis.studies.StudyError` becomes a UserError.
    """
    from reconfig_insmc.analysis import studies  # slow: see the module docstring

    out = writable_dir(args.out)
    try:
        result = run(
            out=out, resume=args.resume, progress=studies.progress_bar(label),
            **study_executor(args),
        )
    except studies.StudyError as exc:
        raise UserError(str(exc)) from None
    paths = module.write_outputs(out, result)
    print(module.format_summary(result))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def _checked_spec(make):
    """Return ``make()``, a study's specification; its StudyError becomes a UserError."""
    from reconfig_insmc.analysis.studies import StudyError  # slow: see the module docstring

    try:
        return make()
    except StudyError as exc:
        raise UserError(str(exc)) from None


def _configs(args) -> list:
    """Load ``--configs`` and check ``--duration`` against each: one error line before any run."""
    cfgs = [load(c) for c in args.configs]
    for cfg in cfgs:
        duration(args, cfg)
    return cfgs


def cmd_smc_sweep(args) -> int:
    """Run ``smc-sweep``: SMC's gain K over a grid on the catalogue plants."""
    from reconfig_insmc.analysis import studies  # slow: see the module docstring
    from reconfig_insmc.analysis.experiments import SMC_GAIN_GRID, SWEEP_CONFIGS
    from reconfig_insmc.analysis.plotting import smc_sweep_figure
    from reconfig_insmc.analysis.sweep import smc_threshold_sweep

    cfgs = [load(c) for c in (args.configs or SWEEP_CONFIGS)]  # one error line before any run
    out = writable_dir(args.out)
    try:
        table, data = smc_threshold_sweep(
            cfgs, tuple(args.gains or SMC_GAIN_GRID), args.duration,
            progress=studies.progress_bar("smc-sweep"), **study_executor(args),
        )
    except studies.StudyError as exc:
        raise UserError(str(exc)) from None
    (out / "smc_gain_sweep.md").write_text(table)
    (out / "smc_gain_sweep.json").write_text(json.dumps(data, indent=2) + "\n")
    smc_sweep_figure(data["rows"], data["thresholds"], out / "fig_smc_sweep.png")
    print(table)
    print(f"wrote {out / 'smc_gain_sweep.md'}, smc_gain_sweep.json and fig_smc_sweep.png")
    return 0


def cmd_montecarlo(args) -> int:
    """Run ``montecarlo``: the laws on plants drawn around one configuration's true values."""
    from reconfig_insmc.analysis import montecarlo as mc  # slow: see the module docstring

    cfg = load(args.config)
    seconds = duration(args, cfg)
    return run_study(
        args, mc, f"montecarlo {cfg.name}",
        lambda **kw: mc.run_montecarlo(
            cfg, args.samples, spread=args.spread, seed=args.seed, duration=seconds,
            controllers=args.controllers, **kw,
        ),
    )


def cmd_sweep(args) -> int:
    """Run ``sweep``: one law's gain over a grid on drawn plants."""
    from reconfig_insmc.analysis import sweep  # slow: see the module docstring

    cfgs = _configs(args)
    study = _checked_spec(lambda: sweep.SweepSpec.from_arguments(
        cfgs, law=args.law, gain=args.gain, scale=args.scale, grid=args.grid,
        others=args.others or (), samples=args.samples, spread=args.spread,
        seed=args.seed, duration=args.duration, nominal=args.nominal,
    ))
    return run_study(args, sweep, "sweep", lambda **kw: sweep.run_sweep(study, **kw))


def cmd_compare(args) -> int:
    """Run ``compare``: the leaderboard of laws x configurations x drawn plants."""
    from reconfig_insmc.analysis import leaderboard  # slow: see the module docstring

    cfgs = _configs(args)
    study = _checked_spec(lambda: leaderboard.CompareSpec.from_arguments(
        cfgs, laws=args.laws, reference=args.reference, samples=args.samples,
        spread=args.spread, seed=args.seed, duration=args.duration,
        failure_threshold_m=args.failure_threshold_mm * 1e-3,
    ))
    return run_study(
        args, leaderboard, "compare", lambda **kw: leaderboard.run_compare(study, **kw)
    )


def study_arguments(p, samples: int) -> None:
    """Add the arguments every study takes: draws, duration, executor, output, resume."""
    p.add_argument("--samples", type=whole_number(1), default=samples,
                   help=f"drawn plants (default {samples})")
    p.add_argument(
        "--spread",
        type=spread,
        default=0.2,
        help="relative half-width F of the uniform draws, 0 <= F < 1 (default 0.2)",
    )
    p.add_argument("--seed", type=whole_number(0), default=0)
    p.add_argument(
        "--jobs", type=whole_number(1), default=None,
        help="local processes (default: the cores; 1: in this process)",
    )
    p.add_argument(
        "--scheduler", default=None, metavar="ADDRESS",
        help="run on a dask.distributed cluster: its scheduler's address (tcp://HOST:8786), "
        "or local:N to start N workers here (needs the [distributed] extra)",
    )
    p.add_argument(
        "--duration", type=positive_float, default=None, help="seconds (default: the config's)"
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--resume", action="store_true",
        help="finish the interrupted study in --out: run only the runs its runs.csv lacks",
    )


def add_smc_sweep(sw) -> None:
    """Declare the arguments of ``smc-sweep``."""
    sw.add_argument("--out", required=True)
    sw.add_argument("--duration", type=positive_float, default=10.0)
    sw.add_argument(
        "--configs", nargs="+", metavar="CONFIG", help="arm descriptions (default: a b c3)"
    )
    sw.add_argument(
        "--gains",
        nargs="+",
        type=positive_float,
        metavar="K",
        help="switching gains in N m (default: 0.01 x 2^(i/4), i = 0..16)",
    )
    sw.add_argument(
        "--jobs", type=whole_number(1), default=None,
        help="local processes (default: the cores; 1: in this process)",
    )
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="a dask.distributed cluster, as for sweep")
    sw.set_defaults(func=cmd_smc_sweep)


def add_montecarlo(mc) -> None:
    """Declare the arguments of ``montecarlo``."""
    mc.add_argument("--config", required=True, help="a, b, c3 or a path to an arm description")
    study_arguments(mc, samples=100)
    controllers_argument(mc, "the laws to run on each plant (default: every installed law)")
    mc.set_defaults(func=cmd_montecarlo)


def add_sweep(swp) -> None:
    """Declare the arguments of ``sweep``."""
    swp.add_argument("--configs", nargs="+", default=["a"], metavar="CONFIG",
                     help="arm descriptions (default: a)")
    swp.add_argument("--law", required=True, help="the law whose gain is swept")
    g = swp.add_mutually_exclusive_group(required=True)
    g.add_argument("--gain", metavar="NAME",
                   help="set this gain to each grid value on every module (e.g. gain_nm)")
    g.add_argument("--scale", nargs="+", metavar="NAME",
                   help="multiply these gains of every module by each grid value (a common "
                   "scale of the catalogue's values)")
    swp.add_argument("--grid", nargs="+", type=float, required=True, metavar="V",
                     help="the grid: gain values, or factors with --scale")
    swp.add_argument("--others", nargs="+", metavar="LAW",
                     help="other laws run at their catalogue gains, for comparison")
    swp.add_argument("--nominal", action="store_true",
                     help="on the catalogue's plant alone, no draws (--samples is not used)")
    study_arguments(swp, samples=30)
    swp.set_defaults(func=cmd_sweep)


def add_compare(cmp_) -> None:
    """Declare the arguments of ``compare``."""
    cmp_.add_argument("--configs", nargs="+", default=["a", "b"], metavar="CONFIG",
                      help="arm descriptions (default: a b)")
    cmp_.add_argument("--laws", nargs="+", default=None, metavar="LAW",
                      help="the laws (default: every registered law)")
    cmp_.add_argument("--reference", default=None, metavar="LAW",
                      help="the law the others are paired against (default: smc, or the first)")
    cmp_.add_argument("--failure-threshold-mm", type=positive_float, default=0.15,
                      metavar="MM",
                      help="a run fails when it aborts or its end-effector RMS error is above "
                      "this (mm, default 0.15)")
    study_arguments(cmp_, samples=100)
    cmp_.set_defaults(func=cmd_compare)
