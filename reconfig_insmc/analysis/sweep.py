"""
Gain sweeps (``reconfig-insmc sweep``): one law's gain over a grid, on drawn plants.

One law, one gain set to each value of a grid on every module (``gain``), or several gains
multiplied by each factor of the grid (``scale``: a common scale of the catalogue's values),
over ``samples`` plants drawn as ``montecarlo`` draws them (the same plants at every grid point
and for every law: paired). Other laws (``others``) run at their catalogue gains beside it.

Per configuration, law and grid point: the tracking (end-effector RMS error, median and p95)
against the chattering (motor-torque total variation summed over the joints, median) and
against the wall force (constraint-force RMS, median), with the non-dominated points
(:func:`non_dominated`: no other point is at least as good on both and better on one) of every
law and grid point marked, for the median and for the p95 of the tracking.

Outputs (docs/outputs.md): ``runs.csv``, ``summary.json`` (the same bytes for the same
arguments whatever the executor) and ``fig_tradeoff.png``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

from reconfig_insmc.analysis import montecarlo as mc
from reconfig_insmc.analysis import studies
from reconfig_insmc.analysis.experiments import sliding_ratio, smc_sweep_report
from reconfig_insmc.core.registry import check_law_gains, GainError

SUMMARY_FORMAT = "reconfig_insmc.sweep/1"
CATALOGUE = "catalogue"
NOMINAL = "nominal"
#: the trade-off panels: (name, measure of a run, axis label)
PANELS = (
    ("torque_tv", "motor-torque total variation, summed over the joints, median (N m/s)"),
    ("wall_force", "wall-force RMS, median (N)"),
)


# --------------------------------------------------------------------------- gains
def law_gains(module, law: str) -> dict:
    """Return the gains of ``law`` on ``module``: {dotted parameter name: value}."""
    g = module.gains.get(law)
    if g is None:
        raise studies.StudyError(f"law {law!r} has no gains on module {module.name}")
    return g


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def gain_names(gains: dict) -> list[str]:
    """Return the numeric gains of ``gains`` (numbers, or sequences of numbers)."""
    return [k for k, v in gains.items()
            if _number(v) or (isinstance(v, (tuple, list)) and v and all(map(_number, v)))]


def with_gains(cfg, law: str, names, value: float, scale: bool):
    """
    Return ``cfg`` with the gains ``names`` of ``law`` set to ``value`` on every module.

    With ``scale``, each is multiplied by ``value`` instead (a sequence element by element).
    The gains are validated by the law (``registry.check_law_gains``).
    """
    mods = []
    for m in cfg.modules:
        g = dict(law_gains(m, law))
        for name in names:
            old = g[name]
            if scale:
                g[name] = (type(old)(x * value for x in old) if isinstance(old, (tuple, list))
                           else old * value)
            else:
                g[name] = value
        try:
            g = check_law_gains(law, g)
        except GainError as exc:
            raise studies.StudyError(f"{law} gains {', '.join(names)} at {value:g}: {exc}") \
                from None
        mods.append(dataclasses.replace(m, gains={**m.gains, law: g}))
    return dataclasses.replace(cfg, modules=tuple(mods))


def sliding_ratios(cfg, law: str, arrays: dict) -> dict:
    """
    Return ``joints.<j>.sliding_ratio`` of an SMC run: RMS(s) / (b K h) per joint.

    :func:`reconfig_insmc.analysis.experiments.sliding_ratio`: below 1 the joint slides.
    """
    return {f"joints.{m.name}.sliding_ratio": r
            for m, r in zip(cfg.modules, sliding_ratio(cfg, arrays))}


def non_dominated(points: list) -> list[bool]:
    """
    Mark the points (x, y) no other point dominates, both to be minimized.

    (x', y') dominates (x, y) when x' <= x and y' <= y with one of them strictly lower. A point
    with a None coordinate is not on the front and dominates nothing.
    """
    ok = [p is not None and None not in p and all(map(math.isfinite, p)) for p in points]
    out = []
    for i, p in enumerate(points):
        if not ok[i]:
            out.append(False)
            continue
        out.append(not any(
            ok[j] and q[0] <= p[0] and q[1] <= p[1] and (q[0] < p[0] or q[1] < p[1])
            for j, q in enumerate(points) if j != i
        ))
    return out


# --------------------------------------------------------------------------- the study
@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A sweep: arms, the law and its gains, the grid, the other laws, the draws."""

    cfgs: tuple
    law: str
    names: tuple
    scale: bool
    grid: tuple
    others: tuple
    samples: int
    spread: float
    seed: int
    durations: tuple
    nominal: bool = False
    sliding_ratio: bool = False

    @classmethod
    def from_arguments(cls, cfgs, law, gain=None, scale=None, grid=(), others=(), samples=30,
                       spread=mc.DEFAULT_SPREAD, seed=0, duration=None, nominal=False,
                       sliding_ratio=False) -> "SweepSpec":
        """
        Check the arguments (StudyError, one line, for a bad one) and build the sweep.

        ``nominal``: on the catalogue's plant alone (no draws: ``samples`` 0); with
        ``sliding_ratio`` (SMC only) each run also gives ``joints.<j>.sliding_ratio``
        (:func:`sliding_ratios`).
        """
        known = studies.available_laws()
        for x in (law, *others):
            if x not in known:
                raise studies.StudyError(f"unknown law {x!r}; the laws are {', '.join(known)}")
        if law in others:
            raise studies.StudyError(f"--others: {law!r} is the swept law")
        if (gain is None) == (not scale):
            raise studies.StudyError("give one of --gain NAME or --scale NAME [NAME ...]")
        names = (gain,) if gain is not None else tuple(dict.fromkeys(scale))
        g0 = law_gains(cfgs[0].modules[0], law)
        for name in names:
            if name not in g0:
                raise studies.StudyError(
                    f"law {law!r} has no gain {name!r}; its gains are "
                    f"{', '.join(gain_names(g0))}"
                )
            v = g0[name]
            if name not in gain_names(g0):
                raise studies.StudyError(f"{law} gain {name!r} is not a number")
            if not _number(v) and gain is not None:
                raise studies.StudyError(
                    f"{law} gain {name!r} has {len(v)} values: sweep it with --scale"
                )
        grid = tuple(float(v) for v in grid)
        if not grid:
            raise studies.StudyError("--grid: give at least one value")
        for v in grid:
            if not math.isfinite(v) or v < 0 or (scale and v == 0):
                raise studies.StudyError(
                    f"--grid: {v!r} is not a {'positive factor' if scale else 'gain >= 0'}"
                )
        if len(set(grid)) != len(grid):
            raise studies.StudyError("--grid: a value given twice")
        names_c = [c.name for c in cfgs]
        if len(set(names_c)) != len(names_c):
            raise studies.StudyError(f"two configurations of the same name: "
                                     f"{', '.join(names_c)}")
        if sliding_ratio and (law, *others) != ("smc",):
            raise studies.StudyError("the sliding ratio is SMC's: a sweep of smc alone")
        if nominal:
            samples = 0
        else:
            mc.check_draws(samples, spread, seed)
        durations = tuple(
            c.simulation.duration if duration is None else float(duration) for c in cfgs
        )
        return cls(tuple(cfgs), law, names, bool(scale), grid, tuple(others), samples, spread,
                   seed, durations, bool(nominal), bool(sliding_ratio))

    def points(self) -> list[tuple[str, str, float | None]]:
        """Return (law, point label, grid value) of every point: the grid, then the others."""
        return [(self.law, f"{v:g}", v) for v in self.grid] + [
            (x, CATALOGUE, None) for x in self.others
        ]

    def study(self) -> tuple[studies.StudySpec, list[studies.Task]]:
        """Return the engine's spec and tasks: per arm, point and drawn plant."""
        spec = studies.StudySpec(
            params={
                "study": "sweep",
                "configs": [[c.name, studies.config_digest(c)] for c in self.cfgs],
                "law": self.law,
                "gains": list(self.names),
                "scale": self.scale,
                "grid": list(self.grid),
                "others": list(self.others),
                "samples": self.samples,
                "spread": self.spread,
                "seed": self.seed,
                "durations_s": list(self.durations),
                "nominal": self.nominal,
                "sliding_ratio": self.sliding_ratio,
            },
            key_columns=("config", "law", "point", "sample"),
            param_columns=mc.param_columns(self.cfgs),
            metric_columns=mc.metric_columns(self.cfgs) + (
                tuple(dict.fromkeys(f"joints.{m.name}.sliding_ratio" for c in self.cfgs
                                    for m in c.modules)) if self.sliding_ratio else ()),
        )
        tasks = []
        for cfg, duration in zip(self.cfgs, self.durations):
            draws = [(NOMINAL, None, cfg, mc.draw_plant(cfg, 0, 0.0)[1])] if self.nominal else []
            for i in range(self.samples):
                s = mc.sample_seed(self.seed, i)
                draws.append((i, s, *mc.draw_plant(cfg, s, self.spread)))
            for law, label, v in self.points():
                for i, s, plant, values in draws:
                    if v is not None:
                        plant = with_gains(plant, law, self.names, v, self.scale)
                    tasks.append(studies.Task((cfg.name, law, label, i),
                                              (i, law, s, plant, duration, values)))
        return spec, tasks


