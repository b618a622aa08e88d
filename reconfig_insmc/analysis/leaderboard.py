"""
The leaderboard (``reconfig-insmc compare``): laws x configurations x drawn plants.

Every law runs on the nominal plant of each configuration and on ``samples`` plants drawn as
``montecarlo`` draws them (sample i from ``SeedSequence(seed, spawn_key=(i,))``, the same plant
for every law: a paired comparison). Per configuration and law, over the drawn plants:

- end-effector RMS error: median [p5, p95] and CVaR at 95 % (:func:`cvar`), and the nominal
  plant's;
- the failure rate (:func:`failed`, the one definition of a failure) with its 95 %
  Clopper-Pearson interval (:func:`clopper_pearson`);
- motor-torque total variation (summed over the joints), wall-force RMS, drive overloads;
- paired against a reference law: the fraction of plants each of the two wins, with its
  interval;
- the wall-clock cost per simulated second (``timing.json``: the only output that depends on
  the machine).

Outputs (docs/outputs.md): ``runs.csv``, ``summary.json`` (the same bytes for the same
arguments whatever the executor), ``leaderboard.md``, ``timing.json``, ``fig_leaderboard.png``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from reconfig_insmc.analysis import montecarlo as mc
from reconfig_insmc.analysis import studies

SUMMARY_FORMAT = "reconfig_insmc.compare/1"
CONFIDENCE = 0.95
CVAR_LEVEL = 0.95
DEFAULT_FAILURE_THRESHOLD_M = 0.15e-3
NOMINAL = "nominal"
FAILURE_DEFINITION = (
    "a run fails when it aborts (a drive overload, a non-finite state, an error of the model) "
    "or when its end-effector RMS error is above the threshold"
)


# --------------------------------------------------------------------------- statistics
def failed(row: dict, threshold_m: float) -> bool:
    """Say whether a run failed: it aborted, or its end-effector RMS error > ``threshold_m``."""
    e = studies.tracking(row)
    return bool(row["aborted"]) or e is None or e > threshold_m


def _log_pmf(i: int, n: int, p: float) -> float:
    if p <= 0.0:
        return 0.0 if i == 0 else -math.inf
    if p >= 1.0:
        return 0.0 if i == n else -math.inf
    return (math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1)
            + i * math.log(p) + (n - i) * math.log1p(-p))


def binomial_cdf(k: int, n: int, p: float) -> float:
    """P(X <= k) for X ~ Binomial(n, p), summed term by term."""
    return math.fsum(math.exp(_log_pmf(i, n, p)) for i in range(0, min(k, n) + 1))


def binomial_sf(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p), summed term by term (no cancellation)."""
    return math.fsum(math.exp(_log_pmf(i, n, p)) for i in range(max(k, 0), n + 1))


def _bisect(f: Callable[[float], float], increasing: bool) -> float:
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if (f(mid) > 0.0) == increasing:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-15:
            break
    return 0.5 * (lo + hi)


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """
    Return the exact (Clopper-Pearson) interval of a binomial proportion, k successes in n.

    The lower end p_L solves P(X >= k; p_L) = a/2 (0 when k = 0), the upper end p_U solves
    P(X <= k; p_U) = a/2 (1 when k = n), a = 1 - confidence: the beta quantiles
    B(a/2; k, n - k + 1) and B(1 - a/2; k + 1, n - k), found by bisection on the binomial
    distribution (both tails are monotone in p).
    """
    if not (isinstance(k, int) and isinstance(n, int) and 0 <= k <= n):
        raise ValueError(f"need whole numbers 0 <= k <= n, got k={k!r}, n={n!r}")
    if n == 0:
        return 0.0, 1.0
    a = 0.5 * (1.0 - confidence)
    lo = 0.0 if k == 0 else _bisect(lambda p: binomial_sf(k, n, p) - a, increasing=True)
    hi = 1.0 if k == n else _bisect(lambda p: binomial_cdf(k, n, p) - a, increasing=False)
    return lo, hi


