"""
What every reader and writer of the recordings shares.

The MCAP magic, the errors that a damaged file raises, the test for a closed file, the scan that
reads a cut-short file up to its first incomplete record, the paths of a bag directory, the bag
information of ``metadata.yaml`` and the YAML dumper. Imports no ROS.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Union

import yaml

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Chunk, Footer
from mcap.stream_reader import breakup_chunk, CRCValidationError, StreamReader

PathLike = Union[str, "os.PathLike[str]"]

MAGIC = b"\x89MCAP0\r\n"
MESSAGE_ENCODING = "cdr"  #: the message encoding of ROS 2 channels
QOS_KEY = "offered_qos_profiles"  #: channel metadata (and bag information) key of the QoS
TYPE_HASH_KEY = "topic_type_hash"  #: channel metadata key of the type description hash
METADATA_FILE = "metadata.yaml"
BAG_INFO_KEY = "rosbag2_bagfile_information"  #: the top-level key of metadata.yaml
#: what mcap and the file system raise on a damaged, cut-short or unreadable file
READ_ERRORS = (McapError, CRCValidationError, struct.error, EOFError, OSError, UnicodeDecodeError)
_FOOTER_LENGTH = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


class McapIOError(ValueError):
    """A recording cannot be written, read, recovered or replayed; the message names the file."""


def unreadable(file: Path, exc: BaseException) -> str:
    """Return the message for a file that mcap cannot read, with the way out."""
    return (
        f"{file}: unreadable MCAP ({type(exc).__name__}: {exc}); if the recording was "
        f"interrupted, run 'reconfig-insmc recover {file}' (reconfig_insmc.bag.recover_mcap) on it"
    )


def dump_yaml(value: Any) -> str:
    """Block-style YAML of ``value`` in its own key order, without the final newline."""
    text = yaml.safe_dump(
        value, default_flow_style=False, sort_keys=False, allow_unicode=True, width=1 << 30
    )
    return text.rstrip("\n")


# --------------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------------


def read_bag_info(meta: Path) -> Optional[Dict[str, Any]]:
    """Return the ``rosbag2_bagfile_information`` map of a ``metadata.yaml`` (None: unreadable)."""
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))[BAG_INFO_KEY]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
        return None
    return info if isinstance(info, dict) else None


def bag_file_names(info: Optional[Dict[str, Any]]) -> list:
    """Return the file names that bag information lists (``relative_file_paths``)."""
    paths = (info or {}).get("relative_file_paths")
    return [Path(str(p)).name for p in paths] if isinstance(paths, list) else []


def resolve_input(path: PathLike) -> Path:
    """
    Return the ``.mcap`` file of a recording given as the file or as its bag directory.

    In a directory, the file that ``metadata.yaml`` names, else the single ``.mcap`` file.
    Raises :class:`McapIOError` if there is no such file, or no single one.
    """
    path = Path(os.fspath(path))
    if not path.is_dir():
        if not path.exists():
            raise McapIOError(f"{path}: no such MCAP file or bag directory")
        if not path.is_file():
            raise McapIOError(f"{path}: not a regular file")
        return path
    named = [path / n for n in bag_file_names(read_bag_info(path / METADATA_FILE))]
    named = [f for f in named if f.suffix == ".mcap" and f.is_file()]
    if len(named) == 1:
        return named[0]
    candidates = sorted(p for p in path.glob("*.mcap") if not p.name.startswith("."))
    if len(candidates) != 1:
        raise McapIOError(
            f"{path}: expected exactly one .mcap file in the bag directory, found "
            f"{[c.name for c in candidates]}"
        )
    return candidates[0]


def resolve_output(path: PathLike) -> Path:
    """Return the file to write: a ``.mcap`` path itself, for a bag directory ``x/x_0.mcap``."""
    path = Path(os.fspath(path))
    if path.suffix == ".mcap":
        return path
    return path / f"{path.name}_0.mcap"


# --------------------------------------------------------------------------------------------
# Complete and cut-short files
# --------------------------------------------------------------------------------------------


def is_complete(file: Path) -> bool:
    """
    Tell whether the file ends with a footer record and the closing magic (it was closed).

    Only the last bytes are read: whether the summary that the footer points to is intact is
    for the reader of the summary to find out.
    """
    try:
        with open(file, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            if size < 2 * len(MAGIC) + _FOOTER_LENGTH:
                return False
            stream.seek(size - len(MAGIC) - _FOOTER_LENGTH)
            tail = stream.read(_FOOTER_LENGTH + len(MAGIC))
    except OSError:
        return False
    return (
        tail[-len(MAGIC):] == MAGIC
        and tail[0] == 0x02  # Opcode.FOOTER
        and int.from_bytes(tail[1:9], "little") == _FOOTER_LENGTH - 9
    )


def check_magic(file: Path) -> int:
    """Return the size of ``file``; McapIOError if it is unreadable or does not start like MCAP."""
    try:
        with open(file, "rb") as stream:
            head = stream.read(len(MAGIC))
            size = os.fstat(stream.fileno()).st_size
    except OSError as exc:
        raise McapIOError(f"{file}: cannot read: {exc.strerror or exc}") from None
    if head != MAGIC[: len(head)]:
        raise McapIOError(
            f"{file}: not an MCAP file (it starts with {head!r}, not the MCAP magic)"
        )
    return size


class IntactRecords:
    """
    The records of a file that may be cut short, front to back, up to the first damaged one.

    Iterating yields every record that is complete and whose CRC matches, with the records of
    each intact chunk one by one, and stops at the footer or at the first incomplete or damaged
    record (a chunk counts as a whole). Afterwards ``stopped_by`` says why it stopped (None: at
    the footer), ``readable_bytes`` how much of the file the records read cover and
    ``chunk_count`` how many chunks were intact. The file's magic should have been checked
    (:func:`check_magic`).
    """

    def __init__(self, file: Path):
        self.file = file
        self.stopped_by: Optional[str] = None
        self.readable_bytes = 0
        self.chunk_count = 0

    def __iter__(self) -> Iterator[Any]:
        with open(self.file, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            if size < len(MAGIC):
                self.stopped_by = "file shorter than the MCAP magic"
                return
            self.readable_bytes = len(MAGIC)
            # no record is longer than the file: a damaged length field ends the pass at once
            records = StreamReader(
                stream, emit_chunks=True, validate_crcs=True, record_size_limit=max(size, 1)
            ).records
            while True:
                try:
                    record = next(records, None)
                except Exception as exc:  # noqa: BLE001 - any damage or the end of a cut file
                    self.stopped_by = _why_stopped(
                        exc, stream.tell() >= size, self.readable_bytes >= size
                    )
                    return
                if record is None:
                    self.stopped_by = "end of file"
                    return
                if isinstance(record, Footer):
                    self.readable_bytes = stream.tell()
                    self.stopped_by = None
                    return
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - a damaged chunk ends the pass
                        self.stopped_by = f"damaged chunk ({type(exc).__name__}: {exc})"
                        return
                    self.chunk_count += 1
                    yield from inner
                else:
                    yield record
                self.readable_bytes = stream.tell()


def _why_stopped(exc: BaseException, at_end: bool, on_boundary: bool) -> str:
    if at_end and isinstance(exc, (EndOfFile, EOFError, struct.error)):
        return (
            "the file ends after its last complete record"
            if on_boundary
            else "the file ends inside a record"
        )
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
