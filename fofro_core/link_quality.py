"""Messages lost on a link, from the gaps in the senders' sequence numbers (the basis of
SYS_STATUS ``drop_rate_comm``).

Every MAVLink sender numbers its frames 0..255 per system and component, so a gap in one
sender's sequence is a frame that was lost on the way (or arrived corrupt and was dropped).
A sender is one (address, system id, component id): two programs sharing an identity from
different ports are two senders. For each frame with sequence ``s`` after ``last``:

- ``(s - last) mod 256 == 0``: a duplicate, not counted;
- ``1 ≤ d ≤ 128``: ``d - 1`` frames were lost;
- ``d > 128``: a frame that arrived late (reordered): received, and ``last`` stays.

The table of senders is bounded (the least recently heard is forgotten), so a flood of new
identities costs memory once. Losses are reported per window: :meth:`SequenceGaps.take_window`
returns the share lost since the previous call, which SYS_STATUS reports once a period.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable

MAX_SENDERS = 64
HALF_SEQUENCE = 128  # a step back of more than this is a late frame, not a gap


class SequenceGaps:
    """Received and lost frames on one link (see the module docstring)."""

    def __init__(self, max_senders: int = MAX_SENDERS) -> None:
        self.max_senders = max_senders
        self.received = 0
        self.lost = 0
        self._last: OrderedDict[Hashable, int] = OrderedDict()
        self._window_received = 0
        self._window_lost = 0

    def observe(self, sender: Hashable, seq: int) -> None:
        """A frame with sequence number ``seq`` (0..255) arrived from ``sender``."""
        last = self._last.get(sender)
        self.received += 1
        self._window_received += 1
        if last is None:
            if len(self._last) >= self.max_senders:
                self._last.popitem(last=False)
            self._last[sender] = seq
            return
        self._last.move_to_end(sender)
        step = (seq - last) % 256
        if step == 0 or step > HALF_SEQUENCE:
            return  # a duplicate, or a frame that was overtaken
        self._last[sender] = seq
        if step > 1:
            self.lost += step - 1
            self._window_lost += step - 1

    def take_window(self) -> float:
        """The share of frames lost since the last call (0 when nothing was expected), and a
        new window."""
        expected = self._window_received + self._window_lost
        share = self._window_lost / expected if expected else 0.0
        self._window_received = self._window_lost = 0
        return share
