"""Re-orientation after a rotor loss: the attitude targets the remaining rotors can hover at
(issue 10).

Each rotor only pushes, so a failed rotor takes one direction of its pair's force away
(:mod:`fofro_fc.rotor_limits`); with rotor 11 gone, body +z lift cannot be made without yaw
torque and level hover is lost. A fully actuated vehicle can turn to an attitude where the
hover wrench is still feasible. :class:`HoverReorientation` sits in front of the reference
generator's attitude target (:attr:`~fofro_fc.pose_reference.PoseReferenceGenerator.attitude_gate`):
every attitude target, from a ground station or from a mode, passes through
:meth:`HoverReorientation.gate`, which returns it unchanged while it hovers with the required
margin and otherwise the nearest attitude that does
(:func:`~fofro_fc.hover_feasibility.nearest_hover_attitude`, an exact search over the remaining
columns of Γ₀). The position target is left alone: the vehicle holds its position in the new
attitude.

**Margin.** The required hover margin (the share of each remaining rotor's Ω² range kept free
at both ends, :mod:`fofro_fc.hover_feasibility`) is the parameter FD_HOVER_MARGIN, but at most
:data:`BEST_MARGIN_SHARE` of the best margin any attitude has with these rotors, so that an
airframe whose rotors leave little (the paper's: at most 0.021 after losing rotor 11) still
gets an attitude inside the feasible region. The margin is what the controller has left to
correct with once it is there: the nearest attitude at margin 0.005 leaves so little that
the position loop saturates for good (see docs/actuators-and-faults.md).

Each new choice is told to the ground stations as a STATUSTEXT with the attitude as MAVLink
Euler angles (roll, pitch, yaw of body FRD in NED, degrees); ATTITUDE_TARGET then shows the
reference turning to it. A new target costs one exact search (a few ms, in the control step
that receives it); choices are cached per target, so a target streamed at 50 Hz costs one
dictionary look-up per message. A target that changes with every message after a rotor
loss costs a search per message.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np

from fofro_core import frames
from fofro_core.airframe import Airframe
from fofro_core.quaternion import Quat, to_euler321
from fofro_fc.hover_feasibility import HoverAttitude, hover_margins, nearest_hover_attitude

# MAV_SEVERITY numbering, for notify()
EMERGENCY, WARNING = 0, 4
BEST_MARGIN_SHARE = 0.9
CACHE_SIZE = 64


class HoverReorientation:
    """The attitude gate of the reference generator (module docstring).

    Args:
        airframe: the FC's airframe.
        min_margin: the hover margin wanted (FD_HOVER_MARGIN).
        notify: ``notify(severity, text)`` sends a STATUSTEXT (MAV_SEVERITY numbering).
    """

    def __init__(self, airframe: Airframe, min_margin: float, notify: Callable[[int, str], None]) -> None:
        self.airframe = airframe
        self.wanted_margin = min_margin
        self._notify = notify
        self.failed: frozenset[int] = frozenset()
        self.margin = min_margin
        """The margin in use: the wanted one, or :data:`BEST_MARGIN_SHARE` of the best."""
        self._cache: dict[Quat, Quat] = {}
        self._announced: Quat | None = None
        self.last: HoverAttitude | None = None
        """The last re-orientation chosen, or None while no target needed one."""

    def set_failed(self, failed: Iterable[int], min_margin: float | None = None) -> None:
        """The rotors now failed (and the wanted margin, if it changed)."""
        self.failed = frozenset(failed)
        if min_margin is not None:
            self.wanted_margin = min_margin
        self._cache.clear()
        self.margin = self.wanted_margin
        if self.failed:
            best = best_hover_margin(self.airframe, self.failed, self.wanted_margin)
            if best is not None and best < self.wanted_margin:
                self.margin = BEST_MARGIN_SHARE * best

    def gate(self, q_target: Quat) -> Quat:
        """The attitude to fly instead of ``q_target`` (body FLU → ENU): itself while no rotor
        has failed or while it hovers with :attr:`margin`."""
        if not self.failed:
            return q_target
        chosen = self._cache.get(q_target)
        if chosen is None:
            chosen = self._choose(q_target)
            if len(self._cache) >= CACHE_SIZE:
                self._cache.clear()
            self._cache[q_target] = chosen
        return chosen

    def _choose(self, q_target: Quat) -> Quat:
        found = nearest_hover_attitude(self.airframe, q_target, self.failed, self.margin)
        lost = ", ".join(str(r) for r in sorted(self.failed))
        if found is None:
            self._notify(EMERGENCY, f"no attitude can hover without rotor(s) {lost}: target kept")
            return q_target
        if found.angle_rad == 0.0:
            return q_target
        self.last = found
        if found.attitude != self._announced:
            self._announced = found.attitude
            q_ned_frd = frames.quat_enu_flu_to_ned_frd(found.attitude)
            roll, pitch, yaw = (math.degrees(a) for a in to_euler321(q_ned_frd))
            self._notify(
                WARNING,
                f"target cannot hover without rotor(s) {lost}: re-oriented by "
                f"{math.degrees(found.angle_rad):.1f} deg to roll {roll:.1f} pitch {pitch:.1f} yaw "
                f"{yaw:.1f} deg, hover margin {found.margin:.3f}",
            )
        return found.attitude


def best_hover_margin(airframe: Airframe, failed: frozenset[int], upper: float) -> float | None:
    """The best hover margin of any attitude with ``failed`` rotors lost, up to ``upper``, or
    None if none hovers: the best of :data:`SPHERE_POINTS` up vectors spread evenly over the
    sphere (a Fibonacci lattice, about 2° apart) and the six body axes, in closed form
    (:func:`~fofro_fc.hover_feasibility.hover_margins`, a few ms). A lower bound within
    the lattice's spacing of the true best, which is all :data:`BEST_MARGIN_SHARE` of it needs."""
    best = float(np.max(hover_margins(airframe, _SPHERE, failed)))
    if best < 0.0:
        return None
    return min(best, upper)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere, and the six ± axes."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    return np.vstack([np.column_stack((r * np.cos(phi), r * np.sin(phi), z)), np.eye(3), -np.eye(3)])


SPHERE_POINTS = 10_000
_SPHERE = _fibonacci_sphere(SPHERE_POINTS)
