"""Which attitudes can still hover after rotors fail, and the nearest one that can (issue 10).

To hover at attitude Q the rotors must make the body wrench ``[C(Q)ᵀ m g ẑ; 0]`` (FLU), that is
the weight's reaction m g along the body's "up" vector u = C(Q)ᵀ ẑ and no torque. Only u matters:
a yaw about the vertical changes nothing. Each rotor only pushes, so losing one removes one
direction of its pair's force (:mod:`fofro_fc.rotor_limits`); with rotor 11 gone, body +z lift
cannot be made without yaw torque, and level hover is lost while other attitudes keep it.

**Margin.** The hover margin of an attitude is the largest s such that the hover wrench can be
made with every remaining rotor's Ω² at least s inside its range [Ω²min, Ω²max] at both ends,
as a fraction of that range: 0.5 is the most (all at mid-range), 0 means some rotor sits at a
limit, below 0 the hover is infeasible (by that much). :func:`hover_margin_lp` states it as the
linear program over Γ₀'s remaining columns; :func:`hover_margin` is its closed form, exact
because Γ (22) is invertible: the pair efforts c = Γ⁻¹ w are fixed by the wrench, and what is
left is how each pair splits its c between its two rotors.

**Re-orientation.** With the margin wanted, each pair's condition is a pair of half-spaces in u
(c is linear in u), so the attitudes that hover with that margin have their u in a polyhedral
region of the unit sphere. :func:`nearest_hover_attitude` returns the one nearest to a target
attitude: the smallest rotation taking the target's u to the nearest point of the region. That
point is the target's u, or the nearest point of one boundary circle, or a corner where two
circles cross; all candidates are enumerated (exact, a few hundred µs).

``python -m fofro_fc.hover_feasibility [--airframe FILE] [--min-margin M]`` prints the table of
the six axis-up hovers for each single-rotor loss, and the re-orientation from level.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from fofro_core import airframe as airframe_mod
from fofro_core.airframe import ROTOR_COUNT, ROTOR_PAIRS, Airframe
from fofro_core.quaternion import IDENTITY, Quat, Vec3, axis_angle, multiply, normalized, rotate_inverse
from fofro_fc.rotor_limits import RotorLimits

# Attitudes of the table, by the body axis that points up (FLU).
AXIS_UP: dict[str, Vec3] = {
    "level (+z up)": (0.0, 0.0, 1.0),
    "upside down (-z up)": (0.0, 0.0, -1.0),
    "nose up (+x up)": (1.0, 0.0, 0.0),
    "nose down (-x up)": (-1.0, 0.0, 0.0),
    "left side up (+y up)": (0.0, 1.0, 0.0),
    "right side up (-y up)": (0.0, -1.0, 0.0),
}
DEFAULT_MIN_MARGIN = 0.005
"""A margin to re-orient for: every remaining rotor keeps 0.5 % of its Ω² range both ways."""
FEASIBLE_TOL = 1e-9  # a margin this far below 0 is round-off, not infeasibility


def body_up(q_enu_flu: Quat) -> Vec3:
    """u = C(Q)ᵀ ẑ: the ENU vertical in body FLU coordinates."""
    return rotate_inverse(q_enu_flu, (0.0, 0.0, 1.0))


def _pair_efforts_per_up(airframe: Airframe) -> np.ndarray:
    """G (6×3) with c = G u for the hover wrench [m g u; 0]."""
    return airframe.mass_kg * airframe.gravity_mps2 * np.linalg.inv(airframe.gamma())[:, :3]


def hover_margin(airframe: Airframe, up_flu: Sequence[float], failed: Iterable[int] = ()) -> float:
    """The hover margin (module docstring) with the body ``up_flu`` vector pointing up, closed form.

    A pair with both rotors running splits c into x_j − x_{j+2} = c, both in [lo + s, hi − s],
    so s ≤ (hi − lo − |c|)/2. One failed: the other carries ±c alone, s ≤ its distance to
    either end. Both failed: c must be 0.
    """
    return float(hover_margins(airframe, np.asarray(up_flu, dtype=float)[None, :], failed)[0])


def hover_margins(airframe: Airframe, ups_flu: np.ndarray, failed: Iterable[int] = ()) -> np.ndarray:
    """:func:`hover_margin` of each row of ``ups_flu`` (N, 3) at once, shape (N,)."""
    limits = RotorLimits.for_airframe(airframe, failed)
    lo, hi = airframe.omega_min**2, limits.limit**2
    efforts = ups_flu @ _pair_efforts_per_up(airframe).T  # (N, 6)
    worst = np.full(len(ups_flu), math.inf)
    for (j, k), c in zip(ROTOR_PAIRS, efforts.T, strict=True):
        j_runs, k_runs = j not in limits.failed, k not in limits.failed
        if j_runs and k_runs:
            slack = 0.5 * (hi - lo - np.abs(c))
        elif j_runs:
            slack = np.minimum(c - lo, hi - c)
        elif k_runs:
            slack = np.minimum(-c - lo, hi + c)
        else:
            slack = np.where(np.abs(c) <= FEASIBLE_TOL * hi, math.inf, -math.inf)
        worst = np.minimum(worst, slack)
    return worst / (hi - lo)


def hover_margin_lp(airframe: Airframe, up_flu: Sequence[float], failed: Iterable[int] = ()) -> float:
    """:func:`hover_margin` as a linear program over the remaining columns of Γ₀ (HiGHS).

    maximize s subject to Γ₀[:, remaining] x = [m g u; 0] and lo + s ≤ x_i ≤ hi − s; −inf when
    no s makes it feasible.
    """
    limits = RotorLimits.for_airframe(airframe, failed)
    lo, hi = airframe.omega_min**2, limits.limit**2
    remaining = [i for i in range(1, ROTOR_COUNT + 1) if i not in limits.failed]
    n = len(remaining)
    g0 = airframe.gamma0()[:, [i - 1 for i in remaining]]
    u = np.asarray(up_flu, dtype=float)
    wrench = np.concatenate([airframe.mass_kg * airframe.gravity_mps2 * u, np.zeros(3)])
    eye = np.eye(n)
    ones = np.ones((n, 1))
    a_ub = np.vstack([np.hstack([-eye, ones]), np.hstack([eye, ones])])  # s − x ≤ −lo, x + s ≤ hi
    b_ub = np.concatenate([np.full(n, -lo), np.full(n, hi)])
    res = linprog(
        np.concatenate([np.zeros(n), [-1.0]]),
        A_ub=a_ub,
        b_ub=b_ub,
        A_eq=np.hstack([g0, np.zeros((6, 1))]),
        b_eq=wrench,
        bounds=[(None, None)] * (n + 1),
        method="highs",
    )
    if res.status == 2:  # infeasible whatever s: a pair with both rotors gone
        return -math.inf
    if res.status != 0:
        raise RuntimeError(f"hover LP failed: {res.message}")
    return float(res.x[-1]) / (hi - lo)


def _halfspaces(
    airframe: Airframe, failed: frozenset[int], min_margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """(A, b): hover with margin ≥ min_margin ⇔ A u ≤ b (module docstring)."""
    lo, hi = airframe.omega_min**2, airframe.rotor_speed_limit**2
    s = min_margin * (hi - lo)
    g = _pair_efforts_per_up(airframe)
    rows, bounds = [], []
    for (j, k), gk in zip(ROTOR_PAIRS, g, strict=True):
        j_runs, k_runs = j not in failed, k not in failed
        if j_runs and k_runs:  # |c| ≤ hi − lo − 2s
            pieces = ((gk, hi - lo - 2.0 * s), (-gk, hi - lo - 2.0 * s))
        elif j_runs:  # c in [lo + s, hi − s]
            pieces = ((gk, hi - s), (-gk, -(lo + s)))
        elif k_runs:  # −c in [lo + s, hi − s]
            pieces = ((-gk, hi - s), (gk, -(lo + s)))
        else:  # c = 0
            pieces = ((gk, 0.0), (-gk, 0.0))
        for a, b in pieces:
            rows.append(a)
            bounds.append(b)
    return np.array(rows), np.array(bounds)


def _sphere_candidates(a: np.ndarray, b: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Points of the unit sphere where the nearest point to ``target`` of {u : A u ≤ b} can be:
    the target, the nearest point of each circle A_i u = b_i, and where two circles cross."""
    points = [target]
    norms = np.linalg.norm(a, axis=1)
    for ai, bi, ni in zip(a, b, norms, strict=True):
        n, beta = ai / ni, bi / ni
        if abs(beta) > 1.0:
            continue
        tangent = target - (target @ n) * n
        t_norm = float(np.linalg.norm(tangent))
        if t_norm < 1e-12:  # target on the circle's axis: every point of it is as near
            tangent = _perpendicular(n)
            t_norm = 1.0
        points.append(beta * n + math.sqrt(1.0 - beta * beta) * tangent / t_norm)
    for i in range(len(a)):
        for j in range(i + 1, len(a)):
            line = np.cross(a[i], a[j])
            l2 = line @ line
            if l2 < 1e-18 * (norms[i] * norms[j]) ** 2:
                continue  # parallel planes
            # The point of both planes nearest the origin, then ± along their common line.
            base = np.cross(b[i] * a[j] - b[j] * a[i], line) / l2
            rest = 1.0 - base @ base
            if rest < 0.0:
                continue
            step = math.sqrt(rest / l2) * line
            points.extend((base + step, base - step))
    return np.array(points)


