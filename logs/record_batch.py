"""Record batches: the lean log's columnar container for the FC's record stream.

The lean log (``--log-profile lean``, the default) stores the FC's records verbatim, every
input and output byte for byte, but not one MCAP message per record: the logger gathers the
records of a flush period into one batch, laid out so that zstd (the MCAP chunk compression)
finds the redundancy that a record-by-record stream hides:

- the record headers as columns: kinds (``uint8``), payload lengths (``uint32``), and the
  control step and the vehicle time as differences from the previous record (``int64``: almost
  always 0, 1 or 1000);
- the payloads grouped by (kind, length) in the order each group first appears (the 1 kHz
  ODOMETRY and HIL_ACTUATOR_CONTROLS frames have one length each), and each group stored
  byte-transposed: byte 0 of every payload, then byte 1 of every payload... Byte *k* of a
  MAVLink frame is one field's byte (a header byte, a float's exponent, a mantissa byte), so
  the constant and slowly changing bytes of consecutive frames end up next to each other.

The integer columns are byte-transposed too. :func:`decode_batch` inverts :func:`encode_batch`
exactly (``tests/test_log_lean.py`` checks it with hypothesis).

Layout (little-endian): ``MAGIC``, ``uint32`` record count *n*, then the columns kinds[n],
lengths[n], step deltas[n], time deltas[n], then the payload groups.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

MAGIC = b"FRB1"
_COUNT = struct.Struct("<I")
BATCH_SCHEMA = "fofro.RecordBatch"
BATCH_ENCODING = "fofro-record-batch-v1"

Record = tuple[int, int, int, bytes]  # kind, control step, vehicle time µs, payload


class BatchFormatError(ValueError):
    """The bytes are not a record batch (or a damaged one); the message says which part."""


def _transpose(data: bytes, width: int) -> bytes:
    """Bytes of ``len(data) // width`` items of ``width`` bytes, plane by plane."""
    if width <= 1 or not data:
        return data
    return np.frombuffer(data, np.uint8).reshape(-1, width).T.tobytes()


def _untranspose(data: bytes | memoryview, width: int) -> bytes:
    if width <= 1 or not len(data):
        return bytes(data)
    return np.frombuffer(data, np.uint8).reshape(width, -1).T.tobytes()


def _deltas(values: Sequence[int]) -> bytes:
    array = np.array(values, dtype=np.int64)
    return _transpose(np.diff(array, prepend=np.int64(0)).tobytes(), 8)


def encode_batch(records: Sequence[Record]) -> bytes:
    """One batch of records, in order (see the module docstring)."""
    n = len(records)
    kinds = bytes(r[0] for r in records)
    lengths = [len(r[3]) for r in records]
    groups: dict[tuple[int, int], list[bytes]] = {}
    for kind, _, _, payload in records:
        groups.setdefault((kind, len(payload)), []).append(payload)
    parts = [
        MAGIC,
        _COUNT.pack(n),
        kinds,
        _transpose(np.array(lengths, dtype=np.uint32).tobytes(), 4),
        _deltas([r[1] for r in records]),
        _deltas([r[2] for r in records]),
    ]
    parts.extend(_transpose(b"".join(payloads), length) for (_, length), payloads in groups.items())
    return b"".join(parts)


def decode_batch(data: bytes) -> list[Record]:
    """The records of one batch, in order; :class:`BatchFormatError` if it is not one."""
    if data[:4] != MAGIC or len(data) < 8:
        raise BatchFormatError("not a record batch (bad magic)")
    (n,) = _COUNT.unpack_from(data, 4)
    view = memoryview(data)
    header_end = 8 + n * (1 + 4 + 8 + 8)
    if len(data) < header_end:
        raise BatchFormatError(f"a batch of {n} records ends inside its header columns")
    offset = 8
    kinds = data[offset : offset + n]
    offset += n
    lengths = np.frombuffer(_untranspose(view[offset : offset + 4 * n], 4), np.uint32).tolist()
    offset += 4 * n
    steps = np.cumsum(np.frombuffer(_untranspose(view[offset : offset + 8 * n], 8), np.int64)).tolist()
    offset += 8 * n
    times = np.cumsum(np.frombuffer(_untranspose(view[offset : offset + 8 * n], 8), np.int64)).tolist()
    offset += 8 * n
    counts: dict[tuple[int, int], int] = {}
    for kind, length in zip(kinds, lengths):
        counts[(kind, length)] = counts.get((kind, length), 0) + 1
    payloads: dict[tuple[int, int], list[bytes]] = {}
    for (kind, length), count in counts.items():
        if length == 0:
            payloads[(kind, length)] = [b""] * count
            continue
        size = count * length
        if offset + size > len(data):
            raise BatchFormatError(f"a batch of {n} records ends inside its kind-{kind} payloads")
        plain = _untranspose(view[offset : offset + size], length)
        payloads[(kind, length)] = [plain[i : i + length] for i in range(0, size, length)]
        offset += size
    if offset != len(data):
        raise BatchFormatError(f"{len(data) - offset} bytes after the last payload of a batch")
    cursors = dict.fromkeys(payloads, 0)
    out: list[Record] = []
    for kind, step, time_us, length in zip(kinds, steps, times, lengths):
        key = (kind, length)
        index = cursors[key]
        cursors[key] = index + 1
        out.append((kind, step, time_us, payloads[key][index]))
    return out
