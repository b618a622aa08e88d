"""
The Foxglove layout shipped with the package, read offline: its topics, its paths, a figure.

``foxglove/reconfig_insmc.json`` (installed to ``share/reconfig_insmc/foxglove/``) has a 3D panel
with ``/arm_markers``, plots of each module's link error and motor torque, of the constraint
force and of the end-effector error, and the diagnostics panels. The two errors are not fields
of any recorded message; the layout's user scripts compute them (``/studio_script/...``), as
docs/interfaces.md defines them: link error q - y_r (``/<m>/state.position[0]`` minus the
reference sample of the same step, from the ``/<m>/reference`` chunks), end-effector error
p - p_d.

This module finds the topics and message paths a layout names (:func:`layout_references`),
evaluates a message path on a decoded message (:func:`evaluate`) and draws the layout's panels
from a recording with matplotlib (:func:`draw_layout_figure`), for readers without Foxglove.
"""

from __future__ import annotations

import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

LAYOUT_NAME = "reconfig_insmc.json"
SCRIPT_PREFIX = "/studio_script/"
DIAGNOSTIC_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def layout_path() -> Path:
    """Return the shipped layout: the source tree's ``foxglove/``, or the installed share/."""
    here = Path(__file__).resolve().parents[2] / "foxglove" / LAYOUT_NAME
    if here.is_file():
        return here
    try:
        # optional: a pip install without ROS has no ament index (the except below)
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("reconfig_insmc")) / "foxglove" / LAYOUT_NAME
    except Exception:  # noqa: BLE001 - no ament index: the prefix's share/
        return Path(sys.prefix) / "share" / "reconfig_insmc" / "foxglove" / LAYOUT_NAME


def load_layout(path: str | Path | None = None) -> dict:
    """Return the layout document (JSON)."""
    return json.loads(Path(path or layout_path()).read_text())


@dataclass(frozen=True)
class Script:
    """A user script of the layout: its input topics, output topic and output fields."""

    name: str
    inputs: tuple[str, ...]
    output: str
    fields: tuple[str, ...]


@dataclass(frozen=True)
class Series:
    """One plotted message path."""

    panel: str
    title: str
    path: str
    label: str


def _scripts(layout: dict) -> list[Script]:
    out = []
    for node in layout.get("userNodes", {}).values():
        src = node["sourceCode"]
        inputs = re.search(r"export const inputs = \[([^\]]*)\]", src)
        output = re.search(r'export const output = "([^"]+)"', src)
        fields = re.search(r"type Output = \{([^}]*)\}", src)
        if not (inputs and output and fields):
            raise ValueError(f"user script {node.get('name')!r}: no inputs, output or Output type")
        out.append(
            Script(
                name=node["name"],
                inputs=tuple(re.findall(r'"([^"]+)"', inputs.group(1))),
                output=output.group(1),
                fields=tuple(re.findall(r"(\w+)\s*:", fields.group(1))),
            )
        )
    return out


def layout_references(layout: dict) -> tuple[set[str], list[Series], list[Script]]:
    """
    Return what the layout reads: (topics, plotted series, user scripts).

    The topics are those of the 3D panel, the diagnostics panels, the plots (except script
    outputs) and the scripts' inputs.
    """
    topics: set[str] = set()
    series: list[Series] = []
    scripts = _scripts(layout)
    outputs = {s.output for s in scripts}
    for pid, cfg in layout["configById"].items():
        kind = pid.split("!", 1)[0]
        if kind == "3D":
            topics.update(t for t, v in cfg.get("topics", {}).items() if v.get("visible", True))
        elif kind in ("DiagnosticSummary", "DiagnosticStatusPanel"):
            topics.add(cfg["topicToRender"])
        elif kind == "Plot":
            for p in cfg["paths"]:
                series.append(
                    Series(pid, cfg.get("foxglovePanelTitle", pid), p["value"], p.get("label", ""))
                )
                topic, _ = split_path(p["value"])
                if topic not in outputs:
                    topics.add(topic)
    for s in scripts:
        topics.update(s.inputs)
    return topics, series, scripts


_TOKEN = re.compile(r"\.(\w+)|\[(\d+)\]")


