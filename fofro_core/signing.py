"""MAVLink 2 message signing (mavlink.io "Message Signing"), on PX4's model, around pymavlink.

pymavlink computes and checks the signature itself (SHA-256 over the secret key and the frame,
cut to 48 bits) and signs what it packs once ``MAVLink.signing`` holds a key. This module adds
what a vehicle needs around that:

- key files (:func:`read_key_file`): the 32-byte secret as 64 hexadecimal characters;
- a receiver (:class:`SignatureCheck`) that decides what happens to each incoming frame and
  counts it. It checks the signature *before* it records the stream's timestamp: pymavlink's
  own ``check_signature`` records the timestamp first, so one frame with a wrong key and a
  timestamp in the future would lock the real sender out until its clock caught up;
- the signing state a vehicle keeps across restarts (:class:`SigningStore`): key, own
  timestamp and the last timestamp of each stream, in a file only its owner can read.

Timestamps count 10 µs since 2015-01-01 00:00 UTC (48 bits). A stream is one (link id,
system id, component id) of a sender; a frame whose timestamp is not newer than its stream's
last one is a replay. A stream we have not heard yet may start at most one minute behind our
own clock, as the specification says.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.mavlink_ext import MESSAGE_CLASSES
from fofro_core.udp_link import split_frames

KEY_BYTES = 32
EPOCH_2015_UNIX_S = 1_420_070_400
TICKS_PER_S = 100_000  # one timestamp tick is 10 µs
TIMESTAMP_MAX = (1 << 48) - 1
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S  # a new stream may start one minute behind us
MAX_STREAMS = 256  # only key holders create streams; the bound keeps even them finite
# PX4 accepts these unsigned while signing is on: radios inject RADIO_STATUS, and a ground
# station must see the vehicle's heartbeat before it can set it up.
ALLOWED_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
_MAX_KEY_FILE_BYTES = 4096
_SIGNATURE_BLOCK = 13  # link id (1), timestamp (6), signature (6)
_SETUP_SIGNING = mavlink.MAVLink_setup_signing_message.unpacker  # wire order: timestamp, ids, key
_SETUP_SIGNING_CRC_EXTRA = mavlink.MAVLink_setup_signing_message.crc_extra
_SETUP_SIGNING_ID = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING.to_bytes(3, "little")  # 24-bit msgid


class SigningKeyError(ValueError):
    """A key file or signing-state file that cannot be used; the message names the file."""


def read_key_file(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret of a key file holding 64 hexadecimal characters (surrounding white
    space allowed). Raises :class:`SigningKeyError` naming the file and what is wrong."""
    text = _read_small_text(Path(path), "signing key file")
    return parse_key(text.strip(), f"signing key file {path}")


def parse_key(text: str, where: str) -> bytes:
    """64 hexadecimal characters → 32 bytes; ``where`` names the source in the error."""
    if len(text) != 2 * KEY_BYTES:
        raise SigningKeyError(
            f"{where}: holds {len(text)} characters; a key is {2 * KEY_BYTES} hexadecimal characters"
        )
    bad = next((i for i, ch in enumerate(text) if ch not in "0123456789abcdefABCDEF"), None)
    if bad is not None:
        raise SigningKeyError(f"{where}: character {text[bad]!r} at position {bad + 1} is not hexadecimal")
    key = bytes.fromhex(text)
    if not any(key):
        raise SigningKeyError(f"{where}: the all-zero key is MAVLink's 'signing off', not a key")
    return key


