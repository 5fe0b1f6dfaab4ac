"""When the lockstep simulator resends a state, and whether it sends each state twice.

In lockstep a lost datagram stalls both sides until the sim resends, so the cost of a loss is
the resend timeout. The arithmetic (issue 7): one round trip (state out, answer back) takes
r ≈ 0.1 ms at 8× real time; with a loss probability p per datagram and direction a round
fails with P = 1 - (1 - p)², 19 % at p = 10 %, and each failure costs the timeout T, so a step
takes about r + T·P/(1 - P). Keeping 70 % of the lossless rate at p = 10 % needs
T ≤ 0.43·r/0.23 ≈ 1.8·r: a fixed 20 ms timeout (or even 1 ms) cannot, a timeout that follows
the round trip can come close, and sending every state twice turns P = 19 % into about 4 %
(the FC answers each copy: the first steps, the second is answered again without a step).

- :class:`ResendTimer`: the timeout that wastes the least time per round, from what the last
  :data:`RTT_WINDOW` clean rounds and the losses among them showed. Waiting T costs T in a
  round that lost a datagram (share p); resending at T in a round whose answer is merely
  slower than T wastes a spurious resend, which costs both sides an extra wake-up, send and
  answer, about one median round trip of work on a shared core (:data:`SPURIOUS_COST`). So T
  minimises ``p·T + (1 - p)·P(RTT > T)·w`` over the measured round trips (each candidate a
  :data:`MARGIN` above one of them), floored at :data:`FLOOR_S` and capped at
  :data:`CEILING_S`: with no loss it waits out the slowest round seen, and the more rounds
  are lost, the closer it comes to the median. (Measured on a loaded 2-core machine: a fixed
  multiple of the median drew a spurious resend at 5-10 % of the rounds, and both sides spent
  up to 40 % more CPU per step than with a fixed 20 ms; a timeout above the tail alone
  recovered that but halved the factor under 10 % loss.) The sample is unbiased: a round
  answered without a resend counts with its time from the first send, and so does a resent
  one whose first answer turns out to have been on its way (more answers to the same state
  follow than its resends alone could bring, copies × resends: the first send was answered
  too, and the resend was spurious); a round that really lost a datagram counts as a loss.
  (Sampling unresent rounds only, Karn's rule, cuts the distribution off at the timeout
  itself, which then creeps down to the floor: a doubling sim, whose resends bring two
  answers each, did that while only a second answer counted.) Consecutive resends of one state back
  off exponentially up to :data:`CEILING_S`, so a dead FC costs 50 datagrams a second, not
  thousands. A fixed timeout can be configured instead. Until the first estimate every lost
  datagram costs the ceiling, 20 ms (at 10 % loss each way, 80 rounds of 0.15 ms took
  0.3 s), so the first estimate comes after :data:`FIRST_WINDOW` clean rounds, each later
  one after a full window.
- :class:`Duplication`: "on" sends every state twice, "off" once, "auto" twice only while the
  measured round loss (copies sent that got no answer, over a window of states) is above
  :data:`AUTO_ON_LOSS`, once again when it falls below :data:`AUTO_OFF_LOSS`: doubling costs
  an extra send and an extra answer per step, worth it only when rounds fail often.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SPURIOUS_COST = 1.0  # what a spurious resend wastes, in median round trips
MARGIN = 1.1  # a candidate timeout lies this far above the measured round trip it waits for
FLOOR_S = 0.0003
CEILING_S = 0.020  # also the timeout before the first round trips are measured
RTT_WINDOW = 64  # clean rounds per update of the timeout
FIRST_WINDOW = 8  # clean rounds before the first update
DUPLICATION_MODES = ("auto", "on", "off")
AUTO_WINDOW = 128  # states per loss estimate: at 10 % loss each way it is ±4 % after 128
AUTO_ON_LOSS = 0.06  # the round loss above which "auto" doubles the states
AUTO_OFF_LOSS = 0.02  # ... and below which it stops


class ResendTimer:
    """The lockstep resend timeout (see the module docstring).

    Args:
        fixed_s: a fixed timeout in seconds, or None to follow the rounds.
    """

    def __init__(self, fixed_s: float | None = None) -> None:
        if fixed_s is not None and not fixed_s > 0.0:
            raise ValueError(f"resend timeout {fixed_s!r} s is not positive")
        self.fixed_s = fixed_s
        self.base_s = fixed_s if fixed_s is not None else CEILING_S
        self.median_rtt_s: float | None = None
        self.max_rtt_s: float | None = None
        self.round_loss: float | None = None
        self._samples: list[float] = []
        self._losses = 0

    def timeout_s(self, attempt: int) -> float:
        """The wait before resend number ``attempt + 1`` of one state (attempt 0: first send)."""
        ceiling_s = max(CEILING_S, self.base_s)
        if attempt == 0:
            return self.base_s
        # Doubling reaches any ceiling well before 64 attempts; beyond, 2.0**attempt overflows
        # once a simulator has waited long enough for an FC that is gone.
        return min(self.base_s * (2.0 ** min(attempt, 64)), ceiling_s)

    def record(self, rtt_s: float) -> None:
        """A clean round: from the first send of a state to the answer that stepped it, for a
        round that lost nothing (see the module docstring)."""
        samples = self._samples
        samples.append(rtt_s)
        n = len(samples)
        if n >= RTT_WINDOW or (n >= FIRST_WINDOW and self.median_rtt_s is None):
            samples.sort()
            self.median_rtt_s, self.max_rtt_s = samples[n // 2], samples[-1]
            self.round_loss = self._losses / (self._losses + n)
            if self.fixed_s is None:
                self.base_s = min(CEILING_S, max(FLOOR_S, best_timeout(samples, self.round_loss)))
            samples.clear()
            self._losses = 0

    def record_loss(self) -> None:
        """A round that lost a datagram (it was resent, and no second answer showed that the
        first one was merely slow)."""
        self._losses += 1


def best_timeout(sorted_rtts: list[float], loss: float) -> float:
    """The timeout minimising ``loss·T + (1 - loss)·P(RTT > T)·w`` (module docstring) over
    candidates :data:`MARGIN` above each of ``sorted_rtts`` (ascending), with the empirical
    distribution of those round trips and ``w`` = :data:`SPURIOUS_COST` median round trips."""
    n = len(sorted_rtts)
    spurious = SPURIOUS_COST * sorted_rtts[n // 2]
    best, best_cost = sorted_rtts[-1] * MARGIN, math.inf
    for i, rtt in enumerate(sorted_rtts):
        timeout = rtt * MARGIN
        cost = loss * timeout + (1.0 - loss) * (n - 1 - i) / n * spurious
        if cost < best_cost:
            best, best_cost = timeout, cost
    return best


@dataclass
class Duplication:
    """How many copies of each state to send (see the module docstring).

    Args:
        mode: "auto", "on" or "off".
    """

    mode: str = "auto"
    copies: int = 1
    round_loss: float | None = None  # the last window's estimate

    def __post_init__(self) -> None:
        if self.mode not in DUPLICATION_MODES:
            raise ValueError(f"duplication mode {self.mode!r} is not one of {', '.join(DUPLICATION_MODES)}")
        self.copies = 2 if self.mode == "on" else 1
        self._states = 0
        self._sent = 0
        self._answers = 0

    def count(self, copies_sent: int, answers: int) -> None:
        """One state done: how many copies of it were sent and how many answers came."""
        self._states += 1
        self._sent += copies_sent
        self._answers += answers
        if self._states < AUTO_WINDOW:
            return
        self.round_loss = max(0.0, 1.0 - self._answers / self._sent)
        self._states = self._sent = self._answers = 0
        if self.mode == "auto":
            if self.round_loss > AUTO_ON_LOSS:
                self.copies = 2
            elif self.round_loss < AUTO_OFF_LOSS:
                self.copies = 1