def cvar(values: list[float], level: float = CVAR_LEVEL) -> float | None:
    """
    Return the conditional value at risk: the mean of the worst ceil((1 - level) n) values.

    For ``level`` 0.95 and 100 values, the mean of the 5 largest; None for no values.
    """
    a = sorted(v for v in values if math.isfinite(v))
    if not a:
        return None
    k = max(1, math.ceil((1.0 - level) * len(a) - 1e-9))
    return float(np.mean(a[-k:]))


def _proportion(k: int, n: int) -> dict:
    lo, hi = clopper_pearson(k, n)
    return {"count": k, "of": n, "fraction": (k / n if n else None), "ci95": [lo, hi]}


# --------------------------------------------------------------------------- the study
@dataclasses.dataclass(frozen=True)
class CompareSpec:
    """A compare study: the arms, the laws, the reference law, the draws and the threshold."""

    cfgs: tuple
    laws: tuple
    reference: str
    samples: int
    spread: float
    seed: int
    durations: tuple
    failure_threshold_m: float = DEFAULT_FAILURE_THRESHOLD_M

    @classmethod
    def from_arguments(cls, cfgs, laws=None, reference=None, samples=100,
                       spread=mc.DEFAULT_SPREAD, seed=0, duration=None,
                       failure_threshold_m=DEFAULT_FAILURE_THRESHOLD_M) -> "CompareSpec":
        """Check the arguments (StudyError, one line, for a bad one) and build the study."""
        known = studies.available_laws()
        laws = tuple(dict.fromkeys(laws or known))
        for law in laws:
            if law not in known:
                raise studies.StudyError(f"--laws: unknown law {law!r}; the laws are "
                                         f"{', '.join(known)}")
        if reference is None:
            reference = "smc" if "smc" in laws else laws[0]
        if reference not in laws:
            raise studies.StudyError(f"--reference {reference!r} is not one of the laws "
                                     f"compared ({', '.join(laws)})")
        names = [c.name for c in cfgs]
        if len(set(names)) != len(names):
            raise studies.StudyError(f"two configurations of the same name: {', '.join(names)}")
        mc.check_draws(samples, spread, seed)
        if not (math.isfinite(failure_threshold_m) and failure_threshold_m > 0):
            raise studies.StudyError(
                f"the failure threshold must be a positive number, got {failure_threshold_m!r}"
            )
        durations = tuple(
            c.simulation.duration if duration is None else float(duration) for c in cfgs
        )
        return cls(tuple(cfgs), laws, reference, samples, spread, seed, durations,
                   float(failure_threshold_m))

    def study(self) -> tuple[studies.StudySpec, list[studies.Task]]:
        """Return the engine's spec and tasks: per arm, the nominal plant then the draws."""
        spec = studies.StudySpec(
            params={
                "study": "compare",
                "configs": [[c.name, studies.config_digest(c)] for c in self.cfgs],
                "laws": list(self.laws),
                "samples": self.samples,
                "spread": self.spread,
                "seed": self.seed,
                "durations_s": list(self.durations),
            },
            key_columns=("config", "sample", "law"),
            param_columns=mc.param_columns(self.cfgs),
            metric_columns=mc.metric_columns(self.cfgs),
        )
        tasks = []
        for cfg, duration in zip(self.cfgs, self.durations):
            _, values = mc.draw_plant(cfg, 0, 0.0)  # the catalogue's values
            plants = [(NOMINAL, None, cfg, values)]
            for i in range(self.samples):
                s = mc.sample_seed(self.seed, i)
                plants.append((i, s, *mc.draw_plant(cfg, s, self.spread)))
            for sample, s, plant, values in plants:
                tasks += [
                    studies.Task((cfg.name, sample, law),
                                 (sample, law, s, plant, duration, values))
                    for law in self.laws
                ]
        return spec, tasks


