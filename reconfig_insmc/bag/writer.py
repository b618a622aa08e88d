"""
Write ROS 2 messages to MCAP the way rosbag2's MCAP storage plugin (ROS 2 Jazzy) does.

The files written here open in ``ros2 bag`` (``-s mcap``), Foxglove, ``mcap`` tools and
``rosbags`` (``rosbags.rosbag2.Reader`` on the bag directory):

* MCAP header profile ``ros2``.
* One schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg``, data = the ``.msg``
  text with its nested types (:func:`reconfig_insmc.bag.msg_types.message_definition`).
* One channel per topic: message encoding ``cdr`` and channel metadata
  ``offered_qos_profiles`` (:mod:`reconfig_insmc.bag.qos_yaml`) and ``topic_type_hash``
  (``RIHS01_...``; empty if the type description is not installed).
* An MCAP metadata record named ``rosbag2`` with the key ``serialized_metadata`` holding the bag
  information YAML (metadata version 9), written once after the header and once at close, as
  rosbag2 does; the last one is authoritative.
* A ``metadata.yaml`` beside the ``.mcap`` file (``rosbag2_bagfile_information``, version 9,
  ``ros_distro: jazzy``), so the directory is a rosbag2 bag.

Times are integer nanoseconds (``log_time_ns`` is what rosbag2 calls the receive timestamp and
what replay timing uses; here it is usually the simulation time).

Robustness: messages are collected in chunks (``chunk_size`` bytes of uncompressed records,
default 768 KiB like rosbag2). A finished chunk is handed to the operating system at once,
without user-space buffering, so a process killed at any moment (even ``SIGKILL``) loses at most
the chunk in progress; :meth:`Rosbag2McapWriter.flush` ends the current chunk early, and
``flush_interval_s`` bounds the loss in wall time. Such a file has no footer;
:func:`reconfig_insmc.bag.recover.recover_mcap` rewrites it into a valid, indexed file with all
complete chunks. Normal exits are covered by the context manager, an ``atexit`` hook and
``__del__``.
"""

from __future__ import annotations

import atexit
import functools
import operator
import threading
import time
import weakref
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Dict, List, Mapping, Optional, Union

from mcap.writer import CompressionType

from reconfig_insmc.bag.bag_info import (
    bag_info_dict,
    METADATA_RECORD_KEY,
    METADATA_RECORD_NAME,
    NO_MESSAGE_TIME,
    topic_entry,
    write_metadata_file,
)
from reconfig_insmc.bag.fast_writer import FastWriter
from reconfig_insmc.bag.mcap_common import (
    dump_yaml,
    McapIOError,
    MESSAGE_ENCODING,
    METADATA_FILE,
    PathLike,
    QOS_KEY,
    resolve_output,
    TYPE_HASH_KEY,
)
from reconfig_insmc.bag.msg_types import message_definition, normalize_type, type_description_hash
from reconfig_insmc.bag.qos_yaml import qos_list
from reconfig_insmc.bag.sink import DirectSink

__all__ = ["DEFAULT_CHUNK_SIZE", "Rosbag2McapWriter"]

PROFILE = "ros2"
DEFAULT_CHUNK_SIZE = 768 * 1024  #: bytes; libmcap's default chunk size, used by rosbag2
_UINT64_MAX = 2**64 - 1


def _library_string() -> str:
    try:
        own = version("reconfig_insmc")
    except PackageNotFoundError:
        own = "unknown"
    try:
        mcap_version = version("mcap")
    except PackageNotFoundError:
        mcap_version = "unknown"
    return f"reconfig_insmc.bag {own} (mcap-python {mcap_version})"


@dataclass
class _Topic:
    channel_id: int
    name: str
    msg_type: str
    serialization_format: str
    qos: List[Dict[str, Any]]
    type_hash: str
    count: int = 0
    sequence: int = 0


def _close_at_exit(ref: "weakref.ReferenceType[Rosbag2McapWriter]") -> None:
    writer = ref()
    if writer is not None:
        try:
            writer.close()
        except Exception:  # noqa: BLE001 - nothing sensible left to do at interpreter exit
            pass


def _compression_type(compression: Optional[str], where: str) -> CompressionType:
    if compression is None or str(compression).lower() in ("", "none"):
        return CompressionType.NONE
    name = str(compression).lower()
    if name == "zstd":
        return CompressionType.ZSTD
    if name == "lz4":
        return CompressionType.LZ4
    raise McapIOError(f"{where}: unknown compression {compression!r} (use 'zstd', 'lz4' or None)")


