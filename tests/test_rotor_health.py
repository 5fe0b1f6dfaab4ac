"""Rotor failure detection (issue 10): against the plant's own motors, ESC samples at 100 Hz."""

from __future__ import annotations

import math
import random

import pytest

from fofro_core import airframe
from fofro_fc.rotor_health import RotorFailureDetector
from sim_bridge.motors import RotorFailure
from sim_bridge.plant import Disturbances, RigidBodyPlant, initial_state

DT = 0.001
ESC_PERIOD_STEPS = 10  # 100 Hz of vehicle time, as the minimum


def fly(af, commands, failures=(), steps=2000, esc_phase=0):
    """Plant and detector side by side: each step the ESC samples (every 10 ms, four rotors per
    message, staggered by a step) go to the detector first, then the step's command.
    Returns {rotor: detection time}."""
    plant = RigidBodyPlant(af, initial_state((0.0, 0.0, 1000.0)), Disturbances.none(), dt_s=DT,
                           failures=list(failures))  # fmt: skip
    detector = RotorFailureDetector(af)
    detected = {}
    for k in range(steps):
        t = k * DT
        for group in range(3):  # ESC_STATUS index 0, 4, 8
            if (k - group - esc_phase) % ESC_PERIOD_STEPS == 0:
                speeds = plant.rotor_speeds[4 * group : 4 * group + 4]
                for rotor in detector.measure(t, 4 * group + 1, speeds):
                    detected[rotor] = t
        cmd = commands(k)
        detector.command(t, cmd)
        plant.step(cmd)
    return detected


def hover_like(k):
    return [6.0 + 0.5 * math.sin(0.01 * k + i) for i in range(12)]


@pytest.mark.parametrize("name", ["realistic", "paper"])
@pytest.mark.parametrize("rotor", [1, 9, 11])
@pytest.mark.parametrize("esc_phase", [0, 3, 9])
def test_a_stopped_rotor_is_detected_within_50_ms(name, rotor, esc_phase):
    af = getattr(airframe, name)()
    detected = fly(af, hover_like, [RotorFailure(rotor, 1.0)], steps=1200, esc_phase=esc_phase)
    assert set(detected) == {rotor}
    assert 1.0 <= detected[rotor] <= 1.05


def test_no_false_alarm_when_commands_jump_between_idle_and_limit():
    """Steps between idle and the limit every 20 ms on every rotor: the motors lag behind the
    commands by up to (25 − 2.5)/25 = 90 %, and the prediction lags the same."""
    af = airframe.realistic()
    rng = random.Random(1)
    table = [[rng.choice((af.omega_min, af.omega_max)) for _ in range(12)] for _ in range(200)]
    assert fly(af, lambda k: table[k // 20], steps=4000) == {}


def test_a_rotor_asked_to_stand_still_is_not_judged():
    af = airframe.paper()
    commands = lambda k: [0.0] * 8 + [7.0] * 4  # noqa: E731
    assert fly(af, commands, [RotorFailure(2, 0.5)], steps=1000) == {}


def test_bad_settings_are_refused():
    af = airframe.realistic()
    with pytest.raises(ValueError, match="gap_fraction"):
        RotorFailureDetector(af, gap_fraction=1.0)
    with pytest.raises(ValueError, match="persistence_s"):
        RotorFailureDetector(af, persistence_s=math.nan)


def test_a_persistence_of_one_esc_period_counts_despite_float_round_off():
    """Samples 10 ms apart in whole µs, 8.03 s and 8.04 s, differ by 0.00999999999999979 as
    floats: the second one still completes the 10 ms persistence (it used to wait one period
    more, 50 ms after the stop in a SITL flight)."""
    detector = RotorFailureDetector(airframe.paper())
    speeds = [7.0] * 12
    detector.command(8.02, speeds)
    stopped = [0.0] + [7.0] * 3
    assert detector.measure(8_030_000 * 1e-6, 1, stopped) == []
    detector.command(8.03, speeds)
    assert detector.measure(8_040_000 * 1e-6, 1, stopped) == [1]