def _read_small_text(path: Path, what: str) -> str:
    try:
        with path.open("rb") as f:
            data = f.read(_MAX_KEY_FILE_BYTES + 1)
    except FileNotFoundError:
        raise SigningKeyError(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise SigningKeyError(f"{what} {path}: is a directory") from None
    except OSError as exc:
        raise SigningKeyError(f"{what} {path}: cannot read it: {exc.strerror or exc}") from None
    if len(data) > _MAX_KEY_FILE_BYTES:
        raise SigningKeyError(f"{what} {path}: larger than {_MAX_KEY_FILE_BYTES} bytes, not a {what}")
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise SigningKeyError(f"{what} {path}: byte {exc.start + 1} is not ASCII text") from None


def timestamp_now(unix_time_s: float | None = None) -> int:
    """The signing clock (10 µs ticks since 2015-01-01 UTC) at ``unix_time_s`` (default: now)."""
    now = time.time() if unix_time_s is None else unix_time_s
    return min(TIMESTAMP_MAX, max(0, int((now - EPOCH_2015_UNIX_S) * TICKS_PER_S)))


def sign_outgoing(mav: mavlink.MAVLink, key: bytes | None, link_id: int, timestamp: int) -> None:
    """Make ``mav`` sign everything it packs with ``key`` (None: stop signing), starting at
    ``timestamp``. pymavlink adds one tick per signed frame."""
    signing = mav.signing
    signing.secret_key = key
    signing.sign_outgoing = key is not None
    signing.link_id = link_id
    signing.timestamp = max(signing.timestamp, timestamp) if key is not None else 0


def advance_to_now(mav: mavlink.MAVLink) -> None:
    """Bring a signer's clock up to now. pymavlink only adds a tick per frame, so a quiet sender
    falls behind real time, and a receiver that meets it as a new stream (after a restart)
    would take it for a replay once it is a minute behind."""
    mav.signing.timestamp = max(mav.signing.timestamp, timestamp_now())


class Verdict(IntEnum):
    """What the receiver does with one incoming frame."""

    ACCEPTED = 0  # signed with our key and newer than its stream; or signing is off and unsigned
    EXEMPT = 1  # HEARTBEAT or RADIO_STATUS while signing is on: accepted unverified
    UNSIGNED = 2  # dropped: no signature while signing is on
    BAD_SIGNATURE = 3  # dropped: signed, but not with our key (or we have none)
    REPLAYED = 4  # dropped: timestamp not newer than its stream's (or a stale new stream)
    MAVLINK1 = 5  # dropped while signing is on: MAVLink 1 cannot be signed

    @property
    def accepted(self) -> bool:
        return self <= Verdict.EXEMPT


Stream = tuple[int, int, int]  # link id, system id, component id
_COUNTER_OF = {verdict: verdict.name.lower() for verdict in Verdict}  # SigningCounters field


@dataclass
class SigningCounters:
    """Frames by verdict since start (dropped ones are the last four)."""

    accepted: int = 0
    exempt: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    mavlink1: int = 0

    @property
    def dropped(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.mavlink1

    def count(self, verdict: Verdict) -> None:
        field = _COUNTER_OF[verdict]
        setattr(self, field, getattr(self, field) + 1)


class SignatureCheck:
    """The receiving side of signing for one link: verdicts, stream timestamps, counters.

    Args:
        key: the shared secret, or None while signing is off: then unsigned frames and
            MAVLink 1 pass, and a signed frame passes only if it is a SETUP_SIGNING signed
            with the key it carries (a ground station that turned signing on before it told
            the vehicle), since there is nothing else to check it against.
        clock: our signing clock (10 µs ticks), for the new-stream window.
    """

    def __init__(self, key: bytes | None, clock: Callable[[], int] = timestamp_now) -> None:
        # pymavlink's check is used for the signature alone: with an empty stream table and
        # a zero clock it never refuses on time, and whatever it records is thrown away.
        self._checker = mavlink.MAVLink(None)
        self._clock = clock
        self.streams: OrderedDict[Stream, int] = OrderedDict()
        self._key: bytes | None = None
        self.key = key
        self.counters = SigningCounters()

    @property
    def key(self) -> bytes | None:
        return self._key

    @key.setter
    def key(self, key: bytes | None) -> None:
        if key is not None and len(key) != KEY_BYTES:
            raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
        if key != self._key:
            self.streams.clear()  # timestamps signed with another key mean nothing now
        self._key = key

    def verdict(self, frame: bytes | bytearray) -> Verdict:
        """Decide on one whole frame (its CRC already checked) and count it; the stream's
        timestamp advances only for a frame whose signature verifies."""
        verdict = self._judge(frame)
        self.counters.count(verdict)
        return verdict

    def _judge(self, frame: bytes | bytearray) -> Verdict:
        key = self._key
        if frame[0] != mavlink.PROTOCOL_MARKER_V2:
            return Verdict.ACCEPTED if key is None else Verdict.MAVLINK1
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        fallback = Verdict.EXEMPT if msg_id in ALLOWED_UNSIGNED else None
        if not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED:
            return Verdict.ACCEPTED if key is None else fallback or Verdict.UNSIGNED
        if key is None:
            own = _carried_key(frame) if msg_id == mavlink.MAVLINK_MSG_ID_SETUP_SIGNING else None
            if own is not None and self._signature_matches(frame, own):
                return Verdict.ACCEPTED
            # Nothing to check it against, and a signed frame must verify (DESIGN.md,
            # "Framing"): a signed HEARTBEAT too, which is exempt only from being signed.
            return Verdict.BAD_SIGNATURE
        link_id, stamp = signature_of(frame)
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if (stamp <= last) if last is not None else (stamp + NEW_STREAM_WINDOW_TICKS < self._clock()):
            return fallback or Verdict.REPLAYED
        if not self._signature_matches(frame, key):
            return fallback or Verdict.BAD_SIGNATURE
        # Only now, with the signature verified, does the stream's clock move.
        self.streams[stream] = stamp
        self.streams.move_to_end(stream)
        if len(self.streams) > MAX_STREAMS:
            self.streams.popitem(last=False)
        return Verdict.ACCEPTED

    def _signature_matches(self, frame: bytes | bytearray, key: bytes) -> bool:
        signing = self._checker.signing
        signing.secret_key = key
        signing.stream_timestamps.clear()
        signing.timestamp = 0
        try:
            return self._checker.check_signature(bytearray(frame), frame[5], frame[6])
        finally:
            signing.stream_timestamps.clear()
            signing.timestamp = 0


def _carried_key(frame: bytes | bytearray) -> bytes | None:
    """The secret key a signed SETUP_SIGNING frame carries (None if it is all zero)."""
    payload = bytes(frame[10 : 10 + frame[1]]).ljust(_SETUP_SIGNING.size, b"\x00")
    key = bytes(_SETUP_SIGNING.unpack_from(payload)[3:])
    return key if any(key) else None


def signature_of(frame: bytes | bytearray) -> tuple[int, int]:
    """(link id, timestamp) of a signed MAVLink 2 frame."""
    block = frame[-_SIGNATURE_BLOCK:]
    return block[0], int.from_bytes(block[1:7], "little")


def is_signed(frame: bytes | bytearray) -> bool:
    return frame[0] == mavlink.PROTOCOL_MARKER_V2 and bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED)


def is_setup_signing(frame: bytes | bytearray) -> bool:
    return frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[7:10] == _SETUP_SIGNING_ID


# What a log keeps of a SETUP_SIGNING's key: whether there was one, never the secret itself.
REDACTED_KEY = b"\xff" * KEY_BYTES


def redact_secrets(datagram: bytes) -> bytes:
    """``datagram`` with the secret key of each SETUP_SIGNING frame replaced by
    :data:`REDACTED_KEY` (an all-zero key, which means "signing off", stays as it is) and the
    CRC made good again, so the frame still decodes; a signature it carried no longer
    verifies, which is why the log keeps the verdicts beside the frames. Anything that does
    not cut into frames is returned as it is."""
    if _SETUP_SIGNING_ID not in datagram:  # its message id, as a frame holds it: the fast path
        return datagram
    frames = split_frames(datagram)
    if frames is None or not any(is_setup_signing(f) for f in frames):
        return datagram
    return b"".join(_redacted(f) if is_setup_signing(f) else f for f in frames)


def _redacted(frame: bytes) -> bytes:
    signed = is_signed(frame)
    payload = bytearray(frame[10 : 10 + frame[1]].ljust(_SETUP_SIGNING.size, b"\x00"))
    if any(payload[10:]):
        payload[10:] = REDACTED_KEY
    body = bytes(payload).rstrip(b"\x00") or b"\x00"  # MAVLink 2 drops trailing zeros
    header = bytes((frame[0], len(body))) + frame[2:10]
    tail = frame[-_SIGNATURE_BLOCK:] if signed else b""
    return header + body + _crc(header, body, _SETUP_SIGNING_CRC_EXTRA) + tail


def unsigned_frame(frame: bytes) -> bytes:
    """The frame a sender without signing would have sent: signed flag cleared, signature
    block dropped, CRC recomputed (the CRC covers the flags). Replay compares the vehicle's
    signed output by this, since it cannot sign without the key."""
    if not is_signed(frame):
        return frame
    header = bytes((frame[0], frame[1], frame[2] & ~mavlink.MAVLINK_IFLAG_SIGNED)) + frame[3:10]
    body = frame[10 : 10 + frame[1]]
    message = MESSAGE_CLASSES.get(_msg_id(frame))  # any the vehicle sends, CURRENT_MODE too
    if message is None:
        return frame
    return header + body + _crc(header, body, message.crc_extra)


def _crc(header: bytes, body: bytes, crc_extra: int) -> bytes:
    return mavlink.x25crc(header[1:] + body + bytes((crc_extra,))).crc.to_bytes(2, "little")


def _msg_id(frame: bytes) -> int:
    if frame[0] != mavlink.PROTOCOL_MARKER_V2:
        return frame[5]
    return frame[7] | frame[8] << 8 | frame[9] << 16


@dataclass
class SigningState:
    """What a vehicle keeps across restarts: the key (None: signing off), its own signing
    clock, and the last timestamp of each stream it accepted."""

    key: bytes | None = None
    timestamp: int = 0
    streams: dict[Stream, int] | None = None


class SigningStore:
    """A signing-state file: JSON, mode 0600, replaced atomically (write, rename), so a crash
    leaves the old state or the new one, never half of either."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> SigningState | None:
        """The stored state, or None if there is no file yet. Raises SigningKeyError naming
        the file if it exists but cannot be read as one."""
        if not self.path.exists():
            return None
        text = _read_small_text(self.path, "signing state file")
        where = f"signing state file {self.path}"
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SigningKeyError(f"{where}: not JSON ({exc.msg}, line {exc.lineno})") from None
        try:
            key = None if data["key"] is None else parse_key(str(data["key"]), where)
            timestamp = int(data["timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in data.get("streams", [])}
        except SigningKeyError:
            raise
        except (KeyError, TypeError, ValueError):
            raise SigningKeyError(
                f"{where}: expected {{'key': 64 hex characters or null, 'timestamp': integer, "
                "'streams': [[link, system, component, timestamp], ...]}}"
            ) from None
        if not 0 <= timestamp <= TIMESTAMP_MAX:
            raise SigningKeyError(f"{where}: timestamp {timestamp} is outside 0..2^48-1")
        return SigningState(key, timestamp, streams)

    def save(self, state: SigningState, durable: bool = True) -> None:
        """Write ``state``; raises OSError if the directory is not writable. ``durable`` waits
        until the data is on disk (fsync), which can take milliseconds: a periodic save from
        the flight loop skips the wait, which only a power cut (not a crash of the process)
        could make it regret."""
        data = {
            "key": state.key.hex() if state.key is not None else None,
            "timestamp": state.timestamp,
            "streams": [[*stream, stamp] for stream, stamp in (state.streams or {}).items()],
        }
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(data, f)
                f.write("\n")
                f.flush()
                if durable:
                    os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise
