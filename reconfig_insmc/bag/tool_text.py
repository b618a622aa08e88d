"""
The text that ``reconfig-insmc info`` and ``recover`` print.

:func:`format_info` turns the description of :func:`reconfig_insmc.bag.info.inspect_recording`
into lines, :func:`format_recover` the result of
:func:`reconfig_insmc.bag.recover.recover_recording`. See docs/outputs.md, "Inspecting and
recovering recordings".
"""

from __future__ import annotations

from typing import Any, Dict, List

from reconfig_insmc.core.interfaces import (
    DIAGNOSTICS,
    PLANT_EVENT_PREFIX,
    RUN_META_RECORD,
    RUN_STATUS,
)

__all__ = ["format_info", "format_recover"]

#: the values of the final /run_status that the status line shows, in this order
STATUS_KEYS_SHOWN = (
    "steps",
    "mode",
    "config",
    "steps_per_s",
    "wall_time_s",
    "missed_deadlines",
    "overruns",
)
#: at most this many event / warning lines in the text output (all of them are in --json)
MAX_LINES = 40


def _n(count: int, what: str) -> str:
    return f"{count} {what}" + ("" if count == 1 else "s")


def _size_text(n: int) -> str:
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{n} B" if unit == "B" else f"{value:.1f} {unit} ({n} bytes)"
        value /= 1024
    return f"{n} B"


def _qos_text(qos: List[Dict[str, Any]]) -> str:
    if not qos:
        return "qos -"
    parts = []
    for p in qos:
        depth = "all" if p["history"] == "keep_all" else f"depth {p['depth']}"
        parts.append(f"{p['reliability']}, {p['durability']}, {depth}")
    return "qos " + " | ".join(parts)


def _event_text(e: Dict[str, Any]) -> str:
    t = e.get("t")
    t_text = f"{t:.3f} s" if isinstance(t, (int, float)) else str(t)
    extra = ""
    if isinstance(e.get("count"), int) and e["count"] > 1:
        extra = f" (x{e['count']}"
        if isinstance(e.get("t_end"), (int, float)):
            extra += f", until {e['t_end']:.3f} s"
        extra += ")"
    return (
        f"t={t_text} {e.get('kind', '?')} ({e.get('module', '?')}): {e.get('detail', '')}{extra}"
    )


def _lines(items: List[str], indent: str = "  ") -> List[str]:
    out = [indent + s for s in items[:MAX_LINES]]
    if len(items) > MAX_LINES:
        out.append(f"{indent}... and {len(items) - MAX_LINES} more (see info --json)")
    return out


def _file_lines(info: Dict[str, Any]) -> List[str]:
    """Return the lines of the file: size, duration, messages and profile."""
    out = [f"file:       {info['file']}", f"size:       {_size_text(info['size_bytes'])}"]
    if info["start_ns"] is None:
        out.append("duration:   0 s (no messages)")
    else:
        out.append(
            f"duration:   {info['duration_s']:.3f} s "
            f"(log time {info['start_s']:.3f} .. {info['end_s']:.3f} s)"
        )
    out.append(
        f"messages:   {info['message_count']} in {_n(info['chunk_count'], 'chunk')}"
        + (" (complete chunks only)" if info["cut_short"] else "")
    )
    if info.get("profile") is not None:
        out.append(
            f"profile:    {info['profile'] or '-'} ({info['library'] or 'unknown library'})"
        )
    return out


def _topic_lines(topics: Dict[str, Dict[str, Any]]) -> List[str]:
    """Return the topic count and a line per topic, in columns."""
    out = [f"topics:     {len(topics)}"]
    if topics:
        wn = max(len(t) for t in topics)
        wt = max(len(v["type"]) for v in topics.values())
        wc = max(len(str(v["count"])) for v in topics.values())
        for name, v in topics.items():
            out.append(
                f"  {name:<{wn}}  {v['type']:<{wt}}  {v['count']:>{wc}} msgs  "
                + _qos_text(v["qos"])
            )
    return out