def _perpendicular(v: np.ndarray) -> np.ndarray:
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(v)))] = 1.0
    p = np.cross(v, axis)
    return p / np.linalg.norm(p)


@dataclass(frozen=True)
class HoverAttitude:
    """A re-orientation target.

    Attributes:
        attitude: body FLU → ENU.
        up_flu: its body "up" vector.
        margin: its hover margin (module docstring).
        angle_rad: the geodesic angle from the target attitude it replaces.
    """

    attitude: Quat
    up_flu: Vec3
    margin: float
    angle_rad: float


def nearest_hover_attitude(
    airframe: Airframe, target: Quat, failed: Iterable[int] = (), min_margin: float = DEFAULT_MIN_MARGIN
) -> HoverAttitude | None:
    """The attitude nearest to ``target`` (body FLU → ENU) that hovers with ``failed`` rotors
    lost and a margin of at least ``min_margin``; the target itself if it does, None if no
    attitude does.

    It is ``target ⊗ Δ`` with Δ the smallest rotation taking the nearest feasible up vector u
    to the target's u_t (body frame): its angle, ∠(u, u_t), is the geodesic distance, and no
    rotation moving u_t to u is shorter.
    """
    failed = RotorLimits.for_airframe(airframe, failed).failed
    if not math.isfinite(min_margin) or min_margin > 0.5:
        raise ValueError(f"min_margin must be a finite number ≤ 0.5, got {min_margin}")
    a, b = _halfspaces(airframe, failed, min_margin)
    u_t = np.array(body_up(target))
    points = _sphere_candidates(a, b, u_t)
    scale = np.linalg.norm(a, axis=1) + np.abs(b)
    ok = np.all(points @ a.T <= b + 1e-9 * scale, axis=1)
    if ok[0]:  # the target itself
        return HoverAttitude(target, body_up(target), hover_margin(airframe, body_up(target), failed), 0.0)
    if not ok.any():
        return None
    points = points[ok]
    best = points[int(np.argmax(points @ u_t))]
    best = best / np.linalg.norm(best)
    angle = math.acos(max(-1.0, min(1.0, float(best @ u_t))))
    axis = np.cross(best, u_t)
    n = np.linalg.norm(axis)
    axis = axis / n if n > 1e-12 else _perpendicular(u_t)
    attitude = normalized(multiply(target, axis_angle(tuple(axis), angle)))
    attitude = (float(attitude[0]), float(attitude[1]), float(attitude[2]), float(attitude[3]))
    up = body_up(attitude)
    return HoverAttitude(attitude, up, hover_margin(airframe, up, failed), angle)


