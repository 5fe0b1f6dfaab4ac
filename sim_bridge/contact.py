"""Ground contact: the plane ENU Z = 0 against a box hull around the centre of mass.

The hull is a box fixed in the body (FLU): ``x, y ∈ [-w, w]``, ``z ∈ [-bottom, top]``, with
the centre of mass at the body origin. Its eight corners are the contact points, so the
vehicle rests on any face at any attitude: a full-orientation airframe can land upside down.
Each corner below the plane gets

- a normal force ``F_n = max(0, k·d - c·s(d)·u_z)`` (ENU, +Z), spring-damper on the
  penetration depth ``d`` and the corner's vertical velocity ``u_z``, clamped at zero because
  the ground pushes and never pulls. The damping grows with depth past the rest depth,
  ``s(d) = clamp(d / d_rest, 1, 5)``, as in Hunt–Crossley's model: a plain Kelvin–Voigt
  damper turns tensile on a hard rebound, the clamp then releases the body and it bounces
  (measured: a level drop from 5 m hops 5 cm with s ≡ 1, not at all with this s);
- a tangential friction force ``-b·u_t``, viscous with coefficient ``b`` but capped at the
  Coulomb limit ``μ F_n`` (viscous near rest so RK4 stays smooth, Coulomb when sliding);

and the body gets an angular damping torque ``-c_ω·min(1, ΣF_n / mg)·ω`` (FLU), the rolling and
spinning resistance of a loaded contact patch. The load factor fades it in with contact and
is capped at the weight so an impact's load peak does not make the term stiff.

The wrench depends on the state, so :class:`sim_bridge.plant.RigidBodyPlant` evaluates it
inside every RK4 stage. :meth:`ContactModel.for_airframe` picks the parameters: 2 mm of static
penetration on a face, heave critically damped at that rest point, rocking critically damped
through ``c_ω``. At 1 ms every contact mode has ``h·|λ| ≤ 0.7`` even at the damping cap, inside
RK4's stability region (|hλ| < 2.78 on the real axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from fofro_core.airframe import Airframe
from fofro_core.quaternion import IDENTITY, Quat, Vec3, to_dcm

# The paper gives only the rotor arm offsets L1 (top) and L2 (bottom) of eq. (4); the hull
# adds a rotor-guard margin to those and a horizontal half-width for the rotor discs.
HULL_MARGIN_M = 0.05
HULL_HALF_WIDTH_M = 0.25
REST_DEPTH_M = 0.002  # static penetration resting on a face (four corners loaded)
DAMPING_DEPTH_CAP = 5.0  # s(d) ≤ 5: heave h·λ = 5·4c/m·h ≈ 0.7 at 1 ms
FRICTION_COEFFICIENT = 0.8  # Coulomb μ, dry ground
# Tangential damping rate b·4/m (1/s): a slide stops within ~5 ms; h·200 = 0.2 for RK4.
TANGENTIAL_RATE_PER_S = 200.0

Wrench = tuple[Vec3, Vec3]


@dataclass(frozen=True)
class ContactModel:
    """Parameters of the ground contact (see module docstring). SI units, per corner.

    Attributes:
        half_width_m: hull half extent along body x and y, m.
        top_m: hull extent above the centre of mass along body +z, m.
        bottom_m: hull extent below the centre of mass along body -z, m.
        stiffness_npm: normal spring k per corner, N/m.
        damping_nspm: normal damper c per corner at depths up to ``rest_depth_m``, N·s/m.
        rest_depth_m: d_rest, where the depth scaling s(d) of the damper starts, m.
        friction_coefficient: Coulomb μ, dimensionless.
        tangential_damping_nspm: viscous friction b per corner below the Coulomb cap, N·s/m.
        angular_damping_nms: c_ω at full load, N·m·s/rad.
        weight_n: m·g, for the load factor of the angular damping, N.
    """

    half_width_m: float
    top_m: float
    bottom_m: float
    stiffness_npm: float
    damping_nspm: float
    rest_depth_m: float
    friction_coefficient: float
    tangential_damping_nspm: float
    angular_damping_nms: float
    weight_n: float

    @classmethod
    def for_airframe(cls, airframe: Airframe) -> ContactModel:
        """Hull and gains for ``airframe``, chosen as the module docstring states.

        Resting on a face, four corners carry the weight W: ``k = W / (4 d_rest)``. Heave is
        then ``m z̈ = -4k z - 4c ż``, critically damped for ``c = √(k m)``. Rocking about a
        bottom edge has stiffness ``4 k w²`` and corner damping ``4 c w²``; ``c_ω`` tops the
        damping up to critical for the largest principal inertia (smaller ones are then
        overdamped, which is still bounce-free).
        """
        m = airframe.mass_kg
        weight = m * airframe.gravity_mps2
        w = HULL_HALF_WIDTH_M
        k = weight / (4.0 * REST_DEPTH_M)
        c = math.sqrt(k * m)
        j_max = float(np.linalg.eigvalsh(np.array(airframe.inertia_kgm2)).max())
        rock_stiffness = 4.0 * k * w * w
        c_omega = max(0.0, 2.0 * math.sqrt(rock_stiffness * j_max) - 4.0 * c * w * w)
        return cls(
            half_width_m=w,
            top_m=airframe.arm_top_m + HULL_MARGIN_M,
            bottom_m=airframe.arm_bottom_m + HULL_MARGIN_M,
            stiffness_npm=k,
            damping_nspm=c,
            rest_depth_m=REST_DEPTH_M,
            friction_coefficient=FRICTION_COEFFICIENT,
            tangential_damping_nspm=TANGENTIAL_RATE_PER_S * m / 4.0,
            angular_damping_nms=c_omega,
            weight_n=weight,
        )

    @cached_property
    def corners_flu_m(self) -> tuple[Vec3, ...]:
        """The eight hull corners, body FLU, m."""
        w = self.half_width_m
        return tuple((sx * w, sy * w, z) for z in (self.top_m, -self.bottom_m)
                     for sx in (1.0, -1.0) for sy in (1.0, -1.0))  # fmt: skip

    @cached_property
    def reach_m(self) -> float:
        """Distance from the centre of mass to the farthest corner: above this height no
        contact is possible, whatever the attitude."""
        return math.sqrt(2.0 * self.half_width_m**2 + max(self.top_m, self.bottom_m) ** 2)

    def resting_height_m(self, q: Quat = IDENTITY) -> float:
        """ENU Z of the centre of mass that puts the lowest hull corner at the static depth
        of a face, ``W / 4k``, for attitude ``q`` (body FLU → ENU), m. Level (the default)
        this is the exact rest point on the bottom face; tilted, a start just touching."""
        return -self.weight_n / (4.0 * self.stiffness_npm) - self.lowest_point_m(0.0, q)

    def lowest_point_m(self, z_m: float, q: Quat) -> float:
        """ENU Z of the lowest hull corner for the centre of mass at height ``z_m``, attitude
        ``q`` (body FLU → ENU); negative means the hull is below the ground."""
        c20, c21, c22 = to_dcm(q)[2]  # C(Q) of eq. (1): body offset r rises by C[2]·r
        return z_m + min(c20 * x + c21 * y + c22 * z for x, y, z in self.corners_flu_m)

    def wrench(self, z_m: float, vel_enu_mps: Vec3, q: Quat, omega_flu_radps: Vec3) -> Wrench | None:
        """Contact force (ENU, N) and torque about the centre of mass (body FLU, N·m), or
        None when no corner touches. ``q`` need not be exactly unit (RK4 stage states).

        Runs inside every RK4 stage while the hull is near the ground, so the DCM is formed
        once and the products are written out.
        """
        (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = to_dcm(q)
        touching = [(x, y, z, d) for x, y, z in self.corners_flu_m
                    if (d := -(z_m + c20 * x + c21 * y + c22 * z)) > 0.0]  # fmt: skip
        if not touching:
            return None
        k, c, mu, b = (self.stiffness_npm, self.damping_nspm, self.friction_coefficient,
                       self.tangential_damping_nspm)  # fmt: skip
        inv_rest = 1.0 / self.rest_depth_m
        vx, vy, vz = vel_enu_mps
        wx, wy, wz = omega_flu_radps
        ox = c00 * wx + c01 * wy + c02 * wz  # ω in ENU, for the corner velocities
        oy = c10 * wx + c11 * wy + c12 * wz
        oz = c20 * wx + c21 * wy + c22 * wz
        fx_sum = fy_sum = fz_sum = tx_sum = ty_sum = tz_sum = 0.0
        for x, y, z, depth in touching:
            rx = c00 * x + c01 * y + c02 * z  # corner offset from the CoM, ENU
            ry = c10 * x + c11 * y + c12 * z
            rz = c20 * x + c21 * y + c22 * z
            ux = vx + oy * rz - oz * ry  # corner velocity V + ω × r, ENU
            uy = vy + oz * rx - ox * rz
            uz = vz + ox * ry - oy * rx
            fz = k * depth - c * min(DAMPING_DEPTH_CAP, max(1.0, depth * inv_rest)) * uz
            if fz <= 0.0:
                continue  # separating faster than the spring pushes: no adhesion
            speed = math.hypot(ux, uy)
            bt = mu * fz / speed if b * speed > mu * fz else b
            fx, fy = -bt * ux, -bt * uy
            fx_sum += fx
            fy_sum += fy
            fz_sum += fz
            tx_sum += ry * fz - rz * fy  # r × F, ENU
            ty_sum += rz * fx - rx * fz
            tz_sum += rx * fy - ry * fx
        c_omega = self.angular_damping_nms * min(1.0, fz_sum / self.weight_n)
        return (fx_sum, fy_sum, fz_sum), (  # torque to FLU with Cᵀ
            c00 * tx_sum + c10 * ty_sum + c20 * tz_sum - c_omega * wx,
            c01 * tx_sum + c11 * ty_sum + c21 * tz_sum - c_omega * wy,
            c02 * tx_sum + c12 * ty_sum + c22 * tz_sum - c_omega * wz,
        )
