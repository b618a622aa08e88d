"""
``mcap``'s Writer with a faster message path: the same bytes, fewer Python calls per record.

``mcap.writer.Writer.add_message`` builds a ``Message`` record object and writes its five
fields and its length with seven calls into a record builder; a chunk's message index is
written with two calls per message when the chunk is finished. At 1 kHz with 12 messages a
step that was the recorder's largest cost in one process (docs/benchmarks.md, finding 14).
:class:`FastWriter` appends a message record with one precompiled struct and writes each
message index with one pack: the median write went from 5.8-6.2 us to 1.6-2.9 us (measured
there). Everything else (chunks, compression, statistics, summary, footer) is ``mcap``'s own
code.

Why it reads ``Writer``'s private state: ``mcap``'s public API has no faster way in. A message
reaches a chunk only through ``Writer.add_message`` (the per-record object and calls above),
and the writer builds its ``ChunkBuilder`` and ``Statistics`` itself, with no hook to pass our
own or to append a record that is already packed. So the subclass reads the name-mangled
attributes :data:`PRIVATE_STATE` of ``mcap`` 1.6.0, the version pinned in requirements.txt and
constraints.txt, and updates the statistics and the chunk exactly as ``Writer.add_message`` and
``ChunkBuilder.add_message`` do. Where an ``mcap`` lacks one of them, :class:`FastWriter` says
so (``fast`` is False) and writes through ``Writer.add_message``.
``test/test_bag_fast_writer.py`` checks that both write the same bytes, and that those private
attributes exist and behave as assumed (its failure names the installed and the pinned
``mcap`` version): re-check this file before changing the pin.
"""

from __future__ import annotations

import struct
from itertools import chain

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

__all__ = ["FastWriter", "PRIVATE_STATE"]

#: the private attributes of ``mcap.writer.Writer`` (mcap 1.6.0) that the fast path reads
PRIVATE_STATE = (
    "_Writer__statistics",  # Statistics: message counts and times
    "_Writer__chunk_builder",  # ChunkBuilder of the open chunk (None without chunking)
    "_Writer__chunk_size",  # bytes of records at which a chunk is finished
    "_Writer__finalize_chunk",  # writes and resets the open chunk
)

#: a Message record's opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8  #: bytes of a Message record before its data
_INDEX_HEAD = struct.Struct("<BQHI")  #: a MessageIndex record's opcode, length, channel, size


class _MessageIndex(MessageIndex):
    """A chunk's index of one channel, written with one pack (the bytes of ``MessageIndex``)."""

    def write(self, stream) -> None:
        """Append the record: its channel, then (log time, offset in the chunk) per message."""
        size = 16 * len(self.records)
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + size, self.channel_id, size))
        stream.write(struct.pack(f"<{size // 8}Q", *chain.from_iterable(self.records)))


class FastWriter(Writer):
    """``mcap.writer.Writer`` whose :meth:`add_message` writes the same records faster."""

    def __init__(self, *args, **kwargs):
        """Make the writer (``Writer``'s arguments); ``fast`` says whether the fast path is on."""
        super().__init__(*args, **kwargs)
        self.fast = (
            all(hasattr(self, name) for name in PRIVATE_STATE)
            and self._Writer__chunk_builder is not None
        )
        if self.fast:
            self._stats = self._Writer__statistics
            self._chunk = self._Writer__chunk_builder
            self._chunk_size = self._Writer__chunk_size
            self._counts = self._stats.channel_message_counts
            self._records = self._chunk.record_writer

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Add one message to the current chunk (``Writer.add_message``'s arguments and bytes)."""
        if not self.fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats, chunk = self._stats, self._chunk
        # the statistics, as Writer.add_message keeps them
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        self._counts[channel_id] += 1
        stats.message_count += 1
        # the chunk, as ChunkBuilder.add_message fills it
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = _MessageIndex(channel_id, [])
        records = self._records
        index.records.append((log_time, records.count))
        chunk.num_messages += 1
        records.write(
            _MESSAGE_HEAD.pack(
                Opcode.MESSAGE,
                _MESSAGE_FIELDS + len(data),
                channel_id,
                sequence,
                log_time,
                publish_time,
            )
        )
        records.write(data)
        if records.count > self._chunk_size:
            self._Writer__finalize_chunk()
