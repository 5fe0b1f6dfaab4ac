"""The logging cost of ``fofro bench`` comes from paired runs and is never a negative figure
(issue 12: the bench printed "-3.2 %" when the unlogged median happened to be the slower)."""

from __future__ import annotations

import pytest

from fofro.bench import LoggingCost, paired_runs


def test_each_pair_costs_one_minus_the_ratio_and_the_median_is_reported() -> None:
    cost = LoggingCost.from_pairs([(10.0, 9.0), (8.0, 6.0), (5.0, 4.5)])
    assert cost.per_pair_pct == pytest.approx((10.0, 25.0, 10.0))
    assert cost.median_pct == pytest.approx(10.0)
    assert cost.resolved
    assert cost.describe() == "10.0 % (median of 3 pairs; pairs +10.0 … +25.0 %)"


def test_an_even_number_of_pairs_takes_the_middle_mean() -> None:
    cost = LoggingCost.from_pairs([(10.0, 9.0), (10.0, 8.0), (10.0, 7.0), (10.0, 9.5)])
    assert cost.median_pct == pytest.approx((10.0 + 20.0) / 2)


def test_pairs_resolve_a_cost_that_a_load_drift_turns_negative_for_unpaired_rows() -> None:
    # A machine whose load recedes: every run is 2 % faster than the one before, and the
    # logger costs 5 %. The old bench ran all unlogged runs, then all logged ones.
    def machine(call: int, logged: bool) -> float:
        return 8.0 * (1.0 + 0.02 * call) * (0.95 if logged else 1.0)

    blocks_unlogged = [machine(i, False) for i in range(5)]
    blocks_logged = [machine(5 + i, True) for i in range(5)]
    old_cost = 100.0 * (1.0 - blocks_logged[2] / blocks_unlogged[2])
    assert old_cost == pytest.approx(100.0 * (1.0 - 1.14 * 0.95 / 1.04))
    assert old_cost < 0.0

    calls = iter(range(10))
    cost = LoggingCost.from_pairs(paired_runs(lambda logged: machine(next(calls), logged), 5))
    # Pair k's runs are calls 2k and 2k+1; the unlogged one goes first in even pairs.
    expected = []
    for k in range(5):
        unlogged_call, logged_call = (2 * k, 2 * k + 1) if k % 2 == 0 else (2 * k + 1, 2 * k)
        expected.append(100.0 * (1.0 - machine(logged_call, True) / machine(unlogged_call, False)))
    assert cost.per_pair_pct == pytest.approx(tuple(expected))
    assert cost.resolved
    # The alternation puts the drift on either side of the true 5 %: 3.1-3.4 % and 6.7-6.8 %.
    assert cost.median_pct == pytest.approx(100.0 * (1.0 - 8.0 * 1.18 * 0.95 / (8.0 * 1.16)))


def test_pairs_that_disagree_in_sign_are_within_noise() -> None:
    cost = LoggingCost.from_pairs([(10.0, 9.0), (10.0, 10.4), (10.0, 9.8)])
    assert not cost.resolved
    assert cost.describe() == "within noise (pairs -4.0 … +10.0 %)"
    assert "%" not in cost.describe().split("(")[0]


def test_a_logger_that_never_slows_a_run_is_within_noise_not_a_gain() -> None:
    for pairs in ([(10.0, 10.5), (9.0, 9.2)], [(10.0, 10.0)]):
        cost = LoggingCost.from_pairs(pairs)
        assert not cost.resolved
        assert cost.describe().startswith("within noise (")


def test_bad_figures_are_refused_with_the_values() -> None:
    with pytest.raises(ValueError, match="at least one pair"):
        LoggingCost.from_pairs([])
    with pytest.raises(ValueError, match=r"\(0.0, 3.0\)"):
        LoggingCost.from_pairs([(0.0, 3.0)])


def test_the_runs_of_a_pair_are_adjacent_and_their_order_alternates() -> None:
    calls: list[bool] = []

    def measure(logged: bool) -> float:
        calls.append(logged)
        return float(len(calls))  # the call's position: shows which run went where

    pairs = paired_runs(measure, 4)
    assert calls == [False, True, True, False, False, True, True, False]
    assert pairs == [(1.0, 2.0), (4.0, 3.0), (5.0, 6.0), (8.0, 7.0)]
