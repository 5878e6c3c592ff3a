"""Whole MCAP chunks at a time: read every message of some channels, append many messages.

The per-message readers and writers (rosbags, mcap) cost microseconds per message in Python;
a 5-minute 200 Hz bag has ~420 000 of them. MCAP keeps messages in chunks, and after every
chunk one *message index* per channel lists each message's (log time [ns], offset in the
chunk). With those, the messages of one channel whose payloads all have the same size are
sliced out of a chunk with numpy (:func:`read_fixed_size`), and a batch of messages is laid
out as chunk records with numpy (:func:`append_messages`). Record layouts: the MCAP
specification (https://mcap.dev/spec): opcode (1 byte), record length (uint64 LE), fields.

:func:`read_fixed_size` returns None whenever a file does not fit the fast path (no summary or
chunk index, a compression it does not know, a message index or record that does not say what
the index says, payloads of different sizes, a channel of an unexpected type): the caller then
reads the file with the per-message reader, which handles (and reports) all of that.
"""
import struct
from collections import defaultdict
from io import SEEK_END, BytesIO
from typing import Optional

import numpy as np

_MESSAGE, _CHUNK, _MESSAGE_INDEX = 0x05, 0x06, 0x07
#: A Message record up to its payload: opcode, length, channel id, sequence, log and publish time.
MESSAGE_HEADER = np.dtype([('op', 'u1'), ('length', '<u8'), ('channel', '<u2'),
                           ('sequence', '<u4'), ('log_time', '<u8'), ('publish_time', '<u8')])
_PAYLOAD_OFFSET = MESSAGE_HEADER.itemsize - 9     # the payload's offset in the record's body
CHUNK_BYTES = 1 << 20   # records per written chunk [bytes] (rosbags' and rosbag2's 1 MiB)


# --- reading ------------------------------------------------------------------------------------
def read_fixed_size(path, types: dict) -> Optional[dict]:
    """The messages of the topics ``types`` ({topic: ROS message type}) in MCAP file ``path``,
    as ``({topic: (rows, log_ns)}, the file's other topics)``: ``rows`` an ``(n, size)`` uint8 array of CDR payloads,
    ``log_ns`` their (n,) int64 log times [ns], in the file's log-time order (ties: file
    order). None when the file does not fit this fast path (module doc). The file is read into
    memory (a copy: mapping it would be ~0.03 s faster on a 57 MB bag, but a file truncated by
    another process while mapped ends this one with SIGBUS)."""
    from mcap.reader import make_reader
    data = np.fromfile(path, np.uint8)
    with open(path, 'rb') as stream:
        try:
            summary = make_reader(stream).get_summary()
        except Exception:   # noqa: BLE001 - any damage: the per-message reader reports it
            return None
    if summary is None or summary.statistics is None:
        return None
    channels, ignored = {}, set()
    for cid, channel in summary.channels.items():
        if channel.topic in types:
            schema = summary.schemas.get(channel.schema_id)
            if channel.message_encoding != 'cdr' or schema is None \
                    or schema.name != types[channel.topic]:
                return None
            channels[cid] = channel.topic
        else:
            ignored.add(channel.topic)
    parts = {cid: [] for cid in channels}
    for index in summary.chunk_indexes:
        records = _chunk_records(data, index)
        if records is None:
            return None
        for cid, offset in index.message_index_offsets.items():
            if cid in channels:
                part = _channel_messages(data, records, offset, cid)
                if part is None:
                    return None
                parts[cid].append(part)
    counts = summary.statistics.channel_message_counts
    out = {}
    for cid, topic in channels.items():
        found = parts[cid]
        if sum(len(r) for r, _ in found) != counts.get(cid, 0):
            return None
        if not found:
            continue
        if len({r.shape[1] for r, _ in found}) != 1 or topic in out:
            return None
        rows = np.concatenate([r for r, _ in found])
        log_ns = np.concatenate([t for _, t in found])
        order = np.argsort(log_ns, kind='stable')
        out[topic] = (rows[order], log_ns[order])
    return out, ignored


