"""Loss from sequence gaps (fofro_core.link_quality), against an independent count of what a
seeded lossy, duplicating, reordering channel did to a numbered stream."""

from __future__ import annotations

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fofro_core.link_quality import SequenceGaps


def _channel(n: int, loss: float, dup: float, seed: int) -> list[int]:
    """The indices of frames 0..n-1 that arrive through a lossy, duplicating channel."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        if rng.random() < loss:
            continue
        out.append(i)
        if rng.random() < dup:
            out.append(i)
    return out


@given(st.floats(0.0, 0.5), st.floats(0.0, 0.3), st.integers(0, 10_000))
def test_gaps_count_exactly_the_lost_frames(loss: float, dup: float, seed: int) -> None:
    arrived = _channel(2000, loss, dup, seed)
    gaps = SequenceGaps()
    for i in arrived:
        gaps.observe(("127.0.0.1", 14550, 255, 190), i % 256)
    # Visible losses lie between the first and the last arrival (a run of 128 or more lost in
    # a row would look like a wrap; at most 50 % loss makes one vanishingly rare).
    distinct = sorted(set(arrived))
    expected = distinct[-1] - distinct[0] + 1 - len(distinct) if distinct else 0
    assert gaps.lost == expected
    assert gaps.received == len(arrived)


def test_senders_are_counted_apart() -> None:
    gaps = SequenceGaps()
    for seq in (0, 1, 2, 5):
        gaps.observe("a", seq)
    for seq in (10, 11, 12):
        gaps.observe("b", seq)
    assert (gaps.received, gaps.lost) == (7, 2)


def test_wrap_and_reordering() -> None:
    gaps = SequenceGaps()
    for seq in (253, 254, 255, 0, 1):
        gaps.observe("a", seq)
    assert gaps.lost == 0
    for seq in (3, 2, 4):  # 2 arrives after 3: it was late, not lost
        gaps.observe("a", seq)
    assert gaps.lost == 1  # 2 counted lost when 3 came; its late arrival does not undo it
    assert gaps.received == 8


def test_window_share_and_reset() -> None:
    gaps = SequenceGaps()
    for seq in range(0, 100, 2):  # every other frame lost
        gaps.observe("a", seq)
    assert gaps.take_window() == pytest.approx(49 / 99)
    assert gaps.take_window() == 0.0
    gaps.observe("a", 99)  # the next one: nothing lost in the new window
    assert gaps.take_window() == 0.0
    gaps.observe("a", 101)
    assert gaps.take_window() == 0.5


def test_the_sender_table_is_bounded_least_recent_first() -> None:
    gaps = SequenceGaps(max_senders=3)
    for name in "abc":
        gaps.observe(name, 0)
    gaps.observe("a", 1)  # a is now the most recent
    gaps.observe("d", 0)  # forgets b
    gaps.observe("b", 50)  # b is new again: no gap counted
    gaps.observe("a", 2)
    assert gaps.lost == 0 and len(gaps._last) == 3