def split_path(path: str) -> tuple[str, list]:
    """
    Split a Foxglove message path ``/topic.field[0].sub`` into the topic and its steps.

    The steps are field names (str) and indices (int). Only the forms this layout uses are
    accepted (no slices, filters or math modifiers); anything else raises ValueError.
    """
    dot = path.find(".")
    if dot < 0:
        return path, []
    topic, rest = path[:dot], path[dot:]
    steps: list = []
    pos = 0
    while pos < len(rest):
        m = _TOKEN.match(rest, pos)
        if not m:
            raise ValueError(f"message path {path!r}: cannot read {rest[pos:]!r}")
        steps.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
        pos = m.end()
    return topic, steps


def evaluate(msg: Any, steps: list) -> Any:
    """Return the value at ``steps`` of a decoded message (attributes, or keys of a dict)."""
    value = msg
    for step in steps:
        if isinstance(step, int):
            value = value[step]
        elif isinstance(value, dict):
            value = value[step]
        else:
            value = getattr(value, step)
    return value


# --------------------------------------------------------------------------- script outputs
def _ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def script_values(output: str, messages: dict[str, list]) -> dict[str, list]:
    """
    Return the series a script of the layout computes, from ``{topic: [(log_time_ns, msg)]}``.

    The Python twin of the layout's TypeScript: ``/studio_script/<m>/link_error`` pairs each
    state (``header.stamp`` t_k) with the reference sample for t_k (point j of a chunk is for
    ``header.stamp + points[j].time_from_start``); ``/studio_script/end_effector/error`` pairs
    actual and desired points by ``header.stamp``. Keys: ``t`` (s) and the output fields.
    """
    if output == SCRIPT_PREFIX + "end_effector/error":
        a = {_ns(m.header.stamp): m.point for _, m in messages["/end_effector/actual"]}
        d = {_ns(m.header.stamp): m.point for _, m in messages["/end_effector/desired"]}
        out: dict[str, list] = {"t": [], "x_m": [], "y_m": [], "z_m": [], "norm_m": []}
        for t in sorted(a.keys() & d.keys()):
            e = (a[t].x - d[t].x, a[t].y - d[t].y, a[t].z - d[t].z)
            for key, v in zip(("x_m", "y_m", "z_m"), e):
                out[key].append(v)
            out["norm_m"].append(math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2))
            out["t"].append(t * 1e-9)
        return out
    m = re.fullmatch(re.escape(SCRIPT_PREFIX) + r"(\w+)/link_error", output)
    if not m:
        raise ValueError(f"no script computes {output}")
    module = m.group(1)
    q = {_ns(msg.header.stamp): msg.position[0] for _, msg in messages[f"/{module}/state"]}
    yr = {}
    for _, msg in messages[f"/{module}/reference"]:
        start = _ns(msg.header.stamp)
        for point in msg.points:
            if point.positions:
                yr[start + _ns(point.time_from_start)] = point.positions[0]
    out = {"t": [], "error_rad": [], "angle_rad": [], "reference_rad": []}
    for t in sorted(q.keys() & yr.keys()):
        out["t"].append(t * 1e-9)
        out["error_rad"].append(q[t] - yr[t])
        out["angle_rad"].append(q[t])
        out["reference_rad"].append(yr[t])
    return out