def run_compare(study: CompareSpec, *, jobs: int | None = None, scheduler: str | None = None,
                out: Path | None = None, resume: bool = False, progress=None) -> dict:
    """Run the study on the engine; return {"study", "spec", "result", "summary", "timing"}."""
    spec, tasks = study.study()
    jobs = studies.default_jobs() if jobs is None else int(jobs)
    res = studies.run_study(
        spec, tasks, mc.run_sample, jobs=jobs, scheduler=scheduler,
        journal=None if out is None else Path(out) / "runs.csv", resume=resume,
        progress=progress,
    )
    return {"study": study, "spec": spec, "result": res, "summary": summarize(study, res.rows),
            "timing": timing(study, res)}


def summarize(study: CompareSpec, rows: list[dict]) -> dict:
    """Build summary.json: only what the arguments decide (no wall-clock time)."""
    thr = study.failure_threshold_m
    configs = {}
    for cfg, duration in zip(study.cfgs, study.durations):
        joints = [m.name for m in cfg.modules]
        mine = [r for r in rows if r["config"] == cfg.name]
        by = {(r["sample"], r["law"]): r for r in mine}
        laws = {}
        for law in study.laws:
            drawn = [by[(i, law)] for i in range(study.samples)]
            nominal = by[(NOMINAL, law)]
            ee = [e for e in map(studies.tracking, drawn) if e is not None]
            tv = [v for v in (studies.chattering(r, joints) for r in drawn) if v is not None]
            force = [v for v in map(studies.wall_force, drawn) if v is not None]
            aborted: dict = {}
            for r in drawn:
                if r["aborted"]:
                    aborted[r["aborted"]["kind"]] = aborted.get(r["aborted"]["kind"], 0) + 1
            entry = {
                "runs": len(drawn),
                "completed": len(ee),
                "aborted": dict(sorted(aborted.items())),
                "end_effector_rms_m": dict(mc.quantiles(ee), cvar95=cvar(ee)),
                "nominal": {
                    "end_effector_rms_m": studies.tracking(nominal),
                    "failed": failed(nominal, thr),
                    "aborted": nominal["aborted"]["kind"] if nominal["aborted"] else None,
                },
                "failure": _proportion(sum(failed(r, thr) for r in drawn), len(drawn)),
                "torque_tv_nm_per_s": mc.quantiles(tv),
                "wall_force_rms_n": mc.quantiles(force),
                "drive_overloads": sum(
                    any(e["kind"] == "hd_overload" for e in r["events"]) for r in drawn
                ),
            }
            if law != study.reference:
                entry["paired"] = paired(drawn, [by[(i, study.reference)]
                                                 for i in range(study.samples)])
            laws[law] = entry
        configs[cfg.name] = {"joints": joints, "duration_s": duration,
                             "control_period_s": cfg.simulation.control_period, "laws": laws}
    return {
        "format": SUMMARY_FORMAT,
        "samples": study.samples,
        "spread": study.spread,
        "seed": study.seed,
        "laws": list(study.laws),
        "reference": study.reference,
        "failure": {"definition": FAILURE_DEFINITION, "threshold_m": thr},
        "confidence": CONFIDENCE,
        "cvar_level": CVAR_LEVEL,
        "distribution": mc.DISTRIBUTION,
        "configs": configs,
    }


def paired(mine: list[dict], ref: list[dict]) -> dict:
    """
    Compare two laws plant by plant on the end-effector RMS error.

    A law wins a plant when its error is strictly lower, or it completed the run and the other
    aborted; both aborted, or equal errors: neither wins. Returns the wins of each over the
    plants, with their 95 % Clopper-Pearson intervals.
    """
    wins = losses = 0
    for a, b in zip(mine, ref):
        ea, eb = studies.tracking(a), studies.tracking(b)
        if ea is not None and (eb is None or ea < eb):
            wins += 1
        elif eb is not None and (ea is None or eb < ea):
            losses += 1
    n = len(mine)
    return {"plants": n, "wins": _proportion(wins, n), "reference_wins": _proportion(losses, n)}


