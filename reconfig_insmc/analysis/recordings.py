"""
Time series, figures and metrics of a distributed run from its MCAP recording.

:func:`arrays_from_mcap` rebuilds the ``arrays`` dict of
:class:`reconfig_insmc.core.simulation.Recorder` (keys t, q, dq, theta_m, dtheta_m, q_ref, dq_ref,
ddq_ref, u, tau_fc, lambda, phi, dphi, ee, ee_ref; one row per control step, sorted by stamp)
from the topics of docs/interfaces.md, using the run description that the recorder stores as
the MCAP metadata record ``reconfig_insmc.run``.
:func:`plot_mcap` draws the figures of one recording and writes its ``metrics.json``.

Why one file of this length: reading a recording back into the in-process arrays needs the
whole topic layout of docs/interfaces.md in one place, and the figures and metrics read only
those arrays.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from reconfig_insmc.bag import json_of, PathLike, read_messages, read_run_meta, resolve_input
from reconfig_insmc.core import linalg
from reconfig_insmc.core.config import ramped_sine
from reconfig_insmc.core.interfaces import (
    CONSTRAINT_FORCE,
    EE_ACTUAL,
    EE_DESIRED,
    interface_version,
    JOINT_STATES,
    module_topics,
    RUN_META_RECORD,
    RUN_STATUS,
    stamp_to_ns,
)
from reconfig_insmc.core.metrics import compute_metrics

__all__ = [
    "arrays_from_mcap",
    "episode_arrays_from_mcap",
    "episodes",
    "metrics_from_recording",
    "plot_mcap",
    "run_status",
]

#: keys the run description must have
REQUIRED_META = (
    "config",
    "controller",
    "joint_names",
    "gear_ratios",
    "task_direction",
    "constraint_normal",
    "constraint",
    "control_period_s",
    "duration_s",
    "mode",
)
CONSTRAINT_KEYS = ("offset", "amplitude", "omega", "phase", "ramp")


def _check_meta(file: Path, meta: Dict[str, Any]) -> None:
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"{file}: run description {RUN_META_RECORD!r} lacks {', '.join(missing)}")
    c = meta["constraint"]
    if not isinstance(c, dict) or any(k not in c for k in CONSTRAINT_KEYS):
        raise ValueError(
            f"{file}: run description: 'constraint' must have keys {', '.join(CONSTRAINT_KEYS)}"
        )
    n = len(meta["joint_names"])
    if n == 0 or len(meta["gear_ratios"]) != n:
        raise ValueError(
            f"{file}: run description: joint_names and gear_ratios must be non-empty and "
            "of equal length"
        )
    if not float(meta["control_period_s"]) > 0:
        raise ValueError(f"{file}: run description: control_period_s must be > 0")


class _Series:
    """Stamps and value rows of one topic, in file order."""

    __slots__ = ("topic", "stamps", "rows")

    def __init__(self, topic: str):
        self.topic = topic
        self.stamps: List[int] = []
        self.rows: List[Any] = []


def _stamp_ns(msg: Any) -> int:
    return stamp_to_ns(msg.header.stamp)


def episodes(path: PathLike) -> List[Dict[str, Any]]:
    """
    Return the episodes of a recorded run (the ``episodes`` value of its last ``/run_status``).

    One per arrangement of the arm, ``[{episode, config, modules, start_step, steps, ...}]``;
    [] for a recording made before episodes were recorded.
    """
    status = run_status(path)
    try:
        eps = json.loads(status.get("episodes", "[]"))
    except ValueError:
        raise ValueError(
            f"{resolve_input(path)}: {RUN_STATUS}: 'episodes' is not valid JSON"
        ) from None
    return eps if isinstance(eps, list) else []


def arrays_from_mcap(
    path: PathLike, *, strict: bool = True, episode: Optional[int] = None
) -> Tuple[Dict[str, np.ndarray], Dict[str, Any], List[Dict[str, Any]]]:
    """
    ``(arrays, meta, events)`` of a recording (a ``.mcap`` file or a bag directory).

    The steps are the stamps of the first module's ``state``; they must be ``control_period_s``
    apart, and every other topic used must carry exactly one message per step (matched by
    ``header.stamp``). Otherwise a ``ValueError`` names the file, the topic and the step; with
    ``strict=False`` a topic's missing steps become NaN instead (duplicates and stamps that are
    not steps still raise). ``dphi`` is NaN (not published). ``events`` is the JSON list in the
    ``events`` value of the last ``/run_status`` message ([] if there is none).

    A run that was re-assembled has several episodes (:func:`episodes`): ``episode=i`` gives the
    steps of episode i only, with its modules, and ``meta`` describes that episode's arm; the
    default, for such a run, is an error that says so. :func:`episode_arrays_from_mcap` gives
    every episode from one read of the file.
    """
    file = resolve_input(path)
    meta = read_run_meta(file)
    _check_meta(file, meta)
    eps = episodes(file)
    if episode is None and len(eps) > 1:
        raise ValueError(
            f"{file}: the run was re-assembled ({len(eps)} episodes: "
            f"{', '.join(e['config'] for e in eps)}); choose one with episode=0..{len(eps) - 1}"
        )
    if episode is not None and eps and not 0 <= episode < len(eps):
        raise ValueError(f"{file}: no episode {episode} (the run has {len(eps)})")
    if episode is not None and not eps and episode != 0:
        raise ValueError(f"{file}: no episode {episode} (the run has 1)")
    view = _episode_view(meta, eps[episode] if episode is not None and eps else None)
    series, last_status = _read_series(file, view["joints"], _chunked(meta))
    return _assemble(file, series, view, strict), view["meta"], _events(file, last_status)


def episode_arrays_from_mcap(
    path: PathLike, *, strict: bool = True
) -> List[Tuple[Dict[str, np.ndarray], Dict[str, Any], List[Dict[str, Any]]]]:
    """
    Return ``[(arrays, meta, events)]``, one per episode, from a single read of the file.

    One for a run that was never re-assembled; each as :func:`arrays_from_mcap` gives it.
    """
    file = resolve_input(path)
    meta = read_run_meta(file)
    _check_meta(file, meta)
    eps = episodes(file)
    views = [_episode_view(meta, ep) for ep in eps] if eps else [_episode_view(meta, None)]
    joints = list(dict.fromkeys(j for v in views for j in v["joints"]))
    series, last_status = _read_series(file, joints, _chunked(meta))
    events = _events(file, last_status)
    return [(_assemble(file, series, v, strict), v["meta"], events) for v in views]


def _episode_view(meta: Dict[str, Any], ep: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """
    Return what :func:`_assemble` needs of one episode.

    Its run description, modules, stamp window [first, last) (None: the whole file) and start
    time (s).
    """
    period_ns = int(round(float(meta["control_period_s"]) * 1e9))
    view = {"meta": meta, "period_ns": period_ns, "window": None, "t0": 0.0}
    if ep is not None:
        c = ep["constraint"]
        view["meta"] = dict(
            meta,
            config=ep["config"],
            joint_names=list(ep["modules"]),
            gear_ratios=list(ep["gear_ratios"]),
            constraint_normal=list(c["normal"]),
            constraint={k: c[k] for k in CONSTRAINT_KEYS},
            episode=ep["episode"],
            duration_s=ep["steps"] * period_ns / 1e9,
            start_s=ep["start_step"] * period_ns / 1e9,
        )
        view["window"] = (
            ep["start_step"] * period_ns,
            (ep["start_step"] + ep["steps"]) * period_ns,
        )
        view["t0"] = ep["start_step"] * period_ns / 1e9
    view["joints"] = [str(j) for j in view["meta"]["joint_names"]]
    return view


def _state_row(msg):
    p, v = msg.position, msg.velocity
    return (p[0], v[0], p[1], v[1])


def _reference_row(msg):
    pt = msg.points[0]
    return (pt.positions[0], pt.velocities[0], pt.accelerations[0])


def _chunked(meta: Dict[str, Any]) -> bool:
    """Tell whether the run's references went ahead in chunks (interface version 2 on)."""
    return interface_version(meta) >= 2


def _reference_samples(msg) -> Tuple[List[int], List[Any]]:
    """Return the sample times (ns) and rows of a reference chunk (docs/interfaces.md)."""
    start = _stamp_ns(msg)
    stamps, rows = [], []
    for pt in msg.points:
        d = pt.time_from_start
        stamps.append(start + int(d.sec) * 1_000_000_000 + int(d.nanosec))
        rows.append((pt.positions[0], pt.velocities[0], pt.accelerations[0]))
    return stamps, rows


def _joint_states_row(msg):
    # which joints are wanted depends on the episode: kept whole, picked in _assemble
    return (tuple(msg.name), tuple(msg.effort))


def _force_row(msg):
    f = msg.wrench.force
    return (f.x, f.y, f.z)


def _point_row(msg):
    p = msg.point
    return (p.x, p.y, p.z)


def _add_chunk(s: "_Series", msg, starts: Dict[str, int]) -> None:
    """
    Add a reference chunk's samples to its series, as a module takes them.

    A chunk of a later episode drops the samples sent ahead in the earlier one from its start
    on; a chunk of an earlier episode than the latest is stale and adds nothing.
    """
    start = _stamp_ns(msg)
    latest = starts.get(s.topic, -1)
    if start < latest:
        return
    if start > latest:
        keep = [i for i, t in enumerate(s.stamps) if t < start]
        s.stamps[:] = [s.stamps[i] for i in keep]
        s.rows[:] = [s.rows[i] for i in keep]
        starts[s.topic] = start
    stamps, rows = _reference_samples(msg)
    s.stamps += stamps
    s.rows += rows


def _read_series(
    file: Path, joints: List[str], chunked: bool = False
) -> Tuple[Dict[str, _Series], Any]:
    """
    Read the series of the arrays and the last ``/run_status`` message in one pass.

    The stamps and value rows of the topics the arrays are made of (the modules ``joints`` and
    the plant's outputs).
    """
    extract = {}
    for j in joints:
        extract[module_topics(j)["state"]] = _state_row
        extract[module_topics(j)["reference"]] = _reference_row
    extract[JOINT_STATES] = _joint_states_row
    extract[CONSTRAINT_FORCE] = _force_row
    extract[EE_ACTUAL] = _point_row
    extract[EE_DESIRED] = _point_row
    series = {topic: _Series(topic) for topic in extract}
    starts: Dict[str, int] = {}  # reference topic -> episode start of its latest chunk
    last_status = None
    # decoded the one way recordings are (reconfig_insmc.bag.read_messages), in file order
    for topic, _type, _log_time, msg in read_messages(
        file, list(extract) + [RUN_STATUS], log_time_order=False
    ):
        if topic == RUN_STATUS:
            last_status = msg
            continue
        s = series[topic]
        try:
            if chunked and extract[topic] is _reference_row:
                _add_chunk(s, msg, starts)
                continue
            row = extract[topic](msg)
        except (IndexError, AttributeError) as exc:
            raise ValueError(
                f"{file}: topic {topic}: message stamped "
                f"{_stamp_ns(msg)} ns lacks a field of docs/interfaces.md "
                f"({exc})"
            ) from None
        s.stamps.append(_stamp_ns(msg))
        s.rows.append(row)
    return series, last_status