def _run_line(run: Any) -> str:
    """Return the line of the run description."""
    if not isinstance(run, dict):
        return f"run:        - (no {RUN_META_RECORD!r} metadata record)"
    parts = [
        f"configuration {run.get('config', '?')}",
        f"controller {run.get('controller', '?')}",
    ]
    for key in ("mode", "backend"):
        if key in run:
            parts.append(f"{key} {run[key]}")
    if "duration_s" in run:
        parts.append(f"{run['duration_s']:g} s")
    if "control_period_s" in run:
        parts.append(f"control period {float(run['control_period_s']) * 1e3:g} ms")
    if run.get("joint_names"):
        parts.append("joints " + ", ".join(str(j) for j in run["joint_names"]))
    return "run:        " + ", ".join(parts)


def _status_lines(info: Dict[str, Any]) -> List[str]:
    """Return the lines of the final status: state, controllers, abort, short topics."""
    status = info["status"]
    if status is not None:
        values = status["values"]
        shown = [f"{k} {values[k]}" for k in STATUS_KEYS_SHOWN if k in values]
        out = [
            f"status:     {status['state'] or '-'}" + (f" ({', '.join(shown)})" if shown else "")
        ]
    else:
        out = [f"status:     - (no {RUN_STATUS} message)"]
    if isinstance(info["controllers"], dict):
        out.append("controllers: " + ", ".join(f"{m}={c}" for m, c in info["controllers"].items()))
    if isinstance(info["aborted"], dict):
        out.append("aborted:    " + _event_text(info["aborted"]))
    for topic, (got, announced) in info["short_topics"].items():
        out.append(
            f"short:      {topic}: {got} of the {announced} messages announced in {RUN_STATUS}"
        )
    return out


def _event_lines(info: Dict[str, Any]) -> List[str]:
    """Return the lines of the plant events and of the other warnings on ``/diagnostics``."""
    events = info["events"]
    source = f" (from {info['events_source']})" if info["events_source"] else ""
    out = [f"events:     {len(events)}{source}"]
    out.extend(_lines([_event_text(e) for e in events]))
    others = [e for e in info["diagnostics"] if not e["source"].startswith(PLANT_EVENT_PREFIX)]
    if others:
        out.append(f"warnings:   {len(others)} on {DIAGNOSTICS}")
        out.extend(_lines([_event_text(e) for e in others]))
    return out


def _episode_lines(episodes: Any) -> List[str]:
    """Return the episode count and a line per episode (none for a run without them)."""
    if episodes is None:
        return []
    if not isinstance(episodes, list):
        return [f"episodes:   {episodes!r}"]
    out = [f"episodes:   {len(episodes)}"]
    for e in episodes:
        if not isinstance(e, dict):
            out.append(f"  {e!r}")
            continue
        modules = e.get("modules")
        modules = ", ".join(str(m) for m in modules) if isinstance(modules, list) else modules
        out.append(
            f"  episode {e.get('episode', '?')}: configuration {e.get('config', '?')}, "
            f"modules {modules}, from step {e.get('start_step', '?')}, "
            f"{e.get('steps', '?')} steps"
        )
    return out


def format_info(info: Dict[str, Any]) -> str:
    """Return the text that ``reconfig-insmc info`` prints."""
    out = _file_lines(info) + _topic_lines(info["topics"]) + [_run_line(info["run"])]
    out += _status_lines(info) + _event_lines(info) + _episode_lines(info["episodes"])
    out += [f"warning:    {w}" for w in info["warnings"]]
    if info["cut_short"]:
        out.append(info["note"])
    return "\n".join(out)


def format_recover(result: Dict[str, Any], given: str) -> str:
    """Return the text that ``reconfig-insmc recover`` prints."""
    if result["intact"]:
        return (
            f"{result['file']} is intact ({result['messages']} messages in "
            f"{_n(result['chunks'], 'chunk')}, "
            "with summary): nothing to do, nothing changed"
        )
    lines = [
        f"recovered {result['file']}: {result['messages']} messages saved from "
        f"{_n(result['chunks'], 'complete chunk')}"
    ]
    if result["unreadable_bytes"]:
        lines.append(
            f"  the last {result['unreadable_bytes']} bytes of {given} "
            "(the incomplete end: the chunk or "
            "summary being written when the recording stopped) could not be read"
        )
    if result.get("metadata_kept"):
        lines.append(
            f"  {result['metadata_kept']} describes another recording and was left as it was"
        )
    if result["backup"]:
        lines.append(f"  the cut-short original is kept as {result['backup']}")
    else:
        lines.append(f"  {given} was left as it was")
    return "\n".join(lines)