def timing(study: CompareSpec, res: studies.StudyResult) -> dict:
    """Wall-clock seconds per simulated second, per arm and law, of the runs of this call."""
    periods = {c.name: c.simulation.control_period for c in study.cfgs}
    steps = {tuple(str(v) for v in (r["config"], r["sample"], r["law"])): r["steps"]
             for r in res.rows}
    out: dict = {}
    for key, wall in res.wall_s.items():
        c, _, law = key
        d = out.setdefault(c, {}).setdefault(law, {"runs": 0, "wall_s": 0.0, "sim_s": 0.0})
        d["runs"] += 1
        d["wall_s"] += wall
        d["sim_s"] += steps[key] * periods[c]
    for by_law in out.values():
        for d in by_law.values():
            d["wall_s_per_sim_s"] = d["wall_s"] / d["sim_s"] if d["sim_s"] > 0 else None
    return {"executor": res.where, "study_wall_s": res.wall_time_s, "runs_here": len(res.wall_s),
            "runs_before": res.done_before, "by_config": out}


# --------------------------------------------------------------------------- outputs
def _mm(x) -> str:
    return "-" if x is None else f"{1e3 * x:.4f}"


def _pct(p: dict) -> str:
    lo, hi = p["ci95"]
    f = "-" if p["fraction"] is None else f"{100 * p['fraction']:.1f} %"
    return f"{p['count']}/{p['of']}: {f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _q(q: dict, fmt: str) -> str:
    if q["median"] is None:
        return "-"
    return f"{format(q['median'], fmt)} [{format(q['p5'], fmt)}, {format(q['p95'], fmt)}]"


