"""The simulator link's session contract, shared by the sim and the FC (DESIGN.md, "Framing,
peers and sessions").

- **Session**: every run of the sim is one session. ODOMETRY's ``reset_counter`` names it: the
  sim draws a number in 1..255 at start and sends it with every state (MAVLink: the counter
  changes when the estimate resets, and a new simulation resets everything). A state with
  another number than the last one's starts a new session on the FC: a disarmed vehicle at
  the new state, whatever its time. Two sessions draw the same number once in 255; the FC
  then still sees the new session by its time going back after the link was lost.
- **Time within a session** moves forward by whole steps; a state at most
  :data:`MAX_STATE_LEAD_US` ahead of the last one is a step (a paced sim skips the states the
  FC missed), a state further ahead is refused and never moves the FC's clock, a state behind
  it is late (a reordered or duplicated datagram) and refused too.
- **Counters report**: the sim sends its link counters to the FC once a second of wall time,
  as NAMED_VALUE_INT messages named by :data:`SIM_COUNTER_NAMES` (``value`` the counter,
  ``time_boot_ms`` the sim time), so that the FC's flight log holds them.
"""

from __future__ import annotations

SESSION_MIN, SESSION_MAX = 1, 255  # ODOMETRY.reset_counter is a uint8; 0 is no session
MAX_STATE_LEAD_US = 1_000_000  # how far ahead of the last state a state may be, µs

# sim counter → NAMED_VALUE_INT name (10 characters at most)
SIM_COUNTER_NAMES = {
    "steps": "SIM_STEPS",
    "resends": "SIM_RESEND",
    "late": "SIM_LATE",
    "duplicates": "SIM_DUPS",
    "stale": "SIM_STALE",
    "intruders": "SIM_INTRUD",
}
