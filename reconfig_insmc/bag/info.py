"""
``reconfig-insmc info``: describe a recording as a JSON-friendly dict.

See docs/outputs.md, "Inspecting and recovering recordings".

:func:`inspect_recording` describes a recording (a ``.mcap`` file or its bag directory): size,
log-time span, message and chunk counts, per topic type, count and offered QoS, the run
description (MCAP metadata record ``reconfig_insmc.run``), the final ``/run_status`` (state,
controllers, plant events, episodes) and the warnings of ``/diagnostics``. A complete file is
described from its summary; a file without one (the recorder was killed before it closed the
file) is read front to back with mcap's streaming reader, which stops at the first incomplete
record, so the description covers every complete chunk (:mod:`reconfig_insmc.bag.scan`).
``/run_status`` and ``/diagnostics`` are decoded the one way recordings are
(:class:`~reconfig_insmc.bag.decode.MessageDecoder`); the text that ``info`` prints is
:func:`reconfig_insmc.bag.tool_text.format_info`'s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from mcap.records import Metadata

from reconfig_insmc.bag.decode import MessageDecoder
from reconfig_insmc.bag.mcap_common import (
    check_magic,
    McapIOError,
    PathLike,
    QOS_KEY,
    resolve_input,
)
from reconfig_insmc.bag.qos_yaml import parse_offered_qos
from reconfig_insmc.bag.recover import custom_data_from
from reconfig_insmc.bag.scan import Scan, scan_file
from reconfig_insmc.core.interfaces import (
    COUNT_PREFIX,
    DIAGNOSTICS,
    PLANT_EVENT_PREFIX,
    PLANT_STATUS,
    RUN_META_KEY,
    RUN_META_RECORD,
    RUN_STATUS,
)

__all__ = ["cut_short_line", "inspect_recording"]


def cut_short_line(path: str) -> str:
    """Return the line ``info`` prints for a file without summary."""
    return (
        f"cut short: the file has no summary (the recorder did not close it); "
        f"run 'reconfig-insmc recover {path}' to rewrite it whole"
    )


def _qos_summary(text: str) -> Tuple[List[Dict[str, Any]], Optional[str]]:
    """Return [{reliability, durability, history, depth}] of an ``offered_qos_profiles`` text."""
    profiles, problem = parse_offered_qos(text)
    out = []
    for p in profiles:
        depth = p.get("depth")
        out.append(
            {
                "reliability": str(p.get("reliability", "?")),
                "durability": str(p.get("durability", "?")),
                "history": str(p.get("history", "?")),
                "depth": int(depth) if isinstance(depth, int) else depth,
            }
        )
    return out, problem


def _json_value(text: str, what: str, warnings: List[str]) -> Any:
    try:
        return json.loads(text)
    except ValueError as exc:
        warnings.append(f"{what} is not valid JSON: {exc}")
        return None


def _topics(scan: Scan, warnings: List[str]) -> Dict[str, Dict[str, Any]]:
    """Return type, message encoding, count and QoS per topic."""
    topics: Dict[str, Dict[str, Any]] = {}
    for cid, channel in sorted(scan.channels.items()):
        schema = scan.schemas.get(channel.schema_id)
        qos, problem = _qos_summary(channel.metadata.get(QOS_KEY, ""))
        if problem:
            warnings.append(f"{channel.topic}: {problem}")
        entry = topics.get(channel.topic)
        if entry is None:
            topics[channel.topic] = {
                "type": schema.name if schema is not None else "",
                "message_encoding": channel.message_encoding,
                "count": scan.counts.get(cid, 0),
                "qos": qos,
            }
        else:  # two channels on one topic
            entry["count"] += scan.counts.get(cid, 0)
    lost = sum(n for cid, n in scan.counts.items() if cid not in scan.channels)
    if lost:
        warnings.append(f"{lost} messages on channels that are not described in the file")
    return topics


def _run_description(metadata: List[Metadata], warnings: List[str]) -> Any:
    """Return the run description: the metadata record, else the bag's custom_data."""
    run = None
    for record in metadata:
        if record.name == RUN_META_RECORD and RUN_META_KEY in record.metadata:
            run = _json_value(
                record.metadata[RUN_META_KEY], f"metadata record {RUN_META_RECORD!r}", warnings
            )
    if run is None:
        custom = custom_data_from(metadata)
        if RUN_META_RECORD in custom:
            run = _json_value(
                custom[RUN_META_RECORD], f"custom_data {RUN_META_RECORD!r}", warnings
            )
    return run


def _diagnostic_entries(msg: Any) -> List[Dict[str, Any]]:
    """Return the warnings (level >= WARN) and plant events of one DiagnosticArray."""
    out = []
    stamp = msg.header.stamp
    t = int(stamp.sec) + int(stamp.nanosec) * 1e-9
    for s in msg.status:
        name = str(s.name)
        level = s.level if isinstance(s.level, int) else int.from_bytes(bytes(s.level), "little")
        plant_event = name.startswith(PLANT_EVENT_PREFIX) and name != PLANT_STATUS
        if not plant_event and level < 1:
            continue
        if plant_event:
            kind, module = name[len(PLANT_EVENT_PREFIX):], str(s.hardware_id)
        else:
            module, _, kind = name.partition("/")
            kind = kind or "warning"
        out.append(
            {
                "t": t,
                "kind": kind,
                "module": module,
                "detail": str(s.message),
                "level": level,
                "source": name,
            }
        )
    return out


