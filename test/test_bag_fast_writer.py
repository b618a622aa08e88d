"""
The recorder's MCAP writer (reconfig_insmc.bag.fast_writer) against mcap's own Writer.

The fast path must write the very bytes of ``mcap.writer.Writer`` for the same calls: chunks
finished by size and by flush, messages out of time order, several channels, metadata and an
attachment between messages, each compression. The recorder's chunk fill is checked against
the records written.
"""

from __future__ import annotations

import io
import random

import pytest

pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402

from reconfig_insmc.bag.fast_writer import FastWriter  # noqa: E402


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
