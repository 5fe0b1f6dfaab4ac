"""What the flight controller says to ground stations: to one peer, to all of them, STATUSTEXT
in chunks, and refusals (DESIGN.md, "GCS link", "Framing, peers and sessions" and "Errors").

Peers: the configured outputs get telemetry for good. Any other address that sends a valid
frame becomes a peer and gets it until it has been silent for :data:`GCS_PEER_SILENCE_S` of
wall time. At most :data:`MAX_GCS_PEERS` such peers are served; while the table is full of
live peers a new address is not added (counted in ``gcs_peers_refused``), so a flood of new
ports cannot push out the ground stations already talking, and costs the broadcast nothing.
Replies to one peer (acknowledgements, parameter values) go to whoever asked, always.

Every frame sent is recorded (GCS_OUT with its destination; the broadcast address for all
peers). Refusals are always counted and ACKed where MAVLink has an ACK, but a flood of bad
input is not echoed back one STATUSTEXT per input: at most :data:`REFUSAL_TEXTS_PER_S` per
wall second, then one text saying how many more were refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.constants import STATUSTEXT_CHUNK_BYTES
from fofro_core.udp_link import Address, Link
from fofro_fc.recording import BROADCAST, Kind, Recorder, pack_address

M = mavlink
REFUSAL_TEXTS_PER_S = 5
GCS_PEER_SILENCE_S = 5.0  # wall time: a peer this long silent stops getting telemetry
MAX_GCS_PEERS = 8  # besides the configured outputs: ground stations rarely come by the dozen
_BROADCAST_ADDRESS = pack_address(BROADCAST)


class GcsOutput:
    """The ground-station link's sending side and its peers.

    Args:
        link: the GCS link (a UDP endpoint, or an offline codec in replay).
        outputs: the configured ground-station addresses; they stay peers for good.
        recorder: receives every frame sent and every STATUSTEXT as an event.
        counters: the FC's input counters; refusals count in ``"refused"``, addresses turned
            away by a full peer table in ``"gcs_peers_refused"``.
        wall: the wall time (s) of the inputs being handled, for the refusal rate limit.
        chunk_id: the id a chunked STATUSTEXT is sent with (1..65535).
    """

    def __init__(
        self,
        link: Link,
        outputs: Iterable[Address],
        recorder: Recorder,
        counters: dict[str, int],
        wall: Callable[[], float],
        chunk_id: Callable[[], int],
    ) -> None:
        self.link = link
        self.outputs = tuple(dict.fromkeys(outputs))
        self._output_set = frozenset(self.outputs)
        self.peers: dict[Address, float] = {}  # other peers → wall time last heard
        self.recorder = recorder
        self.counters = counters
        counters.setdefault("gcs_peers_refused", 0)
        self._wall = wall
        self._chunk_id = chunk_id
        self._refusal_window_wall = -math.inf
        self._refusal_texts = 0
        self._refusals_untold = 0

    def note_peer(self, addr: Address) -> None:
        """A ground station that talked to us gets telemetry from now on (see the module
        docstring)."""
        peers = self.peers
        if addr in self._output_set:
            return
        if addr in peers or len(peers) < MAX_GCS_PEERS:
            peers[addr] = self._wall()
        else:
            wall = self._wall()
            for silent in [p for p, heard in peers.items() if wall - heard > GCS_PEER_SILENCE_S]:
                del peers[silent]
            if len(peers) < MAX_GCS_PEERS:
                peers[addr] = wall
            else:
                self.counters["gcs_peers_refused"] += 1

    def live_peers(self) -> list[Address]:
        """Where a broadcast goes: the configured outputs, then the peers heard lately."""
        wall = self._wall()
        return [*self.outputs, *(p for p, heard in self.peers.items() if wall - heard <= GCS_PEER_SILENCE_S)]

    def send(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        frame = self.link.pack(msg)
        self.link.send_bytes(frame, addr)
        self.recorder.record(Kind.GCS_OUT, pack_address(addr) + frame)

    def broadcast(self, msg: mavlink.MAVLink_message) -> None:
        """To every peer: one frame (one sequence number), recorded once."""
        frame = self.link.pack(msg)
        for peer in self.live_peers():
            self.link.send_bytes(frame, peer)
        self.recorder.record(Kind.GCS_OUT, _BROADCAST_ADDRESS + frame)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to every ground station; longer texts go in chunks with an id."""
        data = text.encode("utf-8", "replace")
        size = STATUSTEXT_CHUNK_BYTES
        chunks = [data[i : i + size] for i in range(0, len(data), size)] or [b""]
        ident = 0 if len(chunks) == 1 else self._chunk_id()
        self.recorder.event({"type": "statustext", "severity": severity, "text": text})
        for seq, chunk in enumerate(chunks):
            self.broadcast(M.MAVLink_statustext_message(severity, chunk, ident, seq))

    def refusal(self, text: str) -> None:
        """Count a refusal and say why, at most REFUSAL_TEXTS_PER_S times per wall second."""
        self.counters["refused"] += 1
        wall = self._wall()
        if wall - self._refusal_window_wall >= 1.0:
            if self._refusals_untold:
                self.statustext(M.MAV_SEVERITY_WARNING, f"{self._refusals_untold} more inputs refused")
            self._refusal_window_wall, self._refusal_texts, self._refusals_untold = wall, 0, 0
        if self._refusal_texts < REFUSAL_TEXTS_PER_S:
            self._refusal_texts += 1
            self.statustext(M.MAV_SEVERITY_WARNING, text)
        else:
            self._refusals_untold += 1

    def refuse(self, what: str, exc: Exception) -> None:
        self.refusal(f"{what} refused: {exc}")