def _assemble(
    file: Path, series: Dict[str, _Series], view: Dict[str, Any], strict: bool
) -> Dict[str, np.ndarray]:
    """Return the arrays of one episode (``view``) from the series of the whole file."""
    meta, joints, period_ns, window = (
        view["meta"],
        view["joints"],
        view["period_ns"],
        view["window"],
    )
    n = len(joints)

    def inside(s: _Series) -> Tuple[List[int], List[Any]]:
        if window is None:
            return s.stamps, s.rows
        keep = [i for i, t in enumerate(s.stamps) if window[0] <= t < window[1]]
        return [s.stamps[i] for i in keep], [s.rows[i] for i in keep]

    # ---------------------------------------------------------------- steps
    base = series[module_topics(joints[0])["state"]]
    base_stamps, _ = inside(base)
    if not base_stamps:
        raise ValueError(f"{file}: topic /{joints[0]}/state has no messages: no steps recorded")
    steps = np.array(sorted(base_stamps), dtype=np.int64)
    dup = np.flatnonzero(np.diff(steps) == 0)
    if dup.size:
        raise ValueError(
            f"{file}: topic {base.topic}: step {_step_name(int(steps[dup[0]]), period_ns)} "
            "recorded twice"
        )
    gaps = np.flatnonzero(np.diff(steps) != period_ns)
    if gaps.size:
        g = gaps[0]
        raise ValueError(
            f"{file}: topic {base.topic}: steps missing between "
            f"{_step_name(int(steps[g]), period_ns)} and "
            f"{_step_name(int(steps[g + 1]), period_ns)} "
            f"(stamps must be {period_ns} ns apart)"
        )
    S = len(steps)

    def aligned(topic: str, width: int, pick=None) -> np.ndarray:
        stamps_l, rows_l = inside(series[topic])
        out = np.full((S, width), np.nan)
        if not stamps_l and not strict:
            return out
        if pick is not None:
            rows_l = [pick(t, r) for t, r in zip(stamps_l, rows_l)]
        stamps = np.asarray(stamps_l, dtype=np.int64)
        rows = np.asarray(rows_l, dtype=float).reshape(len(rows_l), width)
        order = np.argsort(stamps, kind="stable")
        stamps, rows = stamps[order], rows[order]
        d = np.flatnonzero(np.diff(stamps) == 0)
        if d.size:
            raise ValueError(
                f"{file}: topic {topic}: step {_step_name(int(stamps[d[0]]), period_ns)} "
                "recorded twice"
            )
        pos = np.searchsorted(steps, stamps)
        ok = (pos < S) & (steps[np.minimum(pos, S - 1)] == stamps)
        if not ok.all():
            bad = int(stamps[np.flatnonzero(~ok)[0]])
            raise ValueError(
                f"{file}: topic {topic}: stamp {_step_name(bad, period_ns)} is not a step of "
                f"{base.topic}"
            )
        if len(stamps) != S and strict:
            present = np.zeros(S, dtype=bool)
            present[pos] = True
            first = int(steps[np.flatnonzero(~present)[0]])
            raise ValueError(
                f"{file}: topic {topic}: {S - len(stamps)} of {S} steps missing, first "
                f"{_step_name(first, period_ns)}"
            )
        out[pos] = rows
        return out

    link_index: Dict[tuple, List[int]] = {}
    wanted = joints + [j + "_motor" for j in joints]

    def joint_efforts(stamp: int, row):
        names, effort = row
        idx = link_index.get(names)
        if idx is None:
            try:
                idx = [names.index(j) for j in wanted]
            except ValueError:
                raise ValueError(
                    f"{file}: {JOINT_STATES}: joint names {list(names)} lack one of {wanted}"
                ) from None
            link_index[names] = idx
        try:
            return tuple(effort[i] for i in idx)
        except IndexError as exc:
            raise ValueError(
                f"{file}: topic {JOINT_STATES}: message stamped {stamp} ns lacks a field of "
                f"docs/interfaces.md ({exc})"
            ) from None

    arrays: Dict[str, np.ndarray] = {"t": steps / 1e9}
    cols = {
        key: np.full((S, n), np.nan)
        for key in ("q", "dq", "theta_m", "dtheta_m", "q_ref", "dq_ref", "ddq_ref", "u")
    }
    for i, j in enumerate(joints):
        st = aligned(module_topics(j)["state"], 4)
        cols["q"][:, i], cols["dq"][:, i], cols["theta_m"][:, i], cols["dtheta_m"][:, i] = st.T
        ref = aligned(module_topics(j)["reference"], 3)
        cols["q_ref"][:, i], cols["dq_ref"][:, i], cols["ddq_ref"][:, i] = ref.T
    # /joint_states carries the drive torques (links) and the torques the plant applied (motors):
    # in lockstep those are the commands of step k; in realtime the latest command held at step k
    efforts = aligned(JOINT_STATES, 2 * n, joint_efforts)
    cols["u"][:] = efforts[:, n:]
    arrays.update(cols)
    arrays["tau_fc"] = efforts[:, :n]
    normal = np.asarray(meta["constraint_normal"], dtype=float)
    arrays["lambda"] = linalg.rows_dot(aligned(CONSTRAINT_FORCE, 3), normal)
    arrays["ee"] = aligned(EE_ACTUAL, 3)
    arrays["ee_ref"] = aligned(EE_DESIRED, 3)
    wall = _wall(meta["constraint"], arrays["t"] - view["t0"])
    arrays["phi"] = linalg.rows_dot(arrays["ee"], normal) - wall
    arrays["dphi"] = np.full(S, np.nan)
    order = (
        "t",
        "q",
        "dq",
        "theta_m",
        "dtheta_m",
        "q_ref",
        "dq_ref",
        "ddq_ref",
        "u",
        "tau_fc",
        "lambda",
        "phi",
        "dphi",
        "ee",
        "ee_ref",
    )
    return {k: arrays[k] for k in order}