def run_sweep(study: SweepSpec, *, jobs: int | None = None, scheduler: str | None = None,
              out: Path | None = None, resume: bool = False, progress=None) -> dict:
    """Run the sweep on the engine; return {"study", "spec", "result", "summary"}."""
    spec, tasks = study.study()
    jobs = studies.default_jobs() if jobs is None else int(jobs)
    worker = (functools.partial(mc.run_sample, diagnostics=sliding_ratios)
              if study.sliding_ratio else mc.run_sample)
    res = studies.run_study(
        spec, tasks, worker, jobs=jobs, scheduler=scheduler,
        journal=None if out is None else Path(out) / "runs.csv", resume=resume,
        progress=progress,
    )
    return {"study": study, "spec": spec, "result": res, "summary": summarize(study, res.rows)}


def summarize(study: SweepSpec, rows: list[dict]) -> dict:
    """Build summary.json: per arm, every point's statistics and its place on the fronts."""
    configs = {}
    for cfg, duration in zip(study.cfgs, study.durations):
        joints = [m.name for m in cfg.modules]
        pts = []
        for law, label, v in study.points():
            mine = [r for r in rows if r["config"] == cfg.name and r["law"] == law
                    and str(r["point"]) == label]
            ee = [e for e in map(studies.tracking, mine) if e is not None]
            pts.append({
                "law": law,
                "point": label,
                "value": v,
                "runs": len(mine),
                "completed": len(ee),
                "end_effector_rms_m": mc.quantiles(ee),
                "torque_tv": mc.quantiles([x for x in (studies.chattering(r, joints)
                                                       for r in mine) if x is not None]),
                "wall_force": mc.quantiles([x for x in map(studies.wall_force, mine)
                                            if x is not None]),
            })
        for panel, _ in PANELS:
            for stat in ("median", "p95"):
                front = non_dominated([
                    (p["end_effector_rms_m"][stat], p[panel]["median"]) for p in pts
                ])
                for p, f in zip(pts, front):
                    p.setdefault("front", {})[f"{panel}.{stat}"] = f
        configs[cfg.name] = {"joints": joints, "duration_s": duration, "points": pts}
    return {
        "format": SUMMARY_FORMAT,
        "law": study.law,
        "gains": list(study.names),
        "scale": study.scale,
        "grid": list(study.grid),
        "others": list(study.others),
        "samples": study.samples,
        "spread": study.spread,
        "seed": study.seed,
        "distribution": mc.DISTRIBUTION,
        "front": "non-dominated in (end-effector RMS median or p95, the panel's median), "
                 "both minimized, over every law and grid point",
        "configs": configs,
    }


