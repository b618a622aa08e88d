"""
Recover a cut-short MCAP recording: rewrite what is intact into a valid, indexed rosbag2 bag.

A recording whose writer was killed has no summary and no footer, but its complete chunks are
intact (the writer hands each finished chunk to the operating system at once).
:func:`recover_mcap` reads it front to back
(:class:`~reconfig_insmc.bag.mcap_common.IntactRecords`) and writes every intact record again
with :class:`~reconfig_insmc.bag.writer.Rosbag2McapWriter`.

:func:`recover_recording` is ``reconfig-insmc recover``: it rewrites a cut-short recording whole
with :func:`recover_mcap` and keeps the original: in place, the cut file is first linked (or
copied) to ``<stem>.cut.mcap`` beside it, and the recovered file replaces the original name
atomically (docs/outputs.md, "Inspecting and recovering recordings").
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple

import yaml

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema

from reconfig_insmc.bag import bag_info as info_file  # the metadata a recovery writes again
from reconfig_insmc.bag.mcap_common import (
    bag_file_names,
    check_magic,
    IntactRecords,
    is_complete,
    McapIOError,
    METADATA_FILE,
    PathLike,
    QOS_KEY,
    READ_ERRORS,
    read_bag_info,
    resolve_input,
    resolve_output,
    TYPE_HASH_KEY,
)
from reconfig_insmc.bag.qos_yaml import normalize_qos_yaml
from reconfig_insmc.bag.scan import intact_scan, scan_stream
from reconfig_insmc.bag.writer import DEFAULT_CHUNK_SIZE, Rosbag2McapWriter

__all__ = ["backup_path", "custom_data_from", "recover_mcap", "recover_recording"]


def recover_mcap(
    path: PathLike,
    out_path: Optional[PathLike] = None,
    *,
    compression: Optional[str] = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> int:
    """
    Salvage a truncated MCAP recording into a valid rosbag2 bag; return the messages saved.

    ``path`` is the ``.mcap`` file (or its bag directory). The file is read with mcap's
    ``StreamReader`` (CRCs checked) up to the first incomplete or corrupt record; every complete
    schema, channel, message (i.e. every complete chunk), attachment and non-rosbag2 metadata
    record is rewritten, followed by statistics, indexes, a fresh ``rosbag2`` metadata record
    (custom data kept) and ``metadata.yaml``. The result replaces ``path`` atomically (the
    original stays untouched until the new file is complete), or goes to ``out_path`` (a
    ``.mcap`` file or bag directory) if given.

    A file that is already complete is left as it is (only ``metadata.yaml`` is written if it is
    missing) and its message count returned. A file too short to hold even the MCAP magic
    becomes a valid empty recording; a file that is not MCAP raises :class:`McapIOError`.
    """
    src = resolve_input(path)
    dst = resolve_output(out_path) if out_path is not None else src
    if dst.resolve() == src.resolve() and is_complete(src):
        described = _describe_complete(src)
        if described is not None:
            info, count = described
            if not (src.parent / METADATA_FILE).exists():
                info_file.write_metadata_file(src.parent, info)
            return count
    check_magic(src)

    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.stem}.recovering.mcap")
    writer = Rosbag2McapWriter(
        tmp,
        compression=compression,
        chunk_size=chunk_size,
        overwrite=True,
        relative_name=dst.name,
        write_metadata_yaml=False,
    )
    try:
        saved = _copy_intact_records(src, writer)
        writer.close()
        info = writer.info
        os.replace(tmp, dst)
    except BaseException:
        try:
            writer.close()
        except Exception:  # noqa: BLE001
            pass
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    info_file.write_metadata_file(dst.parent, info)
    return saved


def _copy_intact_records(src: Path, writer: Rosbag2McapWriter) -> int:
    """Write every intact record of ``src`` to ``writer``; return the messages written."""
    saved = 0
    schemas: Dict[int, Schema] = {}
    channel_map: Dict[int, int] = {}  # source channel id -> new channel id
    pending: Dict[int, Channel] = {}
    for record in IntactRecords(src):
        if isinstance(record, DataEnd):
            break
        if isinstance(record, Message):
            new_id = channel_map.get(record.channel_id)
            if new_id is None:
                new_id = _register_source_channel(
                    writer, pending.get(record.channel_id), schemas, channel_map
                )
                if new_id is None:
                    continue  # message of an unknown channel: cannot be described
            writer.write(new_id, record.data, record.log_time, record.publish_time)
            saved += 1
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            pending[record.id] = record
        elif isinstance(record, Metadata):
            if record.name == info_file.METADATA_RECORD_NAME:
                writer.update_custom_data(custom_data_from([record]))
            else:
                writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
    # channels that were declared but never carried a message are kept too
    for source_id, channel in pending.items():
        if source_id not in channel_map:
            _register_source_channel(writer, channel, schemas, channel_map)
    return saved


def _describe_complete(file: Path) -> Optional[Tuple[Dict[str, Any], int]]:
    """
    Return the bag information (version 9) and message count of a complete file.

    From its summary and its rosbag2 record; None if the summary is unreadable or lacks
    statistics (the file is then rewritten like a cut-short one).
    """
    try:
        with open(file, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            custom = custom_data_from(reader.iter_metadata())
    except READ_ERRORS:
        return None
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    count = stats.message_count
    start = stats.message_start_time if count else info_file.NO_MESSAGE_TIME
    duration = stats.message_end_time - stats.message_start_time if count else 0
    topics = []
    for channel_id, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        _, qos = normalize_qos_yaml(channel.metadata.get(QOS_KEY, ""))
        topics.append(
            info_file.topic_entry(
                channel.topic,
                schema.name if schema is not None else "",
                channel.message_encoding,
                qos,
                channel.metadata.get(TYPE_HASH_KEY, ""),
                stats.channel_message_counts.get(channel_id, 0),
            )
        )
    return info_file.bag_info_dict(file.name, count, start, duration, topics, custom), count


def custom_data_from(records: Iterable[Metadata]) -> Dict[str, str]:
    """Return the ``custom_data`` of the last readable rosbag2 record among ``records``."""
    custom: Dict[str, str] = {}
    try:
        for record in records:
            if record.name != info_file.METADATA_RECORD_NAME:
                continue
            try:
                text = record.metadata.get(info_file.METADATA_RECORD_KEY, "")
                loaded = yaml.safe_load(text) or {}
                custom = {str(k): str(v) for k, v in (loaded.get("custom_data") or {}).items()}
            except (yaml.YAMLError, AttributeError):
                continue
    except READ_ERRORS:
        pass
    return custom


def _register_source_channel(
    writer: Rosbag2McapWriter,
    channel: Optional[Channel],
    schemas: Mapping[int, Schema],
    channel_map: Dict[int, int],
) -> Optional[int]:
    if channel is None:
        return None
    schema = schemas.get(channel.schema_id)
    qos_yaml, qos = normalize_qos_yaml(channel.metadata.get(QOS_KEY, ""))
    topic = channel.topic
    if writer.has_topic(topic):  # two source channels on one topic: keep them apart
        topic = f"{topic}#{channel.id}"
    new_id = writer.add_channel(
        topic,
        schema.name if schema is not None else "",
        schema.encoding if schema is not None else "",
        bytes(schema.data) if schema is not None else b"",
        channel.message_encoding,
        qos_yaml,
        qos,
        channel.metadata.get(TYPE_HASH_KEY, ""),
    )
    channel_map[channel.id] = new_id
    return new_id


def backup_path(file: Path) -> Path:
    """``<stem>.cut.mcap`` beside ``file``; ``<stem>.cut.1.mcap`` etc. if that exists."""
    candidate = file.with_name(f"{file.stem}.cut.mcap")
    i = 1
    while candidate.exists() or candidate.is_symlink():
        candidate = file.with_name(f"{file.stem}.cut.{i}.mcap")
        i += 1
    return candidate


def _keep_original(file: Path, backup: Path) -> str:
    """Make ``backup`` hold the bytes of ``file``: a hard link if possible, else a copy."""
    try:
        os.link(file, backup)
        return "link"
    except OSError:
        pass
    tmp = backup.with_name(f".{backup.name}.copying")
    try:
        shutil.copyfile(file, tmp)
        with open(tmp, "rb+") as stream:
            os.fsync(stream.fileno())
        os.replace(tmp, backup)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise McapIOError(
            f"{file}: cannot keep the original as {backup} ({exc.strerror or exc}); "
            "nothing was changed"
        ) from None
    return "copy"


def recover_recording(path: PathLike, out: Optional[PathLike] = None) -> Dict[str, Any]:
    """
    Rewrite a cut-short recording whole; return what was done.

    Without ``out`` the recovered file takes the original's name and the cut file is kept as
    :func:`backup_path`; with ``out`` (a ``.mcap`` file or bag directory, which must not exist
    yet) the original is left alone. An intact file is not touched (``intact: True``).
    Keys: file (the recording to use from now on), intact, messages, chunks (complete chunks of
    the cut file), unreadable_bytes, backup, out.
    """
    src = resolve_input(path)
    size = check_magic(src)
    scan = intact_scan(src)
    if scan is not None:
        return {
            "file": str(src),
            "intact": True,
            "messages": scan.message_count,
            "chunks": scan.chunk_count,
            "unreadable_bytes": 0,
            "backup": None,
            "out": None,
        }
    scan = scan_stream(src, ())
    result = {
        "intact": False,
        "chunks": scan.chunk_count,
        "unreadable_bytes": size - scan.readable_bytes,
        "backup": None,
        "out": None,
        "scanned_messages": scan.message_count,
    }
    if out is None:
        backup = backup_path(src)
        # recover_mcap writes metadata.yaml beside the file: keep one that describes other files
        meta = src.parent / METADATA_FILE
        foreign = None
        if meta.is_file() and src.name not in bag_file_names(read_bag_info(meta)):
            foreign = meta.read_bytes()
        how = _keep_original(src, backup)
        try:
            saved = recover_mcap(src)
        except BaseException:
            # recover_mcap replaces src only once the new file is complete: src is the original
            if how == "link" and backup.exists() and os.path.samefile(src, backup):
                backup.unlink()
            raise
        finally:
            if foreign is not None and (not meta.is_file() or meta.read_bytes() != foreign):
                tmp = meta.with_name(f".{METADATA_FILE}.restoring")
                tmp.write_bytes(foreign)
                os.replace(tmp, meta)
        result.update(
            file=str(src),
            backup=str(backup),
            messages=saved,
            metadata_kept=str(meta) if foreign is not None else None,
        )
    else:
        dst = resolve_output(out)
        if dst.exists():
            raise McapIOError(f"{dst}: already exists; choose a new --out (nothing was changed)")
        if (dst.parent / METADATA_FILE).exists():
            raise McapIOError(
                f"{dst.parent / METADATA_FILE}: already exists (another recording's bag "
                "directory?); choose a new --out (nothing was changed)"
            )
        saved = recover_mcap(src, dst)
        result.update(file=str(dst), out=str(dst), messages=saved)
    return result
