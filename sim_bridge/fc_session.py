"""The sim's end of the session with one FC (DESIGN.md, "Framing, peers and sessions"; the
contract is :mod:`fofro_core.sim_link`).

- Peer: the sim binds to the address of the first valid MAVLink 2 frame from system 1 and
  answers only that address. Frames from any other address are counted (``intruders``) and
  ignored while the FC is alive, that is while it has sent a valid frame within
  :data:`PEER_ALIVE_S` of wall time; after that the next peer takes over (``peer_changes``),
  so a restarted FC is served again.
- Session: each run of the sim is one session, its number drawn at start and sent in every
  ODOMETRY's ``reset_counter``.
- Answers: one that names the pending state steps the plant; one that names an earlier state
  of the session (a duplicate, or the answer to a state's second copy) is counted as a
  ``duplicate``, one that names a state never sent as ``stale``; neither ever steps.
- Counters report: :meth:`FcSession.counters_report` packs the link counters as NAMED_VALUE_INT
  frames (:data:`~fofro_core.sim_link.SIM_COUNTER_NAMES`), which the server sends once every
  :data:`COUNTERS_PERIOD_S` of wall time and at the end.
"""

from __future__ import annotations

import math
import random
import time
from dataclasses import asdict, dataclass

from pymavlink.dialects.v20 import common as mavlink2

from fofro_core.sim_link import SESSION_MAX, SESSION_MIN, SIM_COUNTER_NAMES

Address = tuple[str, int]
# The FC is alive while it has sent a valid frame within this much wall time. It answers every
# state and says hello every 0.5 s while it gets none, so 1 s of silence means it is gone.
PEER_ALIVE_S = 1.0
COUNTERS_PERIOD_S = 1.0  # counters to the FC, wall time
_INT32_MAX = 0x7FFFFFFF


@dataclass
class SimLinkCounters:
    """What happened on the link. Steps are integration steps of the plant.

    Attributes:
        steps: plant steps integrated.
        resends: lockstep ODOMETRY resent after a timeout.
        doubled: states sent twice (see :class:`~sim_bridge.resend.Duplication`).
        late: paced steps integrated with the held command because no answer came in time.
        overruns: paced steps that started more than one period late (the clock re-anchors).
        duplicates: HIL_ACTUATOR_CONTROLS answering an earlier state (never a step).
        stale: HIL_ACTUATOR_CONTROLS whose time_usec is no state this session sent.
        refused: rotor commands that were NaN, infinite or negative (applied as 0).
        saturated: rotor commands above 1 (applied as Ω_max).
        malformed: frames that are not MAVLink 2 or fail to decode (bad CRC, truncated,
            unknown incompat flags, signed: the sim link has no signing, MAVLink 1).
        unknown: well-formed frames with a message id outside the common dialect.
        foreign: valid messages from a system other than the vehicle's.
        intruders: valid frames from system 1 at another address than the live FC's.
        peer_changes: times a new FC took over after the previous one went silent.
        socket_errors: OSErrors from send or receive.
    """

    steps: int = 0
    resends: int = 0
    doubled: int = 0
    late: int = 0
    overruns: int = 0
    duplicates: int = 0
    stale: int = 0
    refused: int = 0
    saturated: int = 0
    malformed: int = 0
    unknown: int = 0
    foreign: int = 0
    intruders: int = 0
    peer_changes: int = 0
    socket_errors: int = 0


class FcSession:
    """Which peer is the FC, and the session's number (see the module docstring).

    Args:
        counters: the link counters (intruders and peer changes are counted here).
        session: the session number, or None to draw one.
    """

    def __init__(self, counters: SimLinkCounters, session: int | None = None) -> None:
        if session is None:
            session = random.SystemRandom().randint(SESSION_MIN, SESSION_MAX)
        elif not SESSION_MIN <= session <= SESSION_MAX:
            raise ValueError(f"session {session!r} is not in {SESSION_MIN}..{SESSION_MAX}")
        self.session = session
        self.counters = counters
        self.peer: Address | None = None
        self._peer_heard = -math.inf  # perf_counter of the FC's last valid frame
        self._answers = 0  # answers to the pending or an earlier state since the last step
        self._duplicate_usec = -1  # the state the last duplicate answer named
        self._duplicate_run = 0  # ... and how many duplicates in a row named it

    def admit(self, addr: Address) -> bool:
        """A valid frame from system 1 came from ``addr``: is it the FC this session serves?"""
        now = time.perf_counter()
        if addr != self.peer:
            if self.peer is not None and now - self._peer_heard <= PEER_ALIVE_S:
                self.counters.intruders += 1
                return False
            if self.peer is not None:
                self.counters.peer_changes += 1
            self.peer = addr
        self._peer_heard = now
        return True

    def answers_pending(self, time_usec: int, pending_usec: int, dt_us: int) -> bool:
        """Whether an answer naming ``time_usec`` answers the pending state; counts the rest."""
        if time_usec == pending_usec:
            self._answers += 1
            return True
        if time_usec < pending_usec and time_usec % dt_us == 0:
            self._answers += 1
            self.counters.duplicates += 1
            if time_usec != self._duplicate_usec:
                self._duplicate_usec, self._duplicate_run = time_usec, 0
            self._duplicate_run += 1
        else:
            self.counters.stale += 1
        return False

    def duplicates_of(self, time_usec: int) -> int:
        """Duplicate answers naming ``time_usec`` since a duplicate last named another state."""
        return self._duplicate_run if time_usec == self._duplicate_usec else 0

    def take_answers(self) -> int:
        """Answers (to the pending state or an earlier one) since the last call."""
        answers, self._answers = self._answers, 0
        return answers

    def counters_report(self, mav: mavlink2.MAVLink, time_usec: int) -> bytes:
        """The counters as NAMED_VALUE_INT frames packed by ``mav``, in one datagram."""
        time_ms = (time_usec // 1000) & 0xFFFFFFFF
        values = asdict(self.counters)
        frames = []
        for counter, name in SIM_COUNTER_NAMES.items():
            value = min(values[counter], _INT32_MAX)
            frames.append(mavlink2.MAVLink_named_value_int_message(time_ms, name.encode(), value).pack(mav))
            mav.seq = (mav.seq + 1) % 256  # pymavlink only counts in send()
        return b"".join(frames)
