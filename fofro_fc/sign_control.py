"""The vehicle's side of MAVLink 2 signing, on PX4's model (its ``MavlinkSignControl``).

- The key comes from ``fofro fc --signing-key`` or, without one, from the signing-state file
  (``--signing-state``); with neither, signing is off until a ground station sets a key.
- SETUP_SIGNING (which has no ACK, so each one addressed to us gets a STATUSTEXT): the first key
  may come unsigned; changing or clearing the key needs a frame signed with the current key;
  never while armed. An all-zero key clears it.
- While a key is set the FC signs every frame it sends on the GCS link and drops, and counts,
  what it receives there unsigned, badly signed or replayed, except HEARTBEAT and RADIO_STATUS,
  and MAVLink 1 (which cannot be signed). The link asks :meth:`SignControl.verify_signed` about
  each signed frame (:class:`~fofro_core.signing.SignatureCheck` judges it) and refuses MAVLink
  1 itself; the loop asks :meth:`SignControl.admits` about each unsigned message. The simulator
  link is not signed: it is a session with one peer (DESIGN.md).
- The state file (mode 0600) keeps the key, our signing clock and each stream's last timestamp,
  so a restarted FC refuses what it refused before: written at each key change, every
  :data:`SAVE_PERIOD_S` of wall time while signing is on, and at close.

Replay: the verdict on a signed frame depends on the secret, which no log holds, so the FC logs
the verdicts of each GCS datagram's signed frames (:meth:`take_verdicts`), and a replayed FC is
given them back (:meth:`use_logged_verdicts`) instead of checking. What happens to an unsigned
frame depends only on whether signing is on, which replay follows.
"""

from __future__ import annotations

import contextlib
import math

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.signing import (
    REDACTED_KEY,
    SignatureCheck,
    SigningCounters,
    SigningKeyError,
    SigningState,
    SigningStore,
    Verdict,
    advance_to_now,
    is_signed,
    sign_outgoing,
    timestamp_now,
)
from fofro_core.udp_link import Link

SAVE_PERIOD_S = 10.0
GCS_LINK_ID = 0  # our one signed link