def _chunk_records(data: np.ndarray, index) -> Optional[np.ndarray]:
    """The (decompressed) records of the chunk that chunk index ``index`` points to."""
    start = index.chunk_start_offset
    head = data[start:start + 9 + 36].tobytes()
    if len(head) < 45 or head[0] != _CHUNK:
        return None
    name_len = struct.unpack_from('<I', head, 9 + 28)[0]
    body = start + 9 + 32 + name_len
    size = struct.unpack_from('<Q', data[body:body + 8].tobytes())[0] \
        if body + 8 <= len(data) else None
    if size != index.compressed_size or body + 8 + size > len(data):
        return None
    records = data[body + 8:body + 8 + size]
    if index.compression == '':
        return records
    if index.compression == 'zstd':
        import zstandard
        raw = zstandard.ZstdDecompressor().decompress(records.tobytes(),
                                                      max_output_size=index.uncompressed_size)
        return np.frombuffer(raw, np.uint8)
    return None


def _channel_messages(data: np.ndarray, records: np.ndarray, index_offset: int, cid: int):
    """(rows, log_ns) of channel ``cid`` in one chunk's ``records`` by its message index at
    ``index_offset`` of the file, or None if the index, the records or the sizes disagree."""
    head = data[index_offset:index_offset + 15].tobytes()
    if len(head) < 15 or head[0] != _MESSAGE_INDEX:
        return None
    channel, length = struct.unpack_from('<HI', head, 9)
    entries = data[index_offset + 15:index_offset + 15 + length]
    if channel != cid or length % 16 or len(entries) != length:
        return None
    entries = entries.view('<u8').reshape(-1, 2)
    log_ns, offsets = entries[:, 0].astype(np.int64), entries[:, 1].astype(np.int64)
    if not len(offsets):
        return np.zeros((0, 0), np.uint8), log_ns
    if offsets.max() + MESSAGE_HEADER.itemsize > len(records):
        return None
    window = np.lib.stride_tricks.sliding_window_view
    heads = window(records, MESSAGE_HEADER.itemsize)[offsets].copy().view(MESSAGE_HEADER)[:, 0]
    size = int(heads['length'][0]) - _PAYLOAD_OFFSET
    if (size <= 0 or (heads['op'] != _MESSAGE).any() or (heads['channel'] != cid).any()
            or (heads['log_time'] != entries[:, 0]).any()
            or (heads['length'] != heads['length'][0]).any()
            or offsets.max() + MESSAGE_HEADER.itemsize + size > len(records)):
        return None
    return window(records, size)[offsets + MESSAGE_HEADER.itemsize], log_ns


# --- writing ------------------------------------------------------------------------------------
def message_records(channel: np.ndarray, log_ns: np.ndarray, payload: bytes,
                    starts: np.ndarray) -> tuple:
    """Message records of ``m`` messages (message ``k``: ``channel[k]``, logged and published at
    ``log_ns[k]``, payload ``payload[starts[k]:starts[k + 1]]``), back to back.

    Returns ``(records, record_starts)``: the bytes as a uint8 array and each record's offset
    in it ((m + 1,), the last = the total size)."""
    m = len(channel)
    starts = np.asarray(starts, np.int64)
    sizes = np.diff(starts)
    width = MESSAGE_HEADER.itemsize
    heads = np.zeros(m, MESSAGE_HEADER)
    heads['op'] = _MESSAGE
    heads['length'] = sizes + _PAYLOAD_OFFSET
    heads['channel'] = channel
    heads['log_time'] = heads['publish_time'] = log_ns
    head_bytes = heads.view(np.uint8).reshape(m, width)
    record_starts = np.zeros(m + 1, np.int64)
    np.cumsum(sizes + width, out=record_starts[1:])
    out = np.empty(int(record_starts[-1]), np.uint8)
    data = np.frombuffer(payload, np.uint8)
    for size in np.unique(sizes).tolist():     # the messages of one size as rows of a table
        mine = np.flatnonzero(sizes == size)
        rows = np.empty((len(mine), width + size), np.uint8)
        rows[:, :width] = head_bytes[mine]
        rows[:, width:] = _windows(data, size)[starts[mine]]
        _windows(out, width + size, writeable=True)[record_starts[mine]] = rows
    return out, record_starts


def _windows(data: np.ndarray, size: int, writeable: bool = False) -> np.ndarray:
    """Every ``size`` consecutive bytes of the 1-d uint8 array ``data`` as rows: row ``i`` is
    ``data[i:i + size]`` (a strided view; assigning to rows of it writes into ``data``)."""
    return np.lib.stride_tricks.as_strided(data, (max(len(data) - size + 1, 0), size), (1, 1),
                                           writeable=writeable)


