"""The disturbance model (76) of Section VI, one model for both sides: the plant applies it
(:mod:`sim_bridge.plant`) and the flight controller bounds it for the finite-time conditions
(51) and (61) (:func:`fofro_fc.control.disturbance_bounds`).

D_F = [sin t, cos t, -sin t] - [C_DX Ẋ, C_DY Ẏ, C_DZ Ż] (N, ENU) and D_M = [sin t, cos t, -sin t]
(N·m, body FLU), with the drag read as opposing the velocity (ERRATA 11).
"""

from __future__ import annotations

from dataclasses import dataclass

from fofro_core.quaternion import Vec3

SINUSOID_FORCE_N = 1.0  # amplitude of each sinusoid of D_F in (76)
SINUSOID_TORQUE_NM = 1.0  # amplitude of each sinusoid of D_M in (76)


@dataclass(frozen=True)
class Disturbances:
    """Disturbance model (76) with each part switchable (ERRATA 11).

    Attributes:
        sinusoids: add ``a_F [sin t, cos t, -sin t]`` to D_F (N, ENU) and
            ``a_M [sin t, cos t, -sin t]`` to D_M (N·m, FLU).
        drag: add ``-[C_DX Ẋ, C_DY Ẏ, C_DZ Ż]`` to D_F (N, ENU), with the velocity relative to
            the air when there is wind (:mod:`sim_bridge.wind`).
        drag_coefficients: C_DX, C_DY, C_DZ in N·s/m.
        force_amplitude_n: a_F, 1 N in (76); a robustness campaign varies it.
        torque_amplitude_nm: a_M, 1 N·m in (76).
    """

    sinusoids: bool = True
    drag: bool = True
    drag_coefficients: Vec3 = (0.25, 0.25, 0.75)
    force_amplitude_n: float = SINUSOID_FORCE_N
    torque_amplitude_nm: float = SINUSOID_TORQUE_NM

    @classmethod
    def none(cls) -> Disturbances:
        return cls(sinusoids=False, drag=False)

    def force_bound_n(self, max_speed_mps: float) -> Vec3:
        """Per-axis bound of ``|D_F,i|`` (N, ENU) at speeds up to ``max_speed_mps`` on each axis."""
        base = abs(self.force_amplitude_n) if self.sinusoids else 0.0
        if not self.drag:
            return (base, base, base)
        cx, cy, cz = self.drag_coefficients
        return (base + cx * max_speed_mps, base + cy * max_speed_mps, base + cz * max_speed_mps)

    def torque_bound_nm(self) -> Vec3:
        """Per-axis bound of ``|D_M,i|`` (N·m, FLU)."""
        bound = abs(self.torque_amplitude_nm) if self.sinusoids else 0.0
        return (bound, bound, bound)
