"""
One pass over the records of a recording: what ``info`` describes and ``recover`` counts.

A closed file (footer and readable summary) is scanned from its summary
(:func:`scan_summary`); any other one front to back (:func:`scan_stream`, with
:class:`~reconfig_insmc.bag.mcap_common.IntactRecords`, which stops at the first incomplete or
damaged record). :func:`scan_file` chooses between them. The messages of the topics asked for
are kept as their CDR bytes, to be decoded by the caller. Imports no ROS.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema

from reconfig_insmc.bag.mcap_common import IntactRecords, is_complete, READ_ERRORS

__all__ = ["intact_scan", "Scan", "scan_file", "scan_stream", "scan_summary"]


@dataclass
class Scan:
    """What a pass over the records of a file found."""

    profile: Optional[str] = None
    library: Optional[str] = None
    schemas: Dict[int, Any] = field(default_factory=dict)
    channels: Dict[int, Any] = field(default_factory=dict)
    counts: Dict[int, int] = field(default_factory=dict)
    message_count: int = 0
    chunk_count: int = 0
    start_ns: Optional[int] = None
    end_ns: Optional[int] = None
    metadata: List[Metadata] = field(default_factory=list)
    readable_bytes: int = 0
    stopped_by: Optional[str] = None  # why the pass ended before the footer
    closed: bool = False  # the file has a footer and a readable summary
    # (order, channel id, log time, data) of the messages on the topics asked for
    interesting: List[Tuple[int, int, int, bytes]] = field(default_factory=list)


def scan_stream(file: Path, wanted_topics: Tuple[str, ...]) -> Scan:
    """
    Count the records of ``file`` front to back, tolerating truncation.

    The pass (:class:`IntactRecords`) ends at the first incomplete or damaged record;
    everything before it is counted.
    """
    scan = Scan()
    records = IntactRecords(file)
    for record in records:
        if isinstance(record, Message):
            scan.message_count += 1
            scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
            t = record.log_time
            scan.start_ns = t if scan.start_ns is None else min(scan.start_ns, t)
            scan.end_ns = t if scan.end_ns is None else max(scan.end_ns, t)
            channel = scan.channels.get(record.channel_id)
            if channel is not None and channel.topic in wanted_topics:
                order = len(scan.interesting)
                scan.interesting.append((order, record.channel_id, t, bytes(record.data)))
        elif isinstance(record, Channel):
            scan.channels[record.id] = record
        elif isinstance(record, Schema):
            scan.schemas[record.id] = record
        elif isinstance(record, Header):
            scan.profile, scan.library = record.profile, record.library
        elif isinstance(record, Metadata):
            scan.metadata.append(record)
    scan.chunk_count = records.chunk_count
    scan.readable_bytes = records.readable_bytes
    scan.stopped_by = records.stopped_by
    return scan


def scan_summary(file: Path, wanted_topics: Tuple[str, ...]) -> Optional[Scan]:
    """Do the same from the file's summary (None if it has no usable summary)."""
    scan = Scan()
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        header = reader.get_header()
        scan.profile, scan.library = header.profile, header.library
        stats = summary.statistics
        scan.schemas = dict(summary.schemas)
        scan.channels = dict(summary.channels)
        scan.counts = {int(k): int(v) for k, v in stats.channel_message_counts.items()}
        scan.message_count = int(stats.message_count)
        scan.chunk_count = int(stats.chunk_count)
        if scan.message_count:
            scan.start_ns, scan.end_ns = int(stats.message_start_time), int(stats.message_end_time)
        scan.metadata = list(reader.iter_metadata())
        present = [t for t in wanted_topics if any(c.topic == t for c in scan.channels.values())]
        if present:
            for order, (_, channel, message) in enumerate(
                reader.iter_messages(topics=present, log_time_order=False)
            ):
                scan.interesting.append((order, channel.id, message.log_time, bytes(message.data)))
        scan.readable_bytes = os.fstat(stream.fileno()).st_size
    return scan


def scan_file(file: Path, wanted: Tuple[str, ...], warnings: List[str]) -> Scan:
    """Scan a closed file from its summary, any other one front to back."""
    closed = is_complete(file)
    scan = None
    if closed:
        try:
            scan = scan_summary(file, wanted)
        except (*READ_ERRORS, ValueError) as exc:
            warnings.append(
                f"the file ends like a closed MCAP file but its summary is unreadable "
                f"({type(exc).__name__}: {exc}); counted the records front to back"
            )
            closed = False
    if scan is None:
        scan = scan_stream(file, wanted)
        if closed and scan.stopped_by is not None:
            warnings.append(
                f"the file has a footer, but its records end early at byte {scan.readable_bytes} "
                f"({scan.stopped_by})"
            )
    scan.closed = closed
    return scan


def intact_scan(file: Path) -> Optional[Scan]:
    """Return the scan of a closed file with a readable summary, what recover_mcap leaves alone."""
    if not is_complete(file):
        return None
    try:
        return scan_summary(file, ())
    except (*READ_ERRORS, ValueError):
        return None  # a damaged summary: the file is rewritten like a cut-short one
