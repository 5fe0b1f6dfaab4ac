"""What the flight controller tells of its links (issue 7): the share of GCS-link frames lost
(SYS_STATUS ``drop_rate_comm``, from the gaps in each sender's sequence numbers over a window
of :data:`DROP_RATE_WINDOW_S` of wall time) and the link counters it logs, its own with the
simulator's last report, as one ``link_counters`` event (``fofro log info`` shows the last).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.link_quality import SequenceGaps
from fofro_core.udp_link import Address
from fofro_fc.recording import Recorder

DROP_RATE_WINDOW_S = 1.0  # wall time
LINK_COUNTERS = ("repeated_states", "late_states", "refused_states", "time_jumps", "sim_sessions",
                 "malformed", "gcs_peers_refused")  # fmt: skip


class LinkHealth:
    """The GCS link's frame loss and the link counters' log record.

    Args:
        counters: the FC's input counters (those of :data:`LINK_COUNTERS` are logged).
        recorder: where the ``link_counters`` events go.
        wall_s: the wall time (s) the first drop-rate window starts at.
    """

    def __init__(self, counters: dict[str, int], recorder: Recorder, wall_s: float) -> None:
        self.counters = counters
        self.recorder = recorder
        self.gcs_sequence = SequenceGaps()
        self.drop_rate = 0.0  # the last full window's share of frames lost
        self._window_start_s = wall_s

    def on_gcs_message(self, addr: Address, msg: mavlink.MAVLink_message) -> None:
        """A message from a ground station: its sequence number counts towards the drop rate."""
        self.gcs_sequence.observe((addr, msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())

    def drop_rate_at(self, wall_s: float) -> float:
        """The drop rate to report at ``wall_s``: the last full window's, a new one each window."""
        if wall_s - self._window_start_s >= DROP_RATE_WINDOW_S:
            self._window_start_s = wall_s
            self.drop_rate = self.gcs_sequence.take_window()
        return self.drop_rate

    def record(self, sim_counters: dict[str, int]) -> None:
        """The simulator's last counters report and the FC's link counters, as one event."""
        c = self.counters
        self.recorder.event(
            {"type": "link_counters", "sim": dict(sim_counters), "fc": {n: c[n] for n in LINK_COUNTERS}}
        )
