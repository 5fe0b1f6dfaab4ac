"""The vehicle as a Foxglove 3D model: a mast, two crosses of arms and twelve rotor disks,
placed by the paper's rotor layout (3)-(4), as one ``foxglove.SceneUpdate`` entity in the
body frame (``fofro``, FLU), so that Foxglove moves it with ``/tf``.

The layout. (3) gives each rotor's thrust axis: rotors 1, 5 push along −x and 3, 7 along +x;
2, 6 along −y and 4, 8 along +y; 9, 10 along −z and 11, 12 along +z. (4) gives their lines of
action: the moment arms of rotors 1-4 are L_1 (the top of the vehicle, z = +L_1), those of
5-8 are L_2 (the bottom, z = −L_2), and 9-12 have none (their lines pass through the centre of
mass), and the sign of each reaction torque τ_i along the thrust axis. A force acts the same
anywhere on its line of action, so (3)-(4) fix each rotor's line, not its point on it: the
model puts rotors 1-8 at the ends of arms along their own axes (a cross at the top, one at
the bottom) and 9-12 as two coaxial pairs on the mast. :func:`rotor_layout` is checked
against Γ₀ (18) in the tests.

Colours follow Foxglove's axes: rotors pushing along x are red, along y green, along z blue;
the lighter shade of each pair spins the other way (its reaction torque points along its
thrust, not against it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from fofro_core import quaternion
from fofro_core.frames import scalar_last
from fofro_core.quaternion import Quat, Vec3

FRAME_ID = "fofro"  # the body frame of /tf (FLU)
ENTITY_ID = "fofro-vehicle"

# Rotor i: thrust axis (3) and sign of its reaction torque along that axis (4), body FLU.
_AXES: dict[int, tuple[Vec3, float]] = {
    1: ((-1.0, 0.0, 0.0), -1.0), 3: ((1.0, 0.0, 0.0), -1.0),
    5: ((-1.0, 0.0, 0.0), 1.0), 7: ((1.0, 0.0, 0.0), 1.0),
    2: ((0.0, -1.0, 0.0), 1.0), 4: ((0.0, 1.0, 0.0), 1.0),
    6: ((0.0, -1.0, 0.0), -1.0), 8: ((0.0, 1.0, 0.0), -1.0),
    9: ((0.0, 0.0, -1.0), -1.0), 10: ((0.0, 0.0, -1.0), 1.0),
    11: ((0.0, 0.0, 1.0), -1.0), 12: ((0.0, 0.0, 1.0), 1.0),
}  # fmt: skip


@dataclass(frozen=True)
class Rotor:
    """One rotor of the model, body FLU.

    Attributes:
        number: 1..12, the paper's numbering.
        position_m: the rotor's centre (on its line of action), m.
        thrust_axis: unit vector the rotor pushes along.
        torque_sign: +1 if its reaction torque C_M Ω² points along ``thrust_axis``, −1 against.
        hub_m: where its arm starts (the mast top, bottom or centre), m.
    """

    number: int
    position_m: Vec3
    thrust_axis: Vec3
    torque_sign: float
    hub_m: Vec3


def rotor_layout(arm_top_m: float, arm_bottom_m: float) -> tuple[Rotor, ...]:
    """The twelve rotors for L_1 = ``arm_top_m`` and L_2 = ``arm_bottom_m``, in order 1..12."""
    l1, l2 = arm_top_m, arm_bottom_m
    arm = 0.5 * (l1 + l2)  # display length of the horizontal arms
    rotors = []
    for i in range(1, 13):
        axis, sign = _AXES[i]
        if i <= 4:
            hub, offset = (0.0, 0.0, l1), arm
        elif i <= 8:
            hub, offset = (0.0, 0.0, -l2), arm
        else:
            # Coaxial pairs on the mast: 11, 12 above the centre, 9, 10 below it, each a
            # fraction of the way to its end of the mast.
            length = l1 if axis[2] > 0 else l2
            hub, offset = (0.0, 0.0, 0.0), length * (0.35 if i in (9, 11) else 0.65)
        position = (hub[0] + offset * axis[0], hub[1] + offset * axis[1], hub[2] + offset * axis[2])
        rotors.append(Rotor(i, position, axis, sign, hub))
    return tuple(rotors)


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _arc(a: Vec3, b: Vec3) -> Quat:
    """The shortest rotation taking unit vector ``a`` to unit vector ``b``."""
    axis = _cross(a, b)
    s = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if s < 1e-12:
        if c > 0:
            return quaternion.IDENTITY
        # Opposite: half a turn about any axis perpendicular to a.
        axis = _cross(a, (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0))
        s = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
        return quaternion.axis_angle((axis[0] / s, axis[1] / s, axis[2] / s), math.pi)
    return quaternion.axis_angle((axis[0] / s, axis[1] / s, axis[2] / s), math.atan2(s, c))


def _pose(position: Vec3, q: Quat) -> dict[str, object]:
    x, y, z, w = scalar_last(q)
    return {
        "position": {"x": position[0], "y": position[1], "z": position[2]},
        "orientation": {"x": x, "y": y, "z": z, "w": w},
    }


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


_Z: Vec3 = (0.0, 0.0, 1.0)
_X: Vec3 = (1.0, 0.0, 0.0)
_FRAME_GREY = _color(0.35, 0.35, 0.38)


def _rotor_color(rotor: Rotor) -> dict[str, float]:
    axis = max(range(3), key=lambda k: abs(rotor.thrust_axis[k]))
    base = [0.15, 0.15, 0.15]
    base[axis] = 0.85
    if rotor.torque_sign > 0:  # the lighter shade: see the module docstring
        base = [c + 0.5 * (1.0 - c) for c in base]
        base[axis] = 1.0
    return _color(base[0], base[1], base[2], 0.85)


def arms_of(airframe: object) -> tuple[float, float] | None:
    """(L_1, L_2) of an airframe's plain-data form (:meth:`fofro_core.airframe.Airframe.to_dict`,
    as a log's metadata carries it), or None if it has no valid ones (a log of another kind)."""
    if not isinstance(airframe, Mapping):
        return None
    try:
        l1, l2 = float(airframe["arm_top_m"]), float(airframe["arm_bottom_m"])
    except (KeyError, TypeError, ValueError):
        return None
    return (l1, l2) if all(math.isfinite(v) and v > 0.0 for v in (l1, l2)) else None