def smc_threshold_sweep(cfgs, gains, duration=10.0, *, jobs=None, scheduler=None,
                        progress=None) -> tuple[str, dict]:
    """
    Run the sweep that set SMC's K: ``gain_nm`` on ``gains``, the catalogue's plants, ``cfgs``.

    A case of :class:`SweepSpec` (``nominal``, ``sliding_ratio``), on the study engine; returns
    :func:`reconfig_insmc.analysis.experiments.smc_sweep_report` of its runs.
    """
    study = SweepSpec.from_arguments(cfgs, "smc", gain="gain_nm", grid=gains, duration=duration,
                                     nominal=True, sliding_ratio=True)
    res = run_sweep(study, jobs=jobs, scheduler=scheduler, progress=progress)
    by = {(r["config"], str(r["point"])): r for r in res["result"].rows}
    rows = []
    for k in study.grid:
        for cfg in cfgs:
            r = by[(cfg.name, f"{k:g}")]
            m = r["metrics"]
            for mod in cfg.modules:
                j = f"joints.{mod.name}."
                rows.append({
                    "K": k,
                    "config": cfg.name,
                    "joint": mod.name,
                    "type": mod.type_name,
                    "ratio": m.get(j + "sliding_ratio", math.inf),
                    "motor_rms_error_rad": m.get(j + "motor_rms_error_rad"),
                    "rms_error_rad": m.get(j + "rms_error_rad"),
                    "torque_tv_nm_per_s": m.get(j + "torque_tv_nm_per_s"),
                    "end_effector_rms_error_m": m.get("end_effector.rms_error_m"),
                    "events": len(r["events"]),
                })
    return smc_sweep_report(rows)


# --------------------------------------------------------------------------- outputs
def write_outputs(out: Path, result: dict) -> list[Path]:
    """Write runs.csv, summary.json and fig_tradeoff.png in ``out``; return their paths."""
    return studies.write_outputs(
        out, result["spec"], result["result"].records, result["summary"],
        ("fig_tradeoff.png", lambda p: tradeoff_figure(result["summary"], p)),
    )