class SignControl:
    """Signing of one GCS link.

    Args:
        packer: the link's MAVLink object; it signs what it packs while a key is set.
        key: the key to start with (``--signing-key``); None takes the stored one, if any.
        store: where the state is kept across restarts; None keeps it in memory only.
        replay: a replayed FC: verdicts come from the log, nothing is signed or stored.
    Raises:
        SigningKeyError: the state file cannot be read as one, or written (names the file).
    """

    def __init__(
        self,
        packer: mavlink.MAVLink,
        key: bytes | None = None,
        store: SigningStore | None = None,
        replay: bool = False,
    ) -> None:
        self._packer = packer
        self._store = None if replay else store
        self._replay = replay
        self.check = SignatureCheck(None)
        self.enabled = False
        self._link: Link | None = None
        stored = self._store.load() if self._store is not None else None
        start = key if key is not None else (stored.key if stored is not None else None)
        self.source = "--signing-key" if key is not None else ("state file" if start is not None else None)
        self.replaced_stored_key = key is not None and stored is not None and stored.key not in (None, key)
        self._set_key(start, stored.timestamp if stored is not None else 0)
        if stored is not None and stored.key == start and stored.streams:
            self.check.streams.update(stored.streams)
        self._verdicts: list[Verdict] = []
        self._logged: list[Verdict] | None = None
        self._last_save_wall = -math.inf
        if self._store is not None:
            try:
                self.save()  # at once: an unwritable place shows at start, not at a key change
            except OSError as exc:
                where = f"signing state file {self._store.path}"
                raise SigningKeyError(f"{where}: cannot write it: {exc.strerror or exc}") from None

    @property
    def counters(self) -> SigningCounters:
        return self.check.counters

    @property
    def store_path(self) -> str | None:
        return None if self._store is None else str(self._store.path)

    def _set_key(self, key: bytes | None, timestamp: int) -> None:
        self.check.key = key
        self.enabled = key is not None  # a plain attribute: the loop reads it per datagram
        if self._link is not None:
            self._link.accept_mavlink1 = key is None
        if not self._replay:
            sign_outgoing(self._packer, key, GCS_LINK_ID, max(timestamp, timestamp_now()))

    # -- frames in ----------------------------------------------------------------------------

    def install(self, link: Link) -> None:
        """Judge ``link``'s signed frames, and have it refuse MAVLink 1 while signing is on."""
        self._link = link
        link.verify_signature = self.verify_signed
        link.accept_mavlink1 = not self.enabled

    def verify_signed(self, frame: bytes) -> bool:
        """The link's verifier of one signed frame; the verdict is kept for the log."""
        logged = self._logged
        if logged:
            verdict = logged.pop(0)
            self.counters.count(verdict)
        else:
            verdict = self.check.verdict(frame)
        self._verdicts.append(verdict)
        return verdict.accepted

    def admits(self, msg: mavlink.MAVLink_message) -> bool:
        """Whether a message the link let through may act: while signing is on, an unsigned
        one only if it is a HEARTBEAT or RADIO_STATUS (counted either way)."""
        if not self.enabled:
            return True
        frame = msg.get_msgbuf()
        if is_signed(frame):
            return True  # a signed frame got here only by verify_signed
        return self.check.verdict(frame).accepted

    @property
    def dropped(self) -> int:
        """Frames dropped because of signing: unsigned, badly signed, replayed, MAVLink 1."""
        refused_v1 = self._link.counters.refused_mavlink1 if self._link is not None else 0
        return self.counters.dropped + refused_v1

    def take_verdicts(self) -> bytes | None:
        """The verdicts on the signed frames of the datagram just parsed, one byte each, or None
        if it had none; clears them. They are the input replay needs to judge alike."""
        verdicts = self._verdicts
        self._logged = None
        if not verdicts:
            return None
        self._verdicts = []
        return bytes(verdicts)

    def use_logged_verdicts(self, payload: bytes) -> None:
        """Replay: the logged verdicts on the next datagram's signed frames."""
        self._logged = [Verdict(v) for v in payload]

    # -- SETUP_SIGNING --------------------------------------------------------------------------

    def setup_signing(self, msg: mavlink.MAVLink_message, armed: bool) -> tuple[bool, str]:
        """Apply a SETUP_SIGNING addressed to us; (accepted, what to tell the ground station).

        It reaches here only if its frame passed :meth:`verdict`: with a key set, that means
        it was signed with that key."""
        new_key = bytes(msg.secret_key)
        clearing = not any(new_key)
        if armed:
            return False, "SETUP_SIGNING refused: armed; disarm to change signing"
        if self.enabled and not is_signed(msg.get_msgbuf()):
            return False, "SETUP_SIGNING refused: signing is on, so the change must be signed with the key"
        if clearing and not self.enabled:
            return True, "signing is off already"
        self._set_key(None if clearing else new_key, msg.initial_timestamp)
        self.source = None if clearing else "SETUP_SIGNING"
        saved = self._save_reporting()
        if clearing:
            return True, f"signing off{saved}"
        return True, f"signing on: key set by SETUP_SIGNING{saved}"

    def _save_reporting(self) -> str:
        """Save the new state; what the ground station must hear if that failed. (A replay
        cannot know that it failed: its text differs from the log's in that case alone.)"""
        if self._store is None:
            return ""
        try:
            self.save()
        except OSError as exc:
            return f", but not kept: cannot write {self._store.path}: {exc.strerror or exc}"
        return ""

    # -- housekeeping ---------------------------------------------------------------------------

    def housekeeping(self, wall_s: float) -> None:
        """Once per loop pass while signing is on: keep our clock at now (pymavlink only adds a
        tick per frame), and save the state every SAVE_PERIOD_S of wall time."""
        if self._replay:
            return
        advance_to_now(self._packer)
        if self._store is not None and wall_s - self._last_save_wall >= SAVE_PERIOD_S:
            self._last_save_wall = wall_s
            # A failure is said at the next key change or at close: the flight goes on.
            with contextlib.suppress(OSError):
                self.save(durable=False)

    def save(self, durable: bool = True) -> None:
        """Write the state file (raises OSError)."""
        if self._store is None:
            return
        state = SigningState(self.check.key, self._packer.signing.timestamp, dict(self.check.streams))
        self._store.save(state, durable=durable)

    def close(self) -> str | None:
        """Save at stop; what went wrong, if anything."""
        if self._store is None:
            return None
        try:
            self.save()
        except OSError as exc:
            return f"cannot write {self._store.path}: {exc.strerror or exc}"
        return None


def replay_start_key(signing_on: bool) -> bytes | None:
    """The key a replayed FC starts with: a stand-in, since only whether there was one matters."""
    return REDACTED_KEY if signing_on else None