def vehicle_entity(
    arm_top_m: float, arm_bottom_m: float, name: str, timestamp: Mapping[str, int]
) -> dict[str, object]:
    """The model as one ``foxglove.SceneEntity``, for L_1 = ``arm_top_m`` and L_2 =
    ``arm_bottom_m`` (m), named after the airframe."""
    l1, l2 = arm_top_m, arm_bottom_m
    rotors = rotor_layout(l1, l2)
    arm = 0.5 * (l1 + l2)
    radius = 0.35 * arm  # rotor disk radius
    beam = 0.04 * (l1 + l2)  # arm and mast thickness
    cylinders: list[dict[str, object]] = [
        {  # the mast, from the bottom (−L_2) to the top (+L_1)
            "pose": _pose((0.0, 0.0, 0.5 * (l1 - l2)), quaternion.IDENTITY),
            "size": {"x": 1.5 * beam, "y": 1.5 * beam, "z": l1 + l2},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": _FRAME_GREY,
        }
    ]  # fmt: skip
    arrows: list[dict[str, object]] = []
    texts: list[dict[str, object]] = []
    for rotor in rotors:
        to_axis = _arc(_Z, rotor.thrust_axis)
        if rotor.number <= 8:  # an arm from the hub to the rotor
            h, p = rotor.hub_m, rotor.position_m
            mid = (0.5 * (h[0] + p[0]), 0.5 * (h[1] + p[1]), 0.5 * (h[2] + p[2]))
            cylinders.append({
                "pose": _pose(mid, to_axis),
                "size": {"x": beam, "y": beam, "z": arm},
                "bottom_scale": 1.0, "top_scale": 1.0, "color": _FRAME_GREY,
            })  # fmt: skip
        cylinders.append({  # the rotor disk, its face perpendicular to the thrust axis
            "pose": _pose(rotor.position_m, to_axis),
            "size": {"x": 2.0 * radius, "y": 2.0 * radius, "z": 0.1 * radius},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": _rotor_color(rotor),
        })  # fmt: skip
        arrows.append({  # the thrust direction (Foxglove arrows point along their pose's +x)
            "pose": _pose(rotor.position_m, _arc(_X, rotor.thrust_axis)),
            "shaft_length": 0.6 * radius, "shaft_diameter": 0.12 * radius,
            "head_length": 0.3 * radius, "head_diameter": 0.3 * radius, "color": _rotor_color(rotor),
        })  # fmt: skip
        p, d = rotor.position_m, rotor.thrust_axis
        label_at = (p[0] + 0.3 * radius * d[0], p[1] + 0.3 * radius * d[1], p[2] + 0.3 * radius * d[2])
        texts.append({
            "pose": _pose(label_at, quaternion.IDENTITY),
            "billboard": True, "font_size": 14.0, "scale_invariant": True,
            "color": _color(1.0, 1.0, 1.0), "text": str(rotor.number),
        })  # fmt: skip
    return {
        "timestamp": dict(timestamp),
        "frame_id": FRAME_ID,
        "id": ENTITY_ID,
        "lifetime": {"sec": 0, "nsec": 0},  # until replaced
        "frame_locked": True,  # moves with the body frame as /tf updates
        "metadata": [{"key": "airframe", "value": name}],
        "arrows": arrows, "cubes": [], "spheres": [], "cylinders": cylinders, "lines": [],
        "triangles": [], "texts": texts, "models": [],
    }  # fmt: skip


def vehicle_scene(
    arm_top_m: float, arm_bottom_m: float, name: str, timestamp: Mapping[str, int]
) -> dict[str, object]:
    """A ``foxglove.SceneUpdate`` carrying the model (:func:`vehicle_entity`)."""
    return {"deletions": [], "entities": [vehicle_entity(arm_top_m, arm_bottom_m, name, timestamp)]}
