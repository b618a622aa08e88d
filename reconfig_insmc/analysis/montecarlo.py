"""
Monte-Carlo robustness: the laws on plants drawn around the catalogue's true values.

Each sample draws the TRUE plant parameters of every module (docs/parameters.md, "Monte-Carlo
distributions"): x = x_true (1 + F u) with u uniform on [-1, 1], independently per module and
parameter, F the spread (relative half-width). The controllers keep their nominal parameters.
Both controllers run on the same drawn plant (a paired comparison). Sample i draws from
``numpy.random.SeedSequence(seed, spawn_key=(i,))`` (the i-th of ``SeedSequence(seed).spawn``),
so a sample is the same whatever the executor. The runs go through the study engine
(:mod:`reconfig_insmc.analysis.studies`: a process pool or a dask cluster, runs.csv journaled,
``--resume``); :func:`draw_plant` and :func:`run_sample` are what ``sweep`` and ``compare`` use
too.

Outputs (docs/outputs.md): ``runs.csv`` (one row per sample and controller), ``summary.json``
(median, p5, p95 per controller and metric, and the paired fraction of samples where INSMC does
better; the same bytes for the same seed whatever ``jobs``) and ``fig5_montecarlo.png``.

Why one file of this length: the draws, the per-sample run and the summary are one study's,
and ``sweep`` and ``compare`` reuse the first two as they are.
"""

from __future__ import annotations

import dataclasses
import math
import resource
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from reconfig_insmc.analysis import studies
from reconfig_insmc.analysis.experiments import experiment_controllers, metrics_for
from reconfig_insmc.core.config import ArmConfig, inertia_problem, ModuleSpec
from reconfig_insmc.core.registry import law_names
from reconfig_insmc.core.simulation import SERIES, simulate

SUMMARY_FORMAT = "reconfig_insmc.montecarlo/1"
DEFAULT_SPREAD = 0.2
MAX_REDRAWS = 1000

# The drawn parameters of one module, in draw order: (column name, catalogue key it scales).
HD_PARAMETERS = (
    ("k_f0_nm_per_rad", "k_f0"),
    ("c_f_per_nm", "c_f"),
    ("k_w0_nm_per_rad", "k_w0"),
    ("c_w_per_nm", "c_w"),
    ("kinematic_error_rad", "kinematic_error"),
)
FRICTION_PARAMETERS = (
    ("b_f_nms_per_rad", "b_f"),
    ("f_c_nm", "f_c"),
    ("f_s_nm", "f_s"),
    ("f_tau_s2_per_rad2", "f_tau"),
    ("f_theta_nm", "f_theta"),
)
INERTIA_NAMES = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
PARAMETERS = (
    tuple(c for c, _ in HD_PARAMETERS)
    + tuple(c for c, _ in FRICTION_PARAMETERS)
    + ("rotor_inertia_kgm2", "rotor_transverse_inertia_kgm2", "link_mass_kg")
    + tuple(f"link_{k}_kgm2" for k in INERTIA_NAMES)
)
DISTRIBUTION = (
    "x = x_true (1 + F u), u ~ U(-1, 1), independent per module and parameter; the rotor's "
    "transverse inertia scales with its axial inertia (one factor); the link inertia's three "
    "principal factors are redrawn together until the tensor meets the triangle inequality"
)


#: invalid Monte-Carlo settings, or no valid draw: the studies' one error class
MonteCarloError = studies.StudyError


# --------------------------------------------------------------------------- drawing
def sample_seed(seed: int, sample: int) -> int:
    """Return the integer seed of sample ``sample`` (``numpy.random.default_rng`` redraws it)."""
    ss = np.random.SeedSequence(seed, spawn_key=(sample,))
    return int(ss.generate_state(1, dtype=np.uint64)[0])


