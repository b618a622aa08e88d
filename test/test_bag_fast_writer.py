"""
The recorder's MCAP writer (reconfig_insmc.bag.fast_writer) against mcap's own Writer.

The fast path must write the very bytes of ``mcap.writer.Writer`` for the same calls: chunks
finished by size and by flush, messages out of time order, several channels, metadata and an
attachment between messages, each compression. The recorder's chunk fill is checked against
the records written. The private state of ``mcap.writer.Writer`` that the fast path reads is
checked on mcap's own Writer, so a change of mcap that moves it fails here by name.
"""

from __future__ import annotations

from importlib.metadata import version
import io
from pathlib import Path
import random
import re

import pytest

pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402
from mcap.records import MessageIndex, Statistics  # noqa: E402
from mcap.writer import ChunkBuilder, CompressionType, Writer  # noqa: E402

# the implementation itself, not the package's public face: this file tests its fast path
from reconfig_insmc.bag.fast_writer import FastWriter, PRIVATE_STATE  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _write(cls, seed: int, chunk_size: int, compression, **kwargs) -> bytes:
    """Write one random stream with ``cls`` and return the file's bytes."""
    rng = random.Random(seed)
    out = io.BytesIO()
    w = cls(out, chunk_size=chunk_size, compression=compression, **kwargs)
    w.start(profile="ros2", library="test")
    schemas = [w.register_schema(f"pkg/msg/T{i}", "ros2msg", b"float64 x") for i in range(2)]
    channels = [
        w.register_channel(f"/topic{i}", "cdr", schemas[i % 2], {"k": str(i)}) for i in range(5)
    ]
    t = 10**9
    for j in range(3000):
        t += rng.randrange(0, 2_000_000)
        log = t - rng.choice([0, 0, 0, 5_000_000])  # some messages out of time order
        data = rng.randbytes(rng.choice([0, 8, 52, 96, 300, 2900]))
        w.add_message(rng.choice(channels), log, data, log + rng.randrange(0, 100), j % 7)
        if j == 1000:
            w.add_metadata("m", {"a": "b"})
            w.add_attachment(1, 2, "a.txt", "text/plain", b"attached")
        if j in (1500, 1501, 2200):
            w.flush()
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize(
    "compression", [CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4]
)
@pytest.mark.parametrize("chunk_size", [1024, 64 * 1024])
def test_the_fast_writer_writes_the_bytes_of_mcaps_writer(compression, chunk_size):
    """Same calls, same file, byte for byte; and the file reads back whole."""
    for seed in (0, 1):
        fast = _write(FastWriter, seed, chunk_size, compression)
        plain = _write(Writer, seed, chunk_size, compression)
        assert fast == plain
    messages = list(make_reader(io.BytesIO(fast)).iter_messages(log_time_order=False))
    assert len(messages) == 3000
    summary = make_reader(io.BytesIO(fast)).get_summary()
    assert len(summary.chunk_indexes) > (3 if chunk_size == 1024 else 1)


def test_the_fast_path_is_on_with_the_pinned_mcap():
    """The pinned mcap (1.6.0) has the private state the fast path reads; else it is off."""
    assert FastWriter(io.BytesIO()).fast
    assert not FastWriter(io.BytesIO(), use_chunking=False).fast
    # without chunks it writes through mcap's add_message: still the same bytes
    assert _write(FastWriter, 3, 1024, CompressionType.NONE, use_chunking=False) == _write(
        Writer, 3, 1024, CompressionType.NONE, use_chunking=False
    )


def test_the_private_state_the_fast_path_reads_is_as_it_assumes():
    """
    The private attributes of mcap's Writer that FastWriter reads behave as it assumes.

    Checked on ``Writer`` itself (not the subclass) after its own ``add_message`` and chunk
    finish: the statistics, the open chunk's builder, its records and index, the chunk size.
    """
    installed = version("mcap")
    pinned = re.search(r"^mcap==(\S+)$", (ROOT / "constraints.txt").read_text(), re.M)[1]
    where = (
        f"mcap {installed} is installed; reconfig_insmc/bag/fast_writer.py reads the private "
        f"state of mcap {pinned} (the version constraints.txt pins): re-check it"
    )
    w = Writer(io.BytesIO(), chunk_size=4096, compression=CompressionType.NONE)
    missing = [name for name in PRIVATE_STATE if not hasattr(w, name)]
    assert not missing, f"{where}: mcap.writer.Writer has no {missing}"
    w.start(profile="ros2", library="test")
    cid = w.register_channel("/a", "cdr", w.register_schema("pkg/msg/T", "ros2msg", b""))
    stats, chunk = w._Writer__statistics, w._Writer__chunk_builder
    assert isinstance(stats, Statistics) and isinstance(chunk, ChunkBuilder), where
    assert w._Writer__chunk_size == 4096, where
    records = chunk.record_writer
    before = records.count
    w.add_message(cid, 7_000, b"abc", 8_000, 3)
    w.add_message(cid, 5_000, b"de", 9_000, 4)
    message_bytes = 9 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log and publish time
    assert records.count - before == 2 * message_bytes + 5, where
    got = (stats.message_count, stats.message_start_time, stats.message_end_time)
    assert got == (2, 5_000, 7_000) and stats.channel_message_counts[cid] == 2, where
    got = (chunk.num_messages, chunk.message_start_time, chunk.message_end_time)
    assert got == (2, 5_000, 7_000), where
    index = chunk.message_indices[cid]
    assert isinstance(index, MessageIndex), where
    assert index.records == [(7_000, before), (5_000, before + message_bytes + 3)], where
    w._Writer__finalize_chunk()
    assert stats.chunk_count == 1, where
    # the open chunk is reset in place: FastWriter keeps the builder and its record writer
    assert w._Writer__chunk_builder is chunk and chunk.record_writer is records, where
    assert chunk.num_messages == 0 and records.count == 0 and not chunk.message_indices, where
