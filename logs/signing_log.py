"""What MAVLink signing did to the ground-station frames of a flight log.

A signed frame's verdict is in the log (``Kind.SIGNING`` after its GCS_IN datagram: replay
cannot check a signature, no log holds the key). Every other frame's follows from whether
signing was on, which the metadata says at start and ``signing`` events after: while it was,
unsigned frames other than HEARTBEAT and RADIO_STATUS, and MAVLink 1, were dropped.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

from fofro_core.signing import (
    ALLOWED_UNSIGNED,
    SigningCounters,
    Verdict,
    is_setup_signing,
    is_signed,
    unsigned_frame,
)
from fofro_core.udp_link import STX_V2, split_frames
from fofro_fc.recording import Kind, unpack_address
from logs.mcap_log import FlightLog, LogRecord


def frame_verdicts(log: FlightLog) -> Iterator[tuple[LogRecord, bool, list[tuple[bytes, Verdict]]]]:
    """Each GCS_IN record, whether signing was on for it, and its frames with the verdict the
    FC gave each (ACCEPTED while signing was off, but for signed frames). A datagram that is
    not whole frames has none: the FC dropped it as malformed."""
    config = log.metadata.get("config")
    on = bool(config.get("signing")) if isinstance(config, dict) else False
    records = log.records
    for i, rec in enumerate(records):
        if rec.kind == Kind.EVENT and b'"signing"' in rec.payload:
            event = json.loads(rec.payload)
            if event.get("type") == "signing":
                on = bool(event.get("on"))
        if rec.kind != Kind.GCS_IN:
            continue
        after = records[i + 1] if i + 1 < len(records) else None
        logged = iter(after.payload if after is not None and after.kind == Kind.SIGNING else b"")
        judged = []
        for frame in split_frames(unpack_address(rec.payload)[1]) or ():
            if is_signed(frame):
                verdict = Verdict(next(logged, Verdict.BAD_SIGNATURE))
            elif not on:
                verdict = Verdict.ACCEPTED
            elif frame[0] != STX_V2:
                verdict = Verdict.MAVLINK1
            else:
                msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
                verdict = Verdict.EXEMPT if msg_id in ALLOWED_UNSIGNED else Verdict.UNSIGNED
            judged.append((frame, verdict))
        yield rec, on, judged


def signing_counters(log: FlightLog) -> SigningCounters | None:
    """The FC's signing counters over the whole log, or None if signing was never on and no
    signed frame came."""
    counters, seen = SigningCounters(), False
    for _, on, judged in frame_verdicts(log):
        seen = seen or on
        for frame, verdict in judged:
            if on or is_signed(frame):  # with signing off, an unsigned frame is no decision
                seen = True
                counters.count(verdict)
    config = log.metadata.get("config")
    seen = seen or (isinstance(config, dict) and bool(config.get("signing")))
    return counters if seen else None


def unsigned_commands(log: FlightLog) -> Iterator[tuple[LogRecord, bytes]]:
    """Each GCS_IN record with its datagram as an FC without signing must get it to act as
    the logged FC did: the frames that FC acted on, signatures taken off, and neither what it
    dropped nor SETUP_SIGNING (signing stays off). A log of a flight without signing gives
    its datagrams back as they are."""
    for rec, _, judged in frame_verdicts(log):
        datagram = unpack_address(rec.payload)[1]
        if not judged or all(v is Verdict.ACCEPTED and not is_signed(f) for f, v in judged):
            yield rec, datagram
            continue
        kept = (unsigned_frame(f) for f, v in judged if v.accepted and not is_setup_signing(f))
        yield rec, b"".join(kept)