def draw_module(
    m: ModuleSpec, rng: np.random.Generator, spread: float
) -> tuple[ModuleSpec, dict]:
    """
    Draw one module's true parameters around the catalogue's values.

    Returns the module (nominal model and gains untouched) and the drawn values by column name.
    """
    f = 1.0 + spread * rng.uniform(-1.0, 1.0, len(HD_PARAMETERS) + len(FRICTION_PARAMETERS) + 2)
    hd = dataclasses.replace(
        m.harmonic_drive,
        **{k: getattr(m.harmonic_drive, k) * float(x) for (_, k), x in zip(HD_PARAMETERS, f)},
    )
    f = f[len(HD_PARAMETERS):]
    fr = dataclasses.replace(
        m.friction,
        **{k: getattr(m.friction, k) * float(x) for (_, k), x in zip(FRICTION_PARAMETERS, f)},
    )
    f_rotor, f_mass = float(f[-2]), float(f[-1])
    i0 = np.array(m.link_inertia)
    t0 = np.array([[i0[0], i0[3], i0[4]], [i0[3], i0[1], i0[5]], [i0[4], i0[5], i0[2]]])
    for _ in range(MAX_REDRAWS):
        s = np.sqrt(1.0 + spread * rng.uniform(-1.0, 1.0, 3))
        t = t0 * np.outer(s, s)  # S I S with S = diag(sqrt(factor)): symmetric, positive
        inertia = tuple(float(x) for x in (t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[0, 2], t[1, 2]))
        if inertia_problem(inertia) is None:
            break
    else:
        raise MonteCarloError(
            f"module {m.name}: no link inertia meeting the triangle inequality in "
            f"{MAX_REDRAWS} draws at spread {spread:g}"
        )
    out = dataclasses.replace(
        m,
        harmonic_drive=hd,
        friction=fr,
        rotor_inertia=m.rotor_inertia * f_rotor,
        rotor_transverse_inertia=m.rotor_transverse_inertia * f_rotor,
        link_mass=m.link_mass * f_mass,
        link_inertia=inertia,
    )
    values = {c: getattr(hd, k) for c, k in HD_PARAMETERS}
    values.update({c: getattr(fr, k) for c, k in FRICTION_PARAMETERS})
    values["rotor_inertia_kgm2"] = out.rotor_inertia
    values["rotor_transverse_inertia_kgm2"] = out.rotor_transverse_inertia
    values["link_mass_kg"] = out.link_mass
    values.update({f"link_{k}_kgm2": v for k, v in zip(INERTIA_NAMES, inertia)})
    return out, values


def draw_plant(cfg: ArmConfig, seed: int, spread: float) -> tuple[ArmConfig, dict]:
    """
    Draw every module's true parameters of the arm ``cfg`` from ``default_rng(seed)``.

    Returns the arm and ``{"<module>.<parameter>": value}`` in column order.
    """
    rng = np.random.default_rng(seed)
    mods, values = [], {}
    for m in cfg.modules:
        dm, v = draw_module(m, rng, spread)
        mods.append(dm)
        values.update({f"{m.name}.{k}": float(x) for k, x in v.items()})
    return dataclasses.replace(cfg, modules=tuple(mods)), values


# --------------------------------------------------------------------------- one run
def flatten_metrics(m: dict) -> dict:
    """
    Flatten the numbers of a metrics.json document into columns, end-effector RMS error first.

    ``end_effector.<key>``, then ``joints.<joint>.<key>`` joint by joint, then
    ``constraint.<key>``.
    """
    out = {"end_effector.rms_error_m": float(m["end_effector"]["rms_error_m"])}
    groups = [("end_effector", m["end_effector"])]
    groups += [(f"joints.{j['name']}", j) for j in m["joints"]]
    groups += [("constraint", m["constraint"])]
    for prefix, d in groups:
        for k, v in d.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[f"{prefix}.{k}"] = float(v)
    return out