class Rosbag2McapWriter:
    """
    Write a rosbag2-compatible MCAP recording (ROS 2 Jazzy layout) from CDR bytes.

    The arguments:

        path: the ``.mcap`` file to create, or a bag directory ``d`` (then the file is
            ``d/d_0.mcap``, as ``ros2 bag record -o d`` names it). The parent directory is
            created. ``metadata.yaml`` is written beside the file at close, so use one
            directory per recording.
        compression: chunk compression, ``"zstd"`` (default), ``"lz4"`` or ``None``.
        chunk_size: uncompressed size in bytes at which a chunk is finished and written
            (default 768 KiB). A process that is killed loses at most the chunk in progress.
        flush_interval_s: if set, a chunk is also finished when this many seconds of wall time
            have passed since the last one, bounding the loss on a kill in time.
        overwrite: replace an existing file and ``metadata.yaml``; otherwise they raise.
        custom_data: string key/values stored as the bag's ``custom_data``.
        relative_name: the file name that the bag information gives (default: the file's
            own name; recovery writes a temporary file that takes the final name).
        write_metadata_yaml: write ``metadata.yaml`` at close (default True).

    Use as a context manager or call :meth:`close`; ``close`` is idempotent and also runs at
    interpreter exit. All methods are thread-safe. After ``close``, ``info`` holds the bag
    information (the dict written to ``metadata.yaml``).
    """

    def __init__(
        self,
        path: PathLike,
        *,
        compression: Optional[str] = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval_s: Optional[float] = None,
        overwrite: bool = False,
        custom_data: Optional[Mapping[str, str]] = None,
        relative_name: Optional[str] = None,
        write_metadata_yaml: bool = True,
    ):
        self._closed = True  # until fully opened (keeps __del__ quiet on failure)
        self.path = resolve_output(path)
        self.directory = self.path.parent
        self._relative_name = relative_name or self.path.name
        self._write_metadata_yaml = write_metadata_yaml
        compression_type = _compression_type(compression, str(self.path))
        if int(chunk_size) <= 0:
            raise McapIOError(f"{self.path}: chunk_size must be > 0 bytes, got {chunk_size!r}")
        if flush_interval_s is not None and not float(flush_interval_s) > 0.0:
            raise McapIOError(
                f"{self.path}: flush_interval_s must be > 0 s, got {flush_interval_s!r}"
            )
        self._flush_interval_s = None if flush_interval_s is None else float(flush_interval_s)
        self._custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        meta_path = self.directory / METADATA_FILE
        if write_metadata_yaml and not overwrite and meta_path.exists():
            raise McapIOError(
                f"{meta_path}: already exists (another recording?); pass overwrite=True"
            )
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._sink = DirectSink(self.path, overwrite)
        except FileExistsError:
            raise McapIOError(
                f"{self.path}: already exists; pass overwrite=True to replace it"
            ) from None
        except OSError as exc:
            raise McapIOError(f"{self.path}: cannot create recording: {exc}") from None

        self._lock = threading.RLock()
        self._writer = FastWriter(
            self._sink,  # type: ignore[arg-type]
            chunk_size=int(chunk_size),
            compression=compression_type,
        )
        self._topics: Dict[str, _Topic] = {}
        self._by_channel: Dict[int, _Topic] = {}
        self._schema_ids: Dict[str, int] = {}
        self._min_time = NO_MESSAGE_TIME
        self._max_time = 0
        self._message_count = 0
        self._last_flush = time.monotonic()
        self._writer.start(profile=PROFILE, library=_library_string())
        # rosbag2 writes its metadata record once on open and once on close
        self._writer.add_metadata(
            METADATA_RECORD_NAME, {METADATA_RECORD_KEY: dump_yaml(self._bag_info())}
        )
        self._closed = False
        self._atexit_hook = functools.partial(_close_at_exit, weakref.ref(self))
        atexit.register(self._atexit_hook)

    # ---------------------------------------------------------------- context management
    def __enter__(self) -> "Rosbag2McapWriter":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()  # also on an exception: what was recorded stays readable

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            try:
                self.close()
            except Exception:  # noqa: BLE001 - never raise from a finalizer
                pass

    @property
    def closed(self) -> bool:
        """Tell whether :meth:`close` has run."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far (all topics)."""
        return self._message_count

    def topic_message_counts(self) -> Dict[str, int]:
        """Messages written so far per topic."""
        with self._lock:
            return {name: topic.count for name, topic in self._topics.items()}

    # ---------------------------------------------------------------- topics
    def add_topic(self, topic: str, msg_type: str, qos_profiles: Any = None) -> int:
        """
        Register ``topic`` of type ``pkg/msg/Type`` and return its channel id.

        ``qos_profiles``: the QoS profiles offered by the topic's publishers (list of
        ``rclpy.qos.QoSProfile``, a single profile, or ``None`` for none), stored as rosbag2's
        ``offered_qos_profiles``. Raises :class:`McapIOError` for an unknown type, a topic added
        twice, or a closed writer.
        """
        where = f"{self.path}: topic {topic!r}"
        if not isinstance(topic, str) or not topic.startswith("/") or len(topic) < 2:
            raise McapIOError(f"{where}: topic names must be absolute, like '/joint_states'")
        try:
            normalized = normalize_type(msg_type)
            encoding, text = message_definition(normalized)
        except McapIOError as exc:
            raise McapIOError(f"{where}: {exc}") from None
        qos = qos_list(qos_profiles, where)
        return self.add_channel(
            topic,
            normalized,
            encoding,
            text.encode("utf-8"),
            MESSAGE_ENCODING,
            dump_yaml(qos),
            qos,
            type_description_hash(normalized),
        )

    def has_topic(self, topic: str) -> bool:
        """Tell whether ``topic`` was added."""
        with self._lock:
            return topic in self._topics

    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        qos_yaml: str,
        qos: List[Dict[str, Any]],
        type_hash: str,
    ) -> int:
        """
        Register a channel whose schema is given as it is; return its channel id.

        What :meth:`add_topic` does once it has the type's definition, for a channel copied
        from another file (recovery): ``qos_yaml`` is the channel's ``offered_qos_profiles``
        text and ``qos`` the same profiles as maps for the bag information.
        """
        with self._lock:
            if self._closed:
                raise McapIOError(f"{self.path}: add_topic({topic!r}) after close")
            if topic in self._topics:
                raise McapIOError(f"{self.path}: topic {topic!r} was already added")
            schema_id = self._schema_ids.get(schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(schema_name, schema_encoding, schema_data)
                self._schema_ids[schema_name] = schema_id
            channel_id = self._writer.register_channel(
                topic,
                message_encoding,
                schema_id,
                {QOS_KEY: qos_yaml, TYPE_HASH_KEY: type_hash},
            )
            state = _Topic(channel_id, topic, schema_name, message_encoding, qos, type_hash)
            self._topics[topic] = state
            self._by_channel[channel_id] = state
            return channel_id

    # ---------------------------------------------------------------- messages
    def write(
        self,
        channel_id: int,
        data: Union[bytes, bytearray, memoryview],
        log_time_ns: int,
        publish_time_ns: Optional[int] = None,
    ) -> None:
        """
        Append one serialized message.

        The arguments:

            channel_id: id returned by :meth:`add_topic`.
            data: CDR bytes, e.g. from ``rclpy.serialization.serialize_message``.
            log_time_ns: receive/log time in ns (>= 0); replay timing uses it. It need not be
                monotonic across (or within) channels.
            publish_time_ns: publish time in ns; defaults to ``log_time_ns``.

        The per-channel sequence number counts from 1.
        """
        with self._lock:
            if self._closed:
                raise McapIOError(f"{self.path}: write after close")
            topic = self._by_channel.get(channel_id)
            if topic is None:
                raise McapIOError(f"{self.path}: write to unknown channel id {channel_id!r}")
            if type(log_time_ns) is not int:
                log_time_ns = self._as_time(log_time_ns, "log_time_ns", topic.name)
            if publish_time_ns is None:
                publish_time_ns = log_time_ns
            elif type(publish_time_ns) is not int:
                publish_time_ns = self._as_time(publish_time_ns, "publish_time_ns", topic.name)
            if not (0 <= log_time_ns <= _UINT64_MAX and 0 <= publish_time_ns <= _UINT64_MAX):
                raise McapIOError(
                    f"{self.path}: topic {topic.name!r}: times must be in [0, 2**64) ns, got "
                    f"log_time_ns={log_time_ns}, publish_time_ns={publish_time_ns}"
                )
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise McapIOError(
                    f"{self.path}: topic {topic.name!r}: data must be CDR bytes "
                    f"(rclpy.serialization.serialize_message), got {type(data).__name__}"
                )
            topic.sequence = (topic.sequence + 1) & 0xFFFFFFFF
            self._writer.add_message(
                channel_id, log_time_ns, data, publish_time_ns, topic.sequence
            )
            topic.count += 1
            self._message_count += 1
            if log_time_ns < self._min_time:
                self._min_time = log_time_ns
            if log_time_ns > self._max_time:
                self._max_time = log_time_ns
            if self._flush_interval_s is not None:
                now = time.monotonic()
                if now - self._last_flush >= self._flush_interval_s:
                    self._writer.flush()
                    self._last_flush = now

    def _as_time(self, value: Any, name: str, topic: str) -> int:
        try:
            return operator.index(value)
        except TypeError:
            raise McapIOError(
                f"{self.path}: topic {topic!r}: {name} must be an integer number of ns, "
                f"got {value!r}"
            ) from None

    def flush(self, fsync: bool = False) -> None:
        """
        End the current chunk and hand it to the OS (``fsync=True``: also to the disk).

        After ``flush`` returns, everything written so far survives the process being killed
        (and, with ``fsync``, a power loss), recoverable by
        :func:`~reconfig_insmc.bag.recover.recover_mcap`.
        """
        with self._lock:
            if self._closed:
                return
            self._writer.flush()
            self._last_flush = time.monotonic()
            if fsync:
                self._sink.fsync()

    # ---------------------------------------------------------------- metadata and close
    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """
        Write an MCAP metadata record ``name`` with the string key/values ``data``.

        The record ``rosbag2`` is the writer's own (the bag information): use
        :meth:`update_custom_data` for what belongs in it.
        """
        with self._lock:
            if self._closed:
                raise McapIOError(f"{self.path}: add_metadata({name!r}) after close")
            if name == METADATA_RECORD_NAME:
                raise McapIOError(
                    f"{self.path}: the metadata record {name!r} is written by the writer itself"
                )
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> None:
        """Write an MCAP attachment (times in ns)."""
        with self._lock:
            if self._closed:
                raise McapIOError(f"{self.path}: add_attachment({name!r}) after close")
            self._writer.add_attachment(create_time, log_time, name, media_type, data)

    def update_custom_data(self, custom_data: Mapping[str, str]) -> None:
        """Add string key/values to the bag's ``custom_data`` (written at close)."""
        with self._lock:
            self._custom_data.update({str(k): str(v) for k, v in custom_data.items()})

    def _bag_info(self) -> Dict[str, Any]:
        """rosbag2 BagMetadata (version 9) of what has been written so far."""
        count = self._message_count
        start = self._min_time if count else NO_MESSAGE_TIME
        duration = (self._max_time - self._min_time) if count else 0
        topics = [
            topic_entry(t.name, t.msg_type, t.serialization_format, t.qos, t.type_hash, t.count)
            for t in self._topics.values()
        ]
        return bag_info_dict(
            self._relative_name, count, start, duration, topics, self._custom_data
        )

    def close(self) -> None:
        """
        Finish the file (statistics, summary, rosbag2 metadata record), write ``metadata.yaml``.

        Idempotent. If finishing fails (e.g. disk full) the error is raised as
        :class:`McapIOError`; the complete chunks on disk can then be saved by
        :func:`~reconfig_insmc.bag.recover.recover_mcap`.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                atexit.unregister(self._atexit_hook)
            except Exception:  # noqa: BLE001 - interpreter shutting down
                pass
            info = self._bag_info()
            try:
                try:
                    self._writer.flush()  # last chunk before the final metadata record
                    self._writer.add_metadata(
                        METADATA_RECORD_NAME, {METADATA_RECORD_KEY: dump_yaml(info)}
                    )
                    self._writer.finish()
                    self._sink.fsync()
                finally:
                    self._sink.close()
                if self._write_metadata_yaml:
                    write_metadata_file(self.directory, info)
            except OSError as exc:
                raise McapIOError(f"{self.path}: could not finish recording: {exc}") from exc
            self.info = info

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"Rosbag2McapWriter({str(self.path)!r}, {state}, {self._message_count} messages)"
