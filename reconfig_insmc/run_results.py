"""
What a finished run leaves: metrics, time series and figures from its recording.

:func:`metrics_from_recording` reads ``DIR/run.mcap`` and writes ``DIR/metrics.json`` (one
entry per episode for a re-assembled run, :func:`episode_metrics`); :func:`salvage` leaves a
readable recording behind after a failed run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mcap.reader import make_reader

from reconfig_insmc.analysis.experiments import metrics_for, run_meta, write_run
from reconfig_insmc.analysis.recordings import (
    arrays_from_mcap,
    episode_arrays_from_mcap,
    episodes,
    run_status,
)
from reconfig_insmc.bag import McapIOError, READ_ERRORS, recover_mcap
from reconfig_insmc.core import interfaces
from reconfig_insmc.core.config import ArmConfig, load_arm_config
from reconfig_insmc.core.simulation import save_timeseries


def salvage(path: Path) -> None:
    """Leave a readable recording behind after a failed run."""
    if not path.exists():
        return
    try:
        with open(path, "rb") as f:
            try:
                make_reader(f).get_summary()
                return
            except READ_ERRORS:  # unfinished file: recover below
                pass
        recover_mcap(path)
    except (McapIOError, *READ_ERRORS) as exc:
        print(f"warning: could not recover {path}: {exc}", file=sys.stderr)


def metrics_from_recording(
    cfg: ArmConfig, controller: str, duration: float, out: Path, wall: float, domain_id: int
) -> dict:
    """
    Write ``metrics.json`` (and the time series) of the run in ``out`` from its recording.

    ``wall``: the run's wall time (s). Raises ValueError for an incomplete recording.
    """
    status = run_status(out / "run.mcap")
    ros = {
        k: _num(v)
        for k, v in status.items()
        if not k.startswith(interfaces.COUNT_PREFIX)
        and k not in ("events", "controllers", "aborted", "episodes", "lost", "pauses")
    }
    if status.get("pauses"):  # each re-assembly's pause and its parts (wall s)
        ros["pauses"] = json.loads(status["pauses"])
    extra = {
        "backend": "ros",
        "status": status.get("state"),  # finished, degraded or failed
        # each loss of a module: {"module", "t_lost", "t_rejoined" (None: never)} (s)
        "lost": json.loads(status.get("lost") or "[]"),
        "mode": status.get("mode"),
        "domain_id": domain_id,
        "run_wall_time_s": wall,
        "ros": ros,
    }
    if status.get("aborted"):
        extra["aborted"] = True
    eps = episodes(out / "run.mcap")
    if len(eps) <= 1:
        arrays, meta, events = arrays_from_mcap(out / "run.mcap", episode=0 if eps else None)
        return write_run(out, cfg, controller, arrays, events, duration, "ros", extra)
    return episode_metrics(out, controller, duration, eps, extra)


def episode_metrics(out: Path, controller: str, duration: float, eps: list, extra: dict) -> dict:
    """
    Write metrics.json of a re-assembled run.

    One entry per episode, time series
    ``timeseries_episode<i>.npz`` and the figure ``fig_reconfiguration.png``.
    """
    from reconfig_insmc.analysis.plotting import reconfiguration_figure  # slow: matplotlib

    per, runs, events = [], [], []
    for i, (ep, (arrays, meta, events)) in enumerate(
        zip(eps, episode_arrays_from_mcap(out / "run.mcap"))
    ):
        cfg_i = load_arm_config(ep["config_path"])
        t0 = meta["start_s"]
        t1 = t0 + meta["duration_s"]
        inside = [e for e in events if t0 - 1e-9 <= e["t"] < t1 - 1e-9]
        m = metrics_for(cfg_i, controller, arrays, inside, meta["duration_s"])
        m.update(episode=i, start_s=t0, modules=list(ep["modules"]))
        per.append(m)
        save_timeseries(
            out / f"timeseries_episode{i}.npz",
            arrays,
            dict(run_meta(cfg_i, controller, meta["duration_s"], "ros"), episode=i, start_s=t0),
        )
        runs.append({"arrays": arrays, "meta": meta})
    reconfiguration_figure(runs, controller, out / "fig_reconfiguration.png")
    metrics = {
        "config": " -> ".join(ep["config"] for ep in eps),
        "controller": controller,
        "duration_s": duration,
        "episodes": per,
        "events": events,
        **extra,
    }
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    tmp.replace(out / "metrics.json")
    return metrics


def _num(v: str):
    try:
        f = float(v)
        return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f
    except (TypeError, ValueError):
        return v