def chunk_bounds(record_starts: np.ndarray, prefix: int = 0,
                 limit: int = CHUNK_BYTES) -> list:
    """``[(first, stop), ...]`` message ranges of chunks of about ``limit`` bytes of records (a
    chunk is closed once it exceeds ``limit``, as rosbags does; the first one also holds
    ``prefix`` bytes of other records)."""
    bounds, first, m = [], 0, len(record_starts) - 1
    base = record_starts[0] - prefix
    while first < m:
        stop = int(np.searchsorted(record_starts, base + limit, side='right'))
        stop = min(max(stop, first + 1), m)
        bounds.append((first, stop))
        first, base = stop, record_starts[stop]
    return bounds


def chunk_record(records: bytes, start_ns: int, end_ns: int) -> bytes:
    """An uncompressed Chunk record holding ``records``, with its message time range [ns]."""
    body = struct.pack('<QQQIIQ', start_ns, end_ns, len(records), 0, 0, len(records))
    return _record(_CHUNK, body + records)


def message_index(cid: int, log_ns: np.ndarray, offsets: np.ndarray) -> bytes:
    """The MessageIndex record of channel ``cid``: (log time [ns], offset in the chunk) each."""
    entries = np.empty((len(log_ns), 2), '<u8')
    entries[:, 0], entries[:, 1] = log_ns, offsets
    return _record(_MESSAGE_INDEX, struct.pack('<HI', cid, entries.nbytes) + entries.tobytes())


def _record(op: int, body: bytes) -> bytes:
    return struct.pack('<BQ', op, len(body)) + body


def append_to_rosbags(writer, channel: np.ndarray, log_ns: np.ndarray, payload: bytes,
                      starts: np.ndarray) -> bool:
    """Append messages (as :func:`message_records`; ``channel``: rosbags connection ids) to an
    open rosbags ``Writer`` of uncompressed MCAP storage as whole chunks, keeping its
    bookkeeping (counts, time ranges, chunk indexes for the summary, metadata.yaml) as its
    ``write`` would. Uses the internals of rosbags' MCAP writer (rosbags 0.11, pinned);
    returns False, writing nothing, for any other storage."""
    from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk
    storage = writer.storage
    if type(storage) is not McapWriter or storage.compression or not len(channel):
        return False
    if storage.chunk.msgs:        # messages written one by one before: their own chunk
        storage.close_chunk()
    prefix = storage.chunk.bio.getvalue()    # schema and channel records not in a chunk yet
    records, record_starts = message_records(channel, log_ns, payload, starts)
    for first, stop in chunk_bounds(record_starts, len(prefix)):
        body = prefix + records[record_starts[first]:record_starts[stop]].tobytes()
        offsets = record_starts[first:stop] - record_starts[first] + len(prefix)
        times, cids = log_ns[first:stop], channel[first:stop]
        start_ns, end_ns = int(times.min()), int(times.max())
        chunk_start = storage.bio.tell()
        storage.bio.write(chunk_record(body, start_ns, end_ns))
        chunk_end = storage.bio.tell()
        index_offsets = []
        for cid in np.unique(cids).tolist():
            mine = cids == cid
            index_offsets.append((cid, storage.bio.tell()))
            storage.bio.write(message_index(cid, times[mine], offsets[mine]))
            storage.channel_stats[cid] += int(mine.sum())
            writer.counts[cid] += int(mine.sum())
        entry = struct.pack('<QQQQI', start_ns, end_ns, chunk_start, chunk_end - chunk_start,
                            10 * len(index_offsets))
        entry += b''.join(struct.pack('<HQ', cid, off) for cid, off in index_offsets)
        entry += struct.pack('<QIQQ', storage.bio.tell() - chunk_end, 0, len(body), len(body))
        summary_entry = BytesIO(entry)      # rosbags writes these as the summary's chunk indexes
        summary_entry.seek(0, SEEK_END)
        storage.chunks.append(summary_entry)
        storage.message_start_time = min(storage.message_start_time, start_ns)
        storage.message_end_time = max(storage.message_end_time, end_ns)
        writer.min_timestamp = min(writer.min_timestamp, start_ns)
        writer.max_timestamp = max(writer.max_timestamp, end_ns)
        prefix = b''
    storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
    return True