def _wall(c: Dict[str, Any], t: np.ndarray) -> np.ndarray:
    args = [float(c[k]) for k in CONSTRAINT_KEYS]
    return np.array([ramped_sine(float(tk), *args)[0] for tk in t])


def _step_name(stamp_ns: int, period_ns: int) -> str:
    k, r = divmod(stamp_ns, period_ns)
    return (
        f"k={k} (t={stamp_ns} ns)" if r == 0 else f"t={stamp_ns} ns (not a multiple of the period)"
    )


def _events(file: Path, status: Any) -> List[Dict[str, Any]]:
    if status is None:
        return []
    for kv in status.values:
        if kv.key == "events":
            return json_of(file, kv.value, f"{RUN_STATUS}: 'events'", list)
    return []


def metrics_from_recording(
    arrays: Dict[str, np.ndarray], meta: Dict[str, Any], events: List[Dict[str, Any]]
) -> Dict[str, Any]:
    """Return the metrics.json document of a recorded run (as ``experiments.metrics_for``)."""
    return compute_metrics(
        arrays,
        config=str(meta["config"]),
        controller=str(meta["controller"]),
        joint_names=list(meta["joint_names"]),
        gear_ratios=list(meta["gear_ratios"]),
        control_period=float(meta["control_period_s"]),
        duration=float(meta["duration_s"]),
        events=events,
        task_direction=meta.get("task_direction"),
    )


def plot_mcap(path: PathLike, out_dir: PathLike) -> Dict[str, Any]:
    """
    Write ``fig_error_torque.png``, ``fig_constraint.png`` and ``metrics.json`` of a recording.

    Returns the metrics. Raises ``ValueError`` (see :func:`arrays_from_mcap`).
    """
    # matplotlib takes ~0.6 s to import; only the figures need it
    from reconfig_insmc.analysis.plotting import constraint_figure, error_torque_figure

    arrays, meta, events = arrays_from_mcap(path)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", str(meta["controller"])):
        raise ValueError(
            f"{resolve_input(path)}: run description: controller {meta['controller']!r} is "
            "not the name of a law"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = {"arrays": arrays, "meta": meta}
    cfg, ctrl = str(meta["config"]), str(meta["controller"])
    error_torque_figure({cfg: run}, ctrl, out / "fig_error_torque.png")
    constraint_figure({cfg: {ctrl: run}}, out / "fig_constraint.png")
    metrics = metrics_from_recording(arrays, meta, events)
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=2) + "\n")
    tmp.replace(out / "metrics.json")
    return metrics


def run_status(path: PathLike) -> Dict[str, str]:
    """Return the key/values of the last ``/run_status`` message of a recording ({} if none)."""
    last = None
    for _topic, _type, _t, msg in read_messages(path, topics=[RUN_STATUS]):
        last = msg
    if last is None:
        return {}
    return {"state": last.message, **{kv.key: kv.value for kv in last.values}}