def run_sample(task: tuple, diagnostics: Callable | None = None) -> dict:
    """
    Run one Monte-Carlo task ``(sample, controller, seed, cfg, duration, params)``; its row.

    A run that aborts (harmonic-drive overload, non-finite state, or an error of the model on a
    drawn plant) gives a row with its event and no metrics. ``diagnostics(cfg, controller,
    arrays)`` (a module-level function, so that it pickles) adds its numbers to the metrics of
    a completed run. No overrun check (``simulate(check_overruns=False)``): a step's processor
    time, as the thread's clock reads it, depends on the machine and its moment, and a study's
    rows are the same bytes on any executor and any machine (a loaded CI machine once counted
    a ``controller_overrun`` under ``--jobs 2`` and not under ``--jobs 1``).
    """
    sample, controller, seed, cfg, duration, params = task
    row = {"sample": sample, "controller": controller, "seed": seed, "params": params}
    try:
        arrays, events, counters = simulate(cfg, controller, duration, check_overruns=False)
    except Exception as exc:  # the drawn plant breaks the model: a result, not a crash
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())
        ev = {"t": 0.0, "kind": "simulation_error", "module": "arm", "detail": detail, "count": 1}
        row.update(steps=0, sim_s=0.0, metrics={}, aborted=ev, events=[ev])
        return row
    ev = [e.as_dict() for e in events]
    row.update(steps=counters["control_steps"], events=ev, aborted=counters["aborted"])
    row["sim_s"] = counters["control_steps"] * cfg.simulation.control_period
    row["metrics"] = (
        {}
        if counters["aborted"]
        else flatten_metrics(metrics_for(cfg, controller, arrays, ev, duration))
    )
    if diagnostics is not None and row["metrics"]:
        row["metrics"].update(diagnostics(cfg, controller, arrays))
    return row


# --------------------------------------------------------------------------- the whole run
def _cpu_time() -> float:
    """Return the CPU time (s) of this process and of its children that have ended."""
    t = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        t += r.ru_utime + r.ru_stime
    return t


def check_draws(samples: int, spread: float, seed: int) -> None:
    """Raise MonteCarloError for a number of samples, a spread or a seed out of range."""
    if not (isinstance(samples, int) and samples >= 1):
        raise MonteCarloError(f"samples must be a whole number >= 1, got {samples!r}")
    if not (math.isfinite(spread) and 0.0 <= spread < 1.0):
        raise MonteCarloError(f"spread must be >= 0 and < 1, got {spread!r}")
    if not (isinstance(seed, int) and seed >= 0):
        raise MonteCarloError(f"seed must be a whole number >= 0, got {seed!r}")


def param_columns(cfgs) -> tuple[str, ...]:
    """Return the drawn-parameter columns of the arms ``cfgs``: ``<module>.<parameter>``."""
    return tuple(dict.fromkeys(f"{m.name}.{p}" for c in cfgs for m in c.modules
                               for p in PARAMETERS))


def metric_columns(cfgs) -> tuple[str, ...]:
    """Return the metric columns of runs of the arms ``cfgs``, in first-seen order."""
    return tuple(dict.fromkeys(k for c in cfgs for k in _template_names(c)))