def read_topics(mcap: str | Path, topics) -> dict[str, list]:
    """Return ``{topic: [(log_time_ns, decoded message)]}`` of a recording, for these topics."""
    out: dict[str, list] = {t: [] for t in topics}
    with open(mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(topics=list(topics)):
            out[channel.topic].append((message.log_time, msg))
    return out


# --------------------------------------------------------------------------- the figure
def draw_layout_figure(
    mcap: str | Path, out: str | Path, layout: dict | None = None, title: str = ""
) -> Path:
    """
    Draw the layout's panels from a recording into ``out`` (PNG), as Foxglove would show them.

    The 3D panel becomes the arm's markers at three instants, seen along the first joint's
    axis (the y axis for configurations A and B); each plot panel is drawn from its series;
    the diagnostics panel lists every status name with its last level and message.
    """
    import matplotlib  # ~0.6 s to import; only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = layout or load_layout()
    topics, series, scripts = layout_references(layout)
    script_inputs = {s.output: s.inputs for s in scripts}
    msgs = read_topics(mcap, sorted(topics))
    fig = plt.figure(figsize=(15, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 4)
    ax3d = fig.add_subplot(grid[0, 0:2])
    _draw_markers(ax3d, msgs.get("/arm_markers", []))
    panels: dict[str, list[Series]] = {}
    for s in series:
        panels.setdefault(s.panel, []).append(s)
    slots = [grid[0, 2], grid[0, 3], grid[1, 2], grid[1, 3]]
    for slot, (pid, items) in zip(slots, panels.items()):
        ax = fig.add_subplot(slot)
        for s in items:
            topic, steps = split_path(s.path)
            if topic in script_inputs:
                vals = script_values(topic, {t: msgs[t] for t in script_inputs[topic]})
                t, y = vals["t"], vals[steps[0]]
            else:
                t = [ts * 1e-9 for ts, _ in msgs[topic]]
                y = [float(evaluate(m, steps)) for _, m in msgs[topic]]
            if t:
                ax.plot(t, y, label=s.label, lw=1.0)
        ax.set_title(items[0].title, fontsize=10)
        ax.set_xlabel("sim time (s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    axd = fig.add_subplot(grid[1, 0:2])
    _draw_diagnostics(axd, msgs.get("/diagnostics", []))
    fig.suptitle(title or f"Foxglove layout {LAYOUT_NAME} on {Path(mcap).name}", fontsize=11)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def _draw_markers(ax, markers: list) -> None:
    ax.set_title("3D: /arm_markers (x-z plane)", fontsize=10)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    if not markers:
        return
    picks = sorted({0, len(markers) // 2, len(markers) - 1})
    for n, i in enumerate(picks):
        t, arr = markers[i]
        alpha = 0.35 + 0.65 * (n + 1) / len(picks)
        for m in arr.markers:
            color = (m.color.r, m.color.g, m.color.b)
            if m.type == 4:  # LINE_STRIP: the links
                ax.plot(
                    [p.x for p in m.points], [p.z for p in m.points], "-", color=color,
                    lw=4, alpha=alpha, label=f"t = {t * 1e-9:.2f} s",
                )
            elif m.type == 7:  # SPHERE_LIST: the joints
                ax.plot([p.x for p in m.points], [p.z for p in m.points], "o", color=color,
                        ms=8, alpha=alpha)
            elif m.type == 2:  # SPHERE: end effector, target
                ax.plot(m.pose.position.x, m.pose.position.z, "o", color=color, ms=6,
                        alpha=alpha)
            elif m.type == 1 and i == picks[-1]:  # CUBE: the constraint plane, seen edge-on
                x = m.pose.position.x
                ax.axvline(x, color=color, lw=2, alpha=0.6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.legend(fontsize=8, loc="best")


def _draw_diagnostics(ax, arrays: list) -> None:
    ax.set_title("Diagnostics: /diagnostics (last status of each name)", fontsize=10)
    ax.axis("off")
    last: dict[str, tuple] = {}
    for t, arr in arrays:
        for s in arr.status:
            level = s.level if isinstance(s.level, int) else int.from_bytes(s.level, "little")
            last[s.name] = (t * 1e-9, level, s.hardware_id, s.message)
    rows = [
        [name, DIAGNOSTIC_LEVELS.get(lv, str(lv)), hw, msg[:60], f"{t:.2f}"]
        for name, (t, lv, hw, msg) in sorted(last.items())
    ][:14]
    if not rows:
        ax.text(0.5, 0.5, "no diagnostics", ha="center")
        return
    table = ax.table(
        cellText=rows,
        colLabels=["name", "level", "hardware_id", "message", "t (s)"],
        loc="upper center",
        cellLoc="left",
        colWidths=[0.27, 0.07, 0.17, 0.41, 0.08],
    )
    table.auto_set_font_size(False)
    table.set_fontsize(8)


def main(argv: list[str] | None = None) -> int:
    """
    Draw the layout's panels from a recording: ``python -m ... RUN.mcap OUT.png``.

    A missing or unreadable recording prints one line ``error: ...`` and exits 2.
    """
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("error: usage: python -m reconfig_insmc.analysis.foxglove_layout RUN.mcap OUT.png",
              file=sys.stderr)
        return 2
    try:
        print(draw_layout_figure(args[0], args[1]))
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {args[0]}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