def tradeoff_figure(summary: dict, path: Path) -> None:
    """
    Draw the trade-off: tracking against chattering and against wall force, per arm.

    Each point: median (filled) and p95 (open) of the end-effector RMS error, joined by a
    line, labelled with its grid value; the non-dominated fronts of the medians (solid) and of
    the p95s (dashed) drawn through their points.
    """
    import matplotlib  # slow to import, and only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cfgs = list(summary["configs"])
    fig, axes = plt.subplots(len(cfgs), len(PANELS), figsize=(11.5, 4.4 * len(cfgs)),
                             squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    laws = list(dict.fromkeys([summary["law"], *summary["others"]]))
    what = "/".join(summary["gains"]) + (" scaled by" if summary["scale"] else " =")
    for r, cname in enumerate(cfgs):
        pts = summary["configs"][cname]["points"]
        for ax, (panel, label) in zip(axes[r], PANELS):
            for p in pts:
                x = p[panel]["median"]
                m, q = p["end_effector_rms_m"]["median"], p["end_effector_rms_m"]["p95"]
                if x is None or m is None:
                    continue
                col = colors[laws.index(p["law"]) % len(colors)]
                ax.plot([x, x], [1e3 * m, 1e3 * q], color=col, lw=0.8, alpha=0.6)
                ax.plot([x], [1e3 * m], "o", color=col)
                ax.plot([x], [1e3 * q], "o", mfc="none", color=col)
                tag = p["law"].upper() + (f" {p['point']}" if p["value"] is not None else "")
                ax.annotate(tag, (x, 1e3 * q), textcoords="offset points", xytext=(4, 3),
                            fontsize=7, color=col)
            for stat, ls in (("median", "-"), ("p95", "--")):
                front = sorted(
                    (p[panel]["median"], 1e3 * p["end_effector_rms_m"][stat])
                    for p in pts if p["front"][f"{panel}.{stat}"]
                )
                if front:
                    xs, ys = zip(*front)
                    ax.step(xs, ys, where="post", color="k", ls=ls, lw=1, alpha=0.7,
                            label=f"non-dominated front ({stat})")
                    ax.plot(xs, ys, "s", ms=11, mfc="none", mec="k", alpha=0.5)
            ax.set_xlabel(label, fontsize=8)
            ax.set_ylabel("end-effector RMS error (mm): median (filled), p95 (open)",
                          fontsize=8)
            ys = [1e3 * p["end_effector_rms_m"][k] for p in pts for k in ("median", "p95")
                  if p["end_effector_rms_m"][k] is not None]
            if ys and min(ys) > 0 and max(ys) > 20 * min(ys):
                ax.set_yscale("log")
                ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
                ax.yaxis.set_major_formatter(
                    matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
                ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
            ax.set_title(f"configuration {cname}: {summary['law'].upper()} {what} "
                         f"{', '.join(f'{v:g}' for v in summary['grid'])}", fontsize=9)
    fig.suptitle(f"{summary['samples']} plants drawn \u00b1{100 * summary['spread']:g} % "
                 "around the catalogue, the same plants at every point", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_summary(result: dict) -> str:
    """One line per arm and point: tracking median/p95, chattering, wall force, fronts."""
    s, res = result["summary"], result["result"]
    lines = []
    for cname, c in s["configs"].items():
        lines.append(f"configuration {cname}: "
                     + (f"{s['samples']} drawn plants" if s["samples"] else "the nominal plant"))
        for p in c["points"]:
            ee, tv, f = p["end_effector_rms_m"], p["torque_tv"], p["wall_force"]
            on = [k for k, v in p["front"].items() if v]
            tag = p["law"].upper() + (f" {p['point']}" if p["value"] is not None else
                                      " (catalogue)")
            if ee["median"] is None:
                lines.append(f"  {tag}: no completed run")
                continue
            lines.append(
                f"  {tag}: EE RMS median {1e3 * ee['median']:.4f} mm, p95 "
                f"{1e3 * ee['p95']:.4f} mm; torque TV {tv['median']:.1f} N m/s; wall force "
                f"{f['median']:.2f} N; {p['completed']}/{p['runs']} completed"
                + (f"; on the front: {', '.join(on)}" if on else "")
            )
    lines.append(f"  {len(res.wall_s)} runs here ({res.done_before} before), {res.sim_s:.1f} "
                 f"simulated s in {res.wall_time_s:.1f} wall s on {res.where}")
    return "\n".join(lines)