def run_montecarlo(
    cfg: ArmConfig,
    samples: int,
    spread: float = DEFAULT_SPREAD,
    seed: int = 0,
    jobs: int | None = None,
    duration: float | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    controllers: tuple[str, ...] | None = None,
    scheduler: str | None = None,
    out: Path | None = None,
    resume: bool = False,
) -> dict:
    """
    Run each law of ``controllers`` (default: every installed law) on ``samples`` drawn plants.

    Returns {"rows", "records", "spec", "summary", "cfg", "wall_time_s", "cpu_time_s",
    "sim_s", "jobs", "where"}; the rows are sorted by sample and controller (``cpu_time_s``:
    this process and its finished workers). ``progress(done, total, sim_s)`` is called after
    each run. ``jobs`` > 1 runs in a pool of spawned processes, 1 here; ``scheduler`` on a
    dask cluster (:func:`studies.executor`). With ``out``, each run is appended to
    ``out/runs.csv`` as it finishes; ``resume`` runs only those not there yet.
    """
    check_draws(samples, spread, seed)
    laws = tuple(controllers) if controllers else experiment_controllers()
    unknown = [c for c in laws if c not in law_names()]
    if unknown or len(set(laws)) != len(laws):
        raise MonteCarloError(
            f"controllers must be distinct installed laws ({', '.join(law_names())}), "
            f"got {', '.join(laws)}"
        )
    duration = cfg.simulation.duration if duration is None else float(duration)
    jobs = studies.default_jobs() if jobs is None else int(jobs)
    spec = studies.StudySpec(
        params={
            "study": "montecarlo",
            "config": cfg.name,
            "config_digest": studies.config_digest(cfg),
            "samples": samples,
            "spread": spread,
            "seed": seed,
            "duration_s": duration,
            "controllers": list(laws),
        },
        key_columns=("sample", "controller"),
        param_columns=param_columns([cfg]),
        metric_columns=metric_columns([cfg]),
    )
    tasks = []
    for i in range(samples):
        s = sample_seed(seed, i)
        plant, params = draw_plant(cfg, s, spread)
        tasks += [
            studies.Task((i, c), (i, c, s, plant, duration, params))
            for c in laws
        ]
    cpu0 = _cpu_time()
    res = studies.run_study(
        spec, tasks, run_sample, jobs=jobs, scheduler=scheduler,
        journal=None if out is None else Path(out) / "runs.csv", resume=resume,
        progress=progress,
    )
    summary = summarize(cfg, res.rows, samples=samples, spread=spread, seed=seed,
                        duration=duration, laws=laws)
    return {
        "rows": res.rows,
        "records": res.records,
        "spec": spec,
        "summary": summary,
        "cfg": cfg,
        "wall_time_s": res.wall_time_s,
        "cpu_time_s": _cpu_time() - cpu0,
        "sim_s": res.sim_s,
        "jobs": res.jobs,
        "where": res.where,
    }


# --------------------------------------------------------------------------- outputs
def quantiles(values: list[float]) -> dict:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if not len(a):
        return {"median": None, "p5": None, "p95": None}
    return {
        "median": float(np.median(a)),
        "p5": float(np.percentile(a, 5.0)),
        "p95": float(np.percentile(a, 95.0)),
    }


def metric_names(
    rows: list[dict], cfg: ArmConfig | None = None, law: str = "smc"
) -> list[str]:
    """
    Return every metric column, in first-seen order.

    With ``cfg``, the columns of the metrics of two control steps of it come first, so that the
    columns are the same when every run aborted.
    """
    names = list(_template_names(cfg, law)) if cfg is not None else []
    return list(dict.fromkeys(names + [k for r in rows for k in r["metrics"]]))


def _template_names(cfg: ArmConfig, law: str = "smc") -> list[str]:
    """
    Return the metric columns of a run of ``cfg``: those of the metrics of two steps of zeros.

    The names depend on the arm only (its joints), not on the law (``law`` names the document's
    controller) or the plant's numbers.
    """
    h = cfg.simulation.control_period
    arrays = {
        k: np.zeros((2,) + tuple(cfg.n if d == "n" else d for d in shape))
        for k, shape in SERIES.items()
    }
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return list(flatten_metrics(metrics_for(cfg, law, arrays, [], 2 * h)))


