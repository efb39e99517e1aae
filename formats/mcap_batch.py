"""Many MCAP Message records at once into the ``mcap`` library's chunked writer.

``mcap.writer.Writer.add_message`` builds each record in Python (a dataclass, six
``struct.pack`` calls, a message-index tuple, the statistics): about 10 us per message, most
of what is left of writing a synthetic recording once the messages are encoded a block at a
time (:mod:`lmaps.formats.cdr_encode`). :func:`add_messages` has the same effect as calling
``add_message(channel_id, log_time, data, publish_time=log_time, sequence=0)`` for each
message in turn: the same record bytes in the same chunks (a chunk is closed after the first
message that takes it past ``chunk_size``, as ``add_message`` does), the same message indexes
(channels in order of their first message in the chunk) and statistics. It fills the writer's
own chunk builder and calls its own chunk finaliser, so compression, CRCs and the summary stay
the library's; a writer without them (chunking off, or another version of the library
laid out differently) gets ``add_message`` per message.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from lmaps.errors import InputError

_OP_MESSAGE = 0x05
#: opcode, record length, channel id, sequence, log time, publish time
_HEAD = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                  ("log_time", "<u8"), ("publish_time", "<u8")])
_PARTS = ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__chunk_size",
          "_Writer__finalize_chunk")


def add_messages(writer: Any, channel_ids: np.ndarray, log_times_ns: np.ndarray,
                 payloads: Sequence[bytes]) -> None:
    """Add messages (in this order) to an ``mcap.writer.Writer``: (N,) channel ids, (N,)
    int64 log times (also the publish times), N payloads; sequence numbers 0."""
    n = len(payloads)
    cids = np.asarray(channel_ids, dtype=np.int64)
    t = np.asarray(log_times_ns, dtype=np.int64)
    if cids.shape != (n,) or t.shape != (n,):
        raise InputError(f"add_messages: {n} payloads, channel ids {cids.shape}, "
                         f"log times {t.shape}")
    if n == 0:
        return
    if t.min() < 0:
        raise InputError(f"MCAP log times are unsigned: got {int(t.min())} ns")
    if not all(hasattr(writer, p) for p in _PARTS) or writer._Writer__chunk_builder is None:
        for c, ti, data in zip(cids.tolist(), t.tolist(), payloads, strict=True):
            writer.add_message(channel_id=c, log_time=ti, data=data, publish_time=ti, sequence=0)
        return
    sizes = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n) + _HEAD.itemsize
    head = np.zeros(n, dtype=_HEAD)
    head["op"] = _OP_MESSAGE
    head["length"] = sizes - 9
    head["channel"] = cids
    head["log_time"] = t
    head["publish_time"] = t
    heads = head.tobytes()
    k = _HEAD.itemsize
    builder = writer._Writer__chunk_builder
    limit = writer._Writer__chunk_size
    start = 0
    while start < n:
        # the chunk is closed after the first message that takes it past the limit
        ends = builder.count + np.cumsum(sizes[start:])
        stop = min(n, start + int(np.searchsorted(ends, limit, side="right")) + 1)
        offsets = builder.count + np.concatenate([[0], np.cumsum(sizes[start:stop - 1])])
        parts: list[bytes] = []
        for i in range(start, stop):
            parts.append(heads[i * k:(i + 1) * k])
            parts.append(payloads[i])
        _account(writer, builder, cids[start:stop], t[start:stop], offsets)
        builder.record_writer.write(b"".join(parts))
        if builder.count > limit:
            writer._Writer__finalize_chunk()
        start = stop


def _account(writer: Any, builder: Any, cids: np.ndarray, t: np.ndarray,
             offsets: np.ndarray) -> None:
    """The chunk builder's and the writer's bookkeeping for messages about to be added."""
    from mcap.records import MessageIndex

    lo, hi = int(t.min()), int(t.max())
    builder.message_start_time = lo if builder.num_messages == 0 else min(
        builder.message_start_time, lo)
    builder.message_end_time = max(builder.message_end_time, hi)
    builder.num_messages += t.size
    stats = writer._Writer__statistics
    stats.message_start_time = lo if stats.message_count == 0 else min(
        stats.message_start_time, lo)
    stats.message_end_time = max(stats.message_end_time, hi)
    stats.message_count += t.size
    uniq, first = np.unique(cids, return_index=True)
    for c in uniq[np.argsort(first)].tolist():  # channels in order of their first message
        mine = cids == c
        if c not in builder.message_indices:
            builder.message_indices[c] = MessageIndex(channel_id=c, records=[])
        builder.message_indices[c].records.extend(
            zip(t[mine].tolist(), offsets[mine].tolist(), strict=True))
        stats.channel_message_counts[c] += int(mine.sum())