def leaderboard_markdown(summary: dict, timing_doc: dict | None = None) -> str:
    """Return the leaderboard as markdown: one row per configuration and law."""
    ref = summary["reference"]
    thr = summary["failure"]["threshold_m"]
    lines = [
        f"# Leaderboard: {', '.join(l.upper() for l in summary['laws'])} on "
        f"{summary['samples']} drawn plants (spread {summary['spread']:g}, seed "
        f"{summary['seed']}) and the nominal one",
        "",
        f"Failure: {summary['failure']['definition']} ({1e3 * thr:g} mm). Intervals: 95 % "
        "Clopper-Pearson. CVaR95: the mean of the worst 5 % of the completed runs. Torque TV: "
        "summed over the joints. Paired: over the same drawn plants, the fraction each law "
        f"has the lower end-effector RMS error, against {ref.upper()}.",
        "",
        "| config | law | EE RMS median [p5, p95] (mm) | CVaR95 (mm) | nominal (mm) "
        "| failures [95 % CI] | torque TV (N m/s) | wall-force RMS (N) | drive overloads "
        f"| wins vs {ref.upper()} [95 % CI] | {ref.upper()} wins [95 % CI] "
        "| wall s per sim s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cname, c in summary["configs"].items():
        for law, d in c["laws"].items():
            ee = d["end_effector_rms_m"]
            eq = "-" if ee["median"] is None else (
                f"{_mm(ee['median'])} [{_mm(ee['p5'])}, {_mm(ee['p95'])}]")
            p = d.get("paired")
            cost = None
            if timing_doc:
                cost = timing_doc["by_config"].get(cname, {}).get(law, {}).get(
                    "wall_s_per_sim_s")
            lines.append(
                f"| {cname} | {law.upper()} | {eq} | {_mm(ee['cvar95'])} | "
                f"{_mm(d['nominal']['end_effector_rms_m'])} | {_pct(d['failure'])} | "
                f"{_q(d['torque_tv_nm_per_s'], '.1f')} | {_q(d['wall_force_rms_n'], '.2f')} | "
                f"{d['drive_overloads']} | "
                + (f"{_pct(p['wins'])} | {_pct(p['reference_wins'])} | " if p else "- | - | ")
                + ("-" if cost is None else f"{cost:.4f}") + " |"
            )
    return "\n".join(lines) + "\n"


def leaderboard_figure(summary: dict, path: Path) -> None:
    """Per configuration: end-effector RMS (median, p5-p95, CVaR95, nominal) and failures."""
    import matplotlib  # here: slow to import, and only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cfgs = list(summary["configs"])
    laws = summary["laws"]
    fig, axes = plt.subplots(2, len(cfgs), figsize=(3.2 + 1.3 * len(laws) * len(cfgs), 6.4),
                             squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, cname in enumerate(cfgs):
        c = summary["configs"][cname]["laws"]
        ax, bx = axes[0, j], axes[1, j]
        for i, law in enumerate(laws):
            d, col = c[law], colors[i % len(colors)]
            ee = d["end_effector_rms_m"]
            if ee["median"] is not None:
                ax.errorbar([i], [1e3 * ee["median"]],
                            yerr=[[1e3 * (ee["median"] - ee["p5"])],
                                  [1e3 * (ee["p95"] - ee["median"])]],
                            fmt="o", color=col, capsize=4, label="median [p5, p95]" if not i
                            else None)
                ax.plot([i], [1e3 * ee["cvar95"]], "x", color=col, ms=8,
                        label="CVaR95" if not i else None)
            nom = d["nominal"]["end_effector_rms_m"]
            if nom is not None:
                ax.plot([i], [1e3 * nom], "D", mfc="none", color=col,
                        label="nominal plant" if not i else None)
            f = d["failure"]
            lo, hi = f["ci95"]
            bx.bar([i], [100 * f["fraction"]], color=col, alpha=0.6)
            bx.errorbar([i], [100 * f["fraction"]],
                        yerr=[[100 * (f["fraction"] - lo)], [100 * (hi - f["fraction"])]],
                        fmt="none", color="k", capsize=4)
        thr = summary["failure"]["threshold_m"]
        ax.axhline(1e3 * thr, color="0.5", ls=":", lw=1, label="failure threshold")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        for x in (ax, bx):
            x.set_xlim(-0.6, len(laws) - 0.4)
        ax.set_xticks(range(len(laws)), [law.upper() for law in laws])
        ax.set_title(f"configuration {cname}: end-effector RMS error (mm)", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize=7)
        bx.set_xticks(range(len(laws)), [law.upper() for law in laws])
        top = max(100 * c[law]["failure"]["ci95"][1] for law in laws)
        bx.set_ylim(0, min(100.0, max(5.0, 1.25 * top)))
        bx.set_title("failures (%), 95 % Clopper-Pearson interval", fontsize=9)
        bx.grid(True, axis="y", alpha=0.3)
    fig.suptitle(f"{summary['samples']} plants drawn \u00b1{100 * summary['spread']:g} % around "
                 "the catalogue, nominal controllers", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(out: Path, result: dict) -> list[Path]:
    """Write runs.csv, summary.json, leaderboard.md, timing.json, fig_leaderboard.png."""
    return studies.write_outputs(
        out, result["spec"], result["result"].records, result["summary"],
        ("fig_leaderboard.png", lambda p: leaderboard_figure(result["summary"], p)),
        texts={
            "leaderboard.md": leaderboard_markdown(result["summary"], result["timing"]),
            "timing.json": json.dumps(result["timing"], indent=2) + "\n",
        },
    )


def format_summary(result: dict) -> str:
    """Return the leaderboard's table and how long the study took."""
    res = result["result"]
    return (
        leaderboard_markdown(result["summary"], result["timing"])
        + f"{len(res.wall_s)} runs here ({res.done_before} before), {res.sim_s:.1f} simulated s "
        f"in {res.wall_time_s:.1f} wall s on {res.where}"
    )