# -- the table -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TableRow:
    failed_rotor: int | None
    margins: dict[str, float]  # by AXIS_UP name, from the LP
    from_level: HoverAttitude | None


def feasibility_table(airframe: Airframe, min_margin: float = DEFAULT_MIN_MARGIN) -> list[TableRow]:
    """LP hover margins of the :data:`AXIS_UP` attitudes with no rotor lost and with each one
    lost, and the re-orientation from level for each."""
    rows = []
    for rotor in (None, *range(1, ROTOR_COUNT + 1)):
        failed = () if rotor is None else (rotor,)
        margins = {name: hover_margin_lp(airframe, up, failed) for name, up in AXIS_UP.items()}
        rows.append(TableRow(rotor, margins, nearest_hover_attitude(airframe, IDENTITY, failed, min_margin)))
    return rows


def format_table(airframe: Airframe, rows: Sequence[TableRow], min_margin: float) -> str:
    """The table as text, one line per rotor lost."""
    short = [name[: name.index(" (")] for name in AXIS_UP]
    lines = [
        f"Hover margins of {airframe.name} (Ω in [{airframe.omega_min:g}, {airframe.rotor_speed_limit:g}]): "
        "the fraction of each remaining rotor's Ω² range kept free at both ends, by linear program "
        "over the remaining columns of Γ₀; below 0 the hover is infeasible.",
        f"{'rotor lost':>10}  " + "  ".join(f"{n:>14}" for n in short)
        + f"   nearest hover to level with margin ≥ {min_margin:g}",
    ]  # fmt: skip
    for row in rows:
        cells = [f"{_margin_text(m):>14}" for m in row.margins.values()]
        h = row.from_level
        if h is None:
            tail = "none"
        elif h.angle_rad == 0.0:
            tail = f"level itself (margin {h.margin:.4f})"
        else:
            up = ", ".join(f"{v:+.3f}" for v in h.up_flu)
            tail = f"tilt {math.degrees(h.angle_rad):6.2f}°, body up ({up}), margin {h.margin:.4f}"
        lost = "none" if row.failed_rotor is None else str(row.failed_rotor)
        lines.append(f"{lost:>10}  " + "  ".join(cells) + f"   {tail}")
    return "\n".join(lines)


def _margin_text(margin: float) -> str:
    if margin == -math.inf:
        return "infeasible"
    if abs(margin) <= FEASIBLE_TOL:
        return "0 (at a limit)"
    return f"{margin:+.4f}" + ("" if margin > 0.0 else " no")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fofro_fc.hover_feasibility",
        description="Print which axis-up attitudes can hover after each single-rotor loss, by "
        "linear program over Γ₀, and the nearest attitude to level that hovers with margin.",
    )
    parser.add_argument(
        "--airframe", metavar="FILE.toml", help="airframe file or shipped name (default: paper)"
    )
    parser.add_argument("--min-margin", type=float, default=DEFAULT_MIN_MARGIN, metavar="M",
                        help="margin for the re-orientation column (default: %(default)g)")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        af = airframe_mod.load(args.airframe) if args.airframe else airframe_mod.paper()
    except airframe_mod.AirframeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.min_margin) and args.min_margin <= 0.5):
        print(f"error: --min-margin must be a finite number ≤ 0.5, got {args.min_margin}", file=sys.stderr)
        return 2
    print(format_table(af, feasibility_table(af, args.min_margin), args.min_margin))
    return 0


if __name__ == "__main__":
    sys.exit(main())