def summarize(
    cfg: ArmConfig,
    rows: list[dict],
    *,
    samples: int,
    spread: float,
    seed: int,
    duration: float,
    laws: tuple[str, ...] | None = None,
) -> dict:
    """
    Build the summary.json document: no wall times, no timestamps, only what the seed decides.

    ``paired.insmc_better_fraction[metric]``: over the samples where at least one controller
    completed the run, the fraction where INSMC's |value| is strictly lower than SMC's, a
    completed run counting as better than an aborted one (the paper's comparison: when both
    ran). ``laws``: the laws in the rows, in their order (default: as they first appear).
    """
    laws = tuple(laws) if laws else tuple(dict.fromkeys(r["controller"] for r in rows))
    names = metric_names(rows, cfg, laws[0] if laws else "smc")
    by = {(r["sample"], r["controller"]): r for r in rows}
    controllers = {}
    for c in laws:
        mine = [r for r in rows if r["controller"] == c]
        aborted: dict = {}
        events: dict = {}
        for r in mine:
            if r["aborted"]:
                k = r["aborted"]["kind"]
                aborted[k] = aborted.get(k, 0) + 1
            for kind in sorted({e["kind"] for e in r["events"]}):
                events[kind] = events.get(kind, 0) + 1
        controllers[c] = {
            "runs": len(mine),
            "completed": sum(1 for r in mine if not r["aborted"]),
            "aborted": dict(sorted(aborted.items())),
            "samples_with_event": dict(sorted(events.items())),
            "metrics": {
                k: quantiles([r["metrics"][k] for r in mine if k in r["metrics"]]) for k in names
            },
        }
    better = {k: 0 for k in names}
    compared = {k: 0 for k in names}
    counted = 0
    for i in range(samples if {"smc", "insmc"} <= set(laws) else 0):
        sm, ins = by[(i, "smc")]["metrics"], by[(i, "insmc")]["metrics"]
        if by[(i, "smc")]["aborted"] and by[(i, "insmc")]["aborted"]:
            continue
        counted += 1
        for k in names:
            if k in sm and k in ins:
                compared[k] += 1
                better[k] += abs(ins[k]) < abs(sm[k])
            elif k in ins and by[(i, "smc")]["aborted"]:
                compared[k] += 1
                better[k] += 1
            elif k in sm and by[(i, "insmc")]["aborted"]:
                compared[k] += 1
    return {
        "format": SUMMARY_FORMAT,
        "config": cfg.name,
        "joints": [m.name for m in cfg.modules],
        "samples": samples,
        "spread": spread,
        "seed": seed,
        "duration_s": duration,
        "control_period_s": cfg.simulation.control_period,
        "distribution": DISTRIBUTION,
        "parameters": list(PARAMETERS),
        "controllers": controllers,
        "paired": {
            "samples": counted,
            "insmc_better_fraction": {
                k: (better[k] / compared[k] if compared[k] else None) for k in names
            },
        },
    }


def write_outputs(out: Path, result: dict) -> list[Path]:
    """Write runs.csv, summary.json and fig5_montecarlo.png in ``out``; return their paths."""
    return studies.write_outputs(
        out, result["spec"], result["records"], result["summary"],
        ("fig5_montecarlo.png", lambda p: montecarlo_figure(result["rows"], result["summary"], p)),
    )


