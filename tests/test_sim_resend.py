"""The lockstep resend policy (sim_bridge.resend): timeout from the median round trip, backoff,
and when states are doubled."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_bridge.resend import (
    AUTO_OFF_LOSS,
    AUTO_ON_LOSS,
    AUTO_WINDOW,
    CEILING_S,
    FIRST_WINDOW,
    FLOOR_S,
    MARGIN,
    RTT_WINDOW,
    SPURIOUS_COST,
    Duplication,
    ResendTimer,
    best_timeout,
)


def _brute_force(rtts: list[float], loss: float) -> float:
    """The least expected waste over the candidate timeouts, each cost counted from scratch."""
    median = sorted(rtts)[len(rtts) // 2]
    costs = []
    for x in rtts:
        late = sum(r > x for r in rtts) / len(rtts)
        costs.append(loss * MARGIN * x + (1.0 - loss) * late * SPURIOUS_COST * median)
    return min(costs)


def _cost(rtts: list[float], loss: float, timeout: float) -> float:
    median = sorted(rtts)[len(rtts) // 2]
    waited_for = timeout / MARGIN * (1.0 + 1e-12)  # the round trip it waits for, less rounding
    late = sum(r > waited_for for r in rtts) / len(rtts)
    return loss * timeout + (1.0 - loss) * late * SPURIOUS_COST * median


@given(st.lists(st.floats(1e-5, 0.05), min_size=RTT_WINDOW, max_size=RTT_WINDOW), st.floats(0.0, 0.6))
def test_the_timeout_wastes_the_least_expected_time(rtts: list[float], loss: float) -> None:
    timeout = best_timeout(sorted(rtts), loss)
    assert _cost(rtts, loss, timeout) == pytest.approx(_brute_force(rtts, loss), rel=1e-9, abs=1e-15)


def test_without_loss_it_waits_out_the_slowest_round_and_under_loss_comes_closer() -> None:
    """One round in ten takes 2 ms (the FC busy, or off a loaded core), the rest 0.1 ms."""
    rtts = sorted(0.002 if i % 10 == 0 else 0.0001 for i in range(RTT_WINDOW))
    assert best_timeout(rtts, 0.0) == pytest.approx(MARGIN * 0.002)
    # At 10 % loss each way 19 % of rounds lose a datagram: waiting 2 ms for each of them
    # costs more than the spurious resends at the slow 10 %.
    assert best_timeout(rtts, 0.19) == pytest.approx(MARGIN * 0.0001)


def test_the_first_estimate_comes_after_a_few_clean_rounds() -> None:
    """Until the first estimate every loss costs the 20 ms ceiling: when it took a full window
    of 64 clean rounds, a lockstep run at 10 % loss each way spent its first 0.3 s on about
    80 steps (a bench window that began at arming lost 7 % of its real-time factor)."""
    timer = ResendTimer()
    assert timer.timeout_s(0) == CEILING_S  # nothing measured yet
    timer.record_loss()
    timer.record_loss()
    for _ in range(FIRST_WINDOW - 1):
        timer.record(0.0005)
    assert timer.timeout_s(0) == CEILING_S
    timer.record(0.0005)
    assert timer.round_loss == pytest.approx(2 / (2 + FIRST_WINDOW))
    assert timer.median_rtt_s == 0.0005
    assert timer.timeout_s(0) == pytest.approx(MARGIN * 0.0005)


def test_the_timer_updates_from_a_window_of_clean_rounds_and_its_losses() -> None:
    timer = ResendTimer()
    for _ in range(FIRST_WINDOW):
        timer.record(0.001)  # the first, quick estimate
    assert timer.timeout_s(0) == pytest.approx(MARGIN * 0.001)
    rtts = [0.002 if i % 10 == 0 else 0.0005 for i in range(RTT_WINDOW)]
    for _ in range(16):
        timer.record_loss()
    for r in rtts[:-1]:
        timer.record(r)
    assert timer.timeout_s(0) == pytest.approx(MARGIN * 0.001)  # the window is not full yet
    timer.record(rtts[-1])
    assert timer.round_loss == pytest.approx(16 / (16 + RTT_WINDOW))
    assert (timer.median_rtt_s, timer.max_rtt_s) == (0.0005, 0.002)
    assert timer.timeout_s(0) == pytest.approx(best_timeout(sorted(rtts), 16 / 80)) == MARGIN * 0.0005
    for r in rtts:  # a window without loss: wait out the slowest
        timer.record(r)
    assert timer.timeout_s(0) == pytest.approx(MARGIN * 0.002)


def test_the_timeout_stays_within_floor_and_ceiling() -> None:
    for rtt, expected in ((1e-6, FLOOR_S), (0.5, CEILING_S)):
        timer = ResendTimer()
        for _ in range(RTT_WINDOW):
            timer.record(rtt)
        assert timer.timeout_s(0) == expected


@given(st.floats(FLOOR_S, CEILING_S), st.integers(1, 40))
def test_backoff_doubles_up_to_the_ceiling(base: float, attempt: int) -> None:
    timer = ResendTimer()
    timer.base_s = base
    assert timer.timeout_s(attempt) == pytest.approx(min(base * 2**attempt, CEILING_S))
    assert timer.timeout_s(attempt) >= timer.timeout_s(attempt - 1)


@pytest.mark.parametrize("fixed_s", [None, 0.5])
def test_a_simulator_waiting_for_an_fc_that_is_gone_waits_at_the_ceiling(fixed_s: float | None) -> None:
    """Attempt numbers grow for as long as the FC is gone; 2.0**attempt used to overflow (an
    OverflowError traceback killed the sim after about a thousand resends)."""
    timer = ResendTimer(fixed_s)
    ceiling = max(CEILING_S, timer.base_s)
    assert [timer.timeout_s(n) for n in (100, 1100, 10**6)] == [ceiling] * 3


def test_fixed_timeout_never_adapts_and_backs_off_from_itself() -> None:
    timer = ResendTimer(fixed_s=0.5)
    for _ in range(3 * RTT_WINDOW):
        timer.record(0.0001)
    assert timer.timeout_s(0) == 0.5 and timer.timeout_s(3) == 0.5  # above the ceiling: no growth
    assert timer.median_rtt_s == 0.0001
    short = ResendTimer(fixed_s=0.001)
    assert short.timeout_s(2) == 0.004


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_bad_fixed_timeout_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="resend timeout"):
        ResendTimer(fixed_s=bad)


def _window(dup: Duplication, copies: int, answer_ratio: float) -> None:
    answered = round(AUTO_WINDOW * copies * answer_ratio)
    for i in range(AUTO_WINDOW):
        dup.count(copies, answered // AUTO_WINDOW + (1 if i < answered % AUTO_WINDOW else 0))


def test_auto_doubles_under_loss_and_stops_when_it_ends() -> None:
    dup = Duplication("auto")
    assert dup.copies == 1
    _window(dup, 1, 1.0 - (AUTO_ON_LOSS + 0.01))
    assert dup.copies == 2 and dup.round_loss == pytest.approx(AUTO_ON_LOSS + 0.01, abs=1e-3)
    # Between the thresholds nothing changes (hysteresis).
    _window(dup, 2, 1.0 - (AUTO_OFF_LOSS + AUTO_ON_LOSS) / 2)
    assert dup.copies == 2
    _window(dup, 2, 1.0 - AUTO_OFF_LOSS / 2)
    assert dup.copies == 1


@pytest.mark.parametrize("mode, copies", [("on", 2), ("off", 1)])
def test_fixed_modes_never_switch(mode: str, copies: int) -> None:
    dup = Duplication(mode)
    for ratio in (0.5, 1.0):
        _window(dup, copies, ratio)
        assert dup.copies == copies


def test_unknown_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="'twice'"):
        Duplication("twice")