def _last_status_and_diagnostics(
    file: Path, scan: Scan, warnings: List[str]
) -> Tuple[Any, List[Dict[str, Any]]]:
    """Return the last ``/run_status`` message and the ``/diagnostics`` entries, by time."""
    decoder = MessageDecoder(file)
    errors: List[str] = []  # each undecodable channel's first error, once
    last_status, last_key = None, None
    diagnostics: List[Dict[str, Any]] = []
    for order, cid, log_time, data in scan.interesting:
        channel = scan.channels[cid]
        try:
            msg = decoder.decode(scan.schemas.get(channel.schema_id), channel, data, log_time)
        except McapIOError as exc:
            error = f"{channel.topic}: cannot decode a message ({exc})"
            if error not in errors:
                errors.append(error)
            continue
        if channel.topic == RUN_STATUS:
            if last_key is None or (log_time, order) >= last_key:
                last_status, last_key = msg, (log_time, order)
        else:
            try:
                diagnostics.extend(_diagnostic_entries(msg))
            except (AttributeError, TypeError, ValueError) as exc:
                warnings.append(f"{DIAGNOSTICS}: not a diagnostic_msgs/DiagnosticArray ({exc})")
    warnings.extend(errors)
    diagnostics.sort(key=lambda e: e["t"])
    return last_status, diagnostics


def _final_status(
    last_status: Any, topics: Dict[str, Dict[str, Any]], warnings: List[str]
) -> Dict[str, Any]:
    """
    Return what the final ``/run_status`` says.

    Keys status, controllers, episodes, aborted, events (None, or its JSON list of plant events)
    and short_topics (topics recorded with fewer messages than it announces).
    """
    final: Dict[str, Any] = dict.fromkeys(("status", "controllers", "episodes", "aborted"))
    final.update(events=None, short_topics={})
    if last_status is None:
        return final
    values = {str(kv.key): str(kv.value) for kv in last_status.values}
    final["status"] = {"state": str(last_status.message), "values": values}
    for key in ("events", "controllers", "episodes", "aborted"):
        if key in values:
            final[key] = _json_value(values[key], f"{RUN_STATUS} {key!r}", warnings)
    if isinstance(final["events"], list):
        final["events"] = [e for e in final["events"] if isinstance(e, dict)]
    else:
        final["events"] = None
    for key, value in values.items():
        if key.startswith(COUNT_PREFIX):
            topic = key[len(COUNT_PREFIX):]
            try:
                announced = int(value)
            except ValueError:
                continue
            recorded = topics.get(topic, {}).get("count", 0)
            if recorded < announced:
                final["short_topics"][topic] = [recorded, announced]
    return final


def _plant_events(diagnostics: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Return the plant events published on ``/diagnostics`` on the way."""
    return [
        {k: e[k] for k in ("t", "kind", "module", "detail")}
        for e in diagnostics
        if e["source"].startswith(PLANT_EVENT_PREFIX)
    ]


def inspect_recording(path: PathLike) -> Dict[str, Any]:
    """Describe a recording (see the module docstring); McapIOError if it is not readable MCAP."""
    file = resolve_input(path)
    size = check_magic(file)
    warnings: List[str] = []
    scan = scan_file(file, (RUN_STATUS, DIAGNOSTICS), warnings)
    topics = _topics(scan, warnings)
    run = _run_description(scan.metadata, warnings)
    last_status, diagnostics = _last_status_and_diagnostics(file, scan, warnings)
    final = _final_status(last_status, topics, warnings)
    events, events_source = final["events"], RUN_STATUS
    if events is None:  # no final status (cut short): the plant events published on the way
        events = _plant_events(diagnostics)
        events_source = DIAGNOSTICS if events else None
    start, end = scan.start_ns, scan.end_ns
    info: Dict[str, Any] = {
        "file": str(file),
        "size_bytes": size,
        "profile": scan.profile,
        "library": scan.library,
        "complete": scan.closed,
        "cut_short": not scan.closed,
        "readable_bytes": scan.readable_bytes,
        "start_ns": start,
        "end_ns": end,
        "start_s": None if start is None else start * 1e-9,
        "end_s": None if end is None else end * 1e-9,
        "duration_s": 0.0 if start is None else (end - start) * 1e-9,
        "message_count": scan.message_count,
        "chunk_count": scan.chunk_count,
        "topics": topics,
        "metadata_records": [record.name for record in scan.metadata],
        "run": run,
        "status": final["status"],
        "controllers": final["controllers"],
        "aborted": final["aborted"],
        "events": events,
        "events_source": events_source,
        "diagnostics": diagnostics,
        "episodes": final["episodes"],
        "short_topics": final["short_topics"],
        "warnings": warnings,
    }
    if not scan.closed:
        info["note"] = cut_short_line(str(path))
        info["stopped_by"] = scan.stopped_by
    return info