def montecarlo_figure(rows: list[dict], summary: dict, path: Path) -> None:
    """
    Draw Fig. 5: the distributions over the drawn plants, SMC beside INSMC.

    End-effector RMS error, torque total variation per joint, constraint force RMS; each panel
    gives the paired fraction of samples where INSMC is lower.
    """
    import matplotlib  # slow to import, and only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    laws = list(summary["controllers"])
    palette = ("tab:red", "tab:green", "tab:purple", "tab:blue", "tab:orange", "tab:brown")
    color = {c: palette[i % len(palette)] for i, c in enumerate(laws)}
    label = {c: c.upper() for c in laws}
    joints = summary["joints"]
    panels = [
        ("end-effector RMS error (mm)", [("", "end_effector.rms_error_m")], 1e3),
        (
            "motor torque total variation (N m/s)",
            [(j, f"joints.{j}.torque_tv_nm_per_s") for j in joints],
            1.0,
        ),
        ("constraint force RMS (N)", [("", "constraint.force_rms_n")], 1.0),
    ]
    fig, axes = plt.subplots(
        1, 3, figsize=(4.2 + 1.6 * len(joints) + 6.4, 4.6), width_ratios=[1, len(joints), 1]
    )
    frac = summary["paired"]["insmc_better_fraction"]
    rng = np.random.default_rng(0)  # jitter of the dots
    for ax, (title, groups, scale) in zip(axes, panels):
        ticks, ticklabels, notes, drawn = [], [], [], []
        for g, (gname, key) in enumerate(groups):
            for c_i, c in enumerate(laws):
                vals = [
                    r["metrics"][key] * scale
                    for r in rows
                    if r["controller"] == c and key in r["metrics"]
                ]
                x = (len(laws) + 1) * g + c_i
                drawn += vals
                if vals:
                    ax.boxplot(
                        [vals],
                        positions=[x],
                        widths=0.7,
                        showfliers=False,
                        medianprops=dict(color="k"),
                        boxprops=dict(color=color[c]),
                        whiskerprops=dict(color=color[c]),
                        capprops=dict(color=color[c]),
                    )
                    ax.plot(
                        x + rng.uniform(-0.22, 0.22, len(vals)),
                        vals,
                        ".",
                        color=color[c],
                        alpha=0.45,
                        ms=4,
                    )
                ticks.append(x)
                ticklabels.append(label[c] + (f"\n{gname}" if gname else ""))
            f = frac.get(key)
            if f is not None:
                notes.append((gname + ": " if gname else "") + f"{100 * f:.0f} %")
        ax.set_xticks(ticks, ticklabels, fontsize=8)
        ax.set_xlim(-0.8, (len(laws) + 1) * len(groups) - 1.2)
        if drawn and min(drawn) > 0 and max(drawn) > 20 * min(drawn):
            ax.set_yscale("log")
            plain = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}")
            ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
            ax.yaxis.set_major_formatter(plain)
            ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_title(title, fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        if notes:
            ax.set_xlabel("INSMC lower on the same plant: " + ", ".join(notes), fontsize=9)
    ctrl = summary["controllers"]
    aborted = ", ".join(
        f"{label[c]} {ctrl[c]['runs'] - ctrl[c]['completed']}" for c in laws
    )
    fig.suptitle(
        f"Configuration {summary['config']}: {summary['samples']} plants drawn "
        f"\u00b1{100 * summary['spread']:g} % around the catalogue, {summary['duration_s']:g} s "
        f"each, nominal controllers (aborted runs: {aborted})",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- console
def format_summary(result: dict) -> str:
    """Format a few lines for the console: medians [p5, p95] and the paired fractions."""
    s = result["summary"]
    frac = s["paired"]["insmc_better_fraction"]
    keys = ["end_effector.rms_error_m"]
    keys += [f"joints.{j}.torque_tv_nm_per_s" for j in s["joints"]]
    keys += ["constraint.force_rms_n"]
    laws = list(s["controllers"])
    lines = [
        f"configuration {s['config']}: {s['samples']} samples x {len(laws)} controllers, spread "
        f"{s['spread']:g}, seed {s['seed']}, {s['duration_s']:g} s each"
    ]
    for c in laws:
        cs = s["controllers"][c]
        ab = ", ".join(f"{k} x{v}" for k, v in cs["aborted"].items()) or "none"
        lines.append(f"  {c.upper()}: {cs['completed']}/{cs['runs']} completed (aborted: {ab})")
    for k in keys:
        parts = []
        for c in laws:
            q = s["controllers"][c]["metrics"].get(k)
            if q and q["median"] is not None:
                parts.append(f"{c.upper()} {q['median']:.3g} [{q['p5']:.3g}, {q['p95']:.3g}]")
        f = frac.get(k)
        if parts:
            lines.append(
                f"  {k}: {'; '.join(parts)}"
                + (f"; INSMC lower in {100 * f:.0f} % of samples" if f is not None else "")
            )
    wall, cpu, sim = result["wall_time_s"], result["cpu_time_s"], result["sim_s"]
    lines.append(
        f"  {sim:.1f} simulated s in {wall:.1f} wall s: "
        f"{sim / max(wall, 1e-9):.2f} simulated s per wall s ({result['where']}); "
        f"{cpu:.1f} CPU s, {sim / max(cpu, 1e-9):.2f} simulated s per CPU s"
    )
    return "\n".join(lines)
