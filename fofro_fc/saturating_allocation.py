"""Saturation-aware allocation: torque first, then force, within the rotors' limits (issue 10).

The paper's solution (23) + (33) is exact while every pair effort ``c = Γ⁻¹ w`` lies within
the bounds of :class:`~fofro_fc.rotor_limits.RotorLimits` (rotor limit, idle, failed rotors).
When one does not, :class:`SaturatingPairAllocator` allocates the reachable wrench that is best
by priority, the lexicographic optimum

1. the body torque closest to the commanded one (Euclidean, N·m), and among those
2. the body force closest to the commanded one (Euclidean, N).

PX4's ``ControlAllocationSequentialDesaturation`` is the model: priorities over the control
axes, moves of the actuator vector along the columns of the inverse effectiveness so that only
the axis given up changes, and the achieved wrench reported back from what was allocated.
PX4 finds its moves by a heuristic gain, because a quadrotor's effectiveness has no structure to
exploit. Γ (22) has: it is block diagonal. The pairs (9,11), (10,12) alone make F_z and M_z,
and the other four pairs alone make F_x, F_y, M_x and M_y. Each block's priority problem is
small enough to solve exactly in closed form:

- **z block** (c5, c6): clamp M_z to the interval the box reaches, then move along the segment
  of the box where M_z is that value to the F_z closest to the command.
- **xy block** (c1..c4): the torques (M_x, M_y) the box reaches form a zonotope, a centrally
  symmetric polygon with one pair of edges per generator direction (:class:`_Zonotope`, built
  when the limits change). If the commanded torque is inside, the force is the commanded force
  moved by the smallest δ with ``c + P δ`` in the box, P = the force columns of the block's
  inverse: a point-to-polygon projection in the plane, solved by its KKT cases (one active
  bound, else two). If the torque is outside, it is projected onto the polygon; the box points
  that make it are then one point, or a segment (two parallel generators, L1 = L2 airframes)
  along which the closest force is taken.

The fast path, every pair within bounds, costs one 6×6 product and a bounds check more than (33)
and returns the same speeds bit for bit when no rotor has failed and the idle is 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from fofro_core.airframe import Airframe, float_rows, matvec6
from fofro_core.quaternion import Vec3
from fofro_fc.allocation import Allocation, PairwiseOptimalAllocator, RotorSpeeds, speeds_33
from fofro_fc.rotor_limits import RotorLimits

XY_ROWS, XY_COLS = (0, 1, 3, 4), (0, 1, 2, 3)  # (Fx, Fy, Mx, My) from pairs (1,3), (5,7), (2,4), (6,8)
Z_ROWS, Z_COLS = (2, 5), (4, 5)  # (Fz, Mz) from pairs (9,11), (10,12)
# Relative tolerance of the geometric tests, against the size of the box: well above the
# round-off of the 4×4 solves (κ ≈ 10 for the paper's Γ), well below anything physical.
REL_TOL = 1e-12


class SaturatingPairAllocator(PairwiseOptimalAllocator):
    """(23) + (33) within the rotors' limits; torque before force when out of reach.

    Args:
        airframe: the controller's model; its ``rotor_speed_limit`` and ``omega_min`` bound the
            rotors.
        failed_rotors: rotors (1-based) to leave out from the start; see :meth:`exclude_rotors`.
    """

    def __init__(self, airframe: Airframe, failed_rotors: Iterable[int] = ()) -> None:
        super().__init__(airframe)
        gamma = airframe.gamma()
        off_block = gamma[np.ix_(XY_ROWS, Z_COLS)], gamma[np.ix_(Z_ROWS, XY_COLS)]
        if any(np.any(block != 0.0) for block in off_block):
            raise ValueError("Γ (22) is not block diagonal: this allocator relies on its structure")
        self._gamma_rows = float_rows(gamma)
        xy = gamma[np.ix_(XY_ROWS, XY_COLS)]
        self._force_xy = tuple(tuple(float(x) for x in row) for row in xy[:2])
        self._torque_columns = tuple((float(xy[2, k]), float(xy[3, k])) for k in range(4))
        # δc = P δF keeps the block's torque and moves its force by δF.
        p = np.linalg.inv(xy)[:, :2]
        self._force_moves = tuple((float(a), float(b)) for a, b in p)
        fz_row, mz_row = (tuple(float(x) for x in gamma[r, 4:]) for r in Z_ROWS)
        (self._fz5, self._fz6), (self._mz5, self._mz6) = fz_row, mz_row
        if self._mz5 == 0.0 or self._mz6 == 0.0:
            raise ValueError("M_z must depend on both z pairs (C_M > 0)")
        self.exclude_rotors(failed_rotors)

    def exclude_rotors(self, rotors: Iterable[int]) -> None:
        """Allocate from now on without these rotors (1-based; an empty set restores all).

        A failed rotor removes one direction of its pair's effort (module
        :mod:`fofro_fc.rotor_limits`). Raises :class:`~fofro_fc.rotor_limits.RotorIndexError`
        for a rotor outside 1..12 and changes nothing then. Costs about 0.1 ms: call it when the
        set changes, not every step.
        """
        limits = RotorLimits.for_airframe(self.airframe, rotors)
        self.limits = limits
        self._lo = tuple(lo for lo, _ in limits.bounds)
        self._hi = tuple(hi for _, hi in limits.bounds)
        self._plain = not limits.failed and limits.idle == 0.0
        # Bounds widened by the tolerance, for the feasibility tests of the xy block.
        tol = [REL_TOL * (hi - lo + 1.0) for lo, hi in limits.bounds[:4]]
        self._lo_tol = tuple(lo - t for (lo, _), t in zip(limits.bounds, tol))
        self._hi_tol = tuple(hi + t for (_, hi), t in zip(limits.bounds, tol))
        b5, b6 = self._mz5, self._mz6
        (lo5, hi5), (lo6, hi6) = limits.bounds[4:]
        self._mz_span = (
            min(b5 * lo5, b5 * hi5) + min(b6 * lo6, b6 * hi6),
            max(b5 * lo5, b5 * hi5) + max(b6 * lo6, b6 * hi6),
        )
        self._zonotope = _Zonotope(self._torque_columns, self._lo[:4], self._hi[:4])

    @property
    def failed_rotors(self) -> frozenset[int]:
        return self.limits.failed

    def allocate(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> RotorSpeeds:
        return self.allocate_wrench(force_flu_n, torque_flu_nm).rotor_speeds

    def allocate_wrench(self, force_flu_n: Vec3, torque_flu_nm: Vec3) -> Allocation:
        c = self.finite_pair_differences(force_flu_n, torque_flu_nm)
        c1, c2, c3, c4, c5, c6 = c
        (l1, l2, l3, l4, l5, l6), (h1, h2, h3, h4, h5, h6) = self._lo, self._hi
        xy_in = l1 <= c1 <= h1 and l2 <= c2 <= h2 and l3 <= c3 <= h3 and l4 <= c4 <= h4
        z_in = l5 <= c5 <= h5 and l6 <= c6 <= h6
        if xy_in and z_in:
            speeds = speeds_33(c) if self._plain else self.limits.speeds(c)
            return Allocation(speeds, force_flu_n, torque_flu_nm, False)
        fx, fy, fz = force_flu_n
        mx, my, mz = torque_flu_nm
        xy = (c1, c2, c3, c4) if xy_in else self._desaturate_xy((c1, c2, c3, c4), fx, fy, mx, my)
        z = (c5, c6) if z_in else self._desaturate_z(fz, mz)
        efforts = (*xy, *z)
        w = matvec6(self._gamma_rows, efforts)
        return Allocation(self.limits.speeds(efforts), (w[0], w[1], w[2]), (w[3], w[4], w[5]), True)

    # -- z block ------------------------------------------------------------------------------

    def _desaturate_z(self, fz: float, mz: float) -> tuple[float, float]:
        lo5, lo6, hi5, hi6 = self._lo[4], self._lo[5], self._hi[4], self._hi[5]
        a5, a6, b5, b6 = self._fz5, self._fz6, self._mz5, self._mz6
        # 1. M_z = b5 c5 + b6 c6 over the box spans [m_lo, m_hi].
        m_lo, m_hi = self._mz_span
        m = min(max(mz, m_lo), m_hi)
        # 2. On that M_z: c6 = α + β c5, with c5 where both stay in the box; F_z linear in c5.
        alpha, beta = m / b6, -b5 / b6
        e1, e2 = (lo6 - alpha) / beta, (hi6 - alpha) / beta
        t_lo, t_hi = max(lo5, min(e1, e2)), min(hi5, max(e1, e2))
        if t_lo > t_hi:  # M_z at an end of its span: the segment is a point, up to round-off
            t_lo = t_hi = 0.5 * (t_lo + t_hi)
        slope = a5 + a6 * beta
        c5 = min(max((fz - a6 * alpha) / slope, t_lo), t_hi) if slope != 0.0 else 0.5 * (t_lo + t_hi)
        return min(max(c5, lo5), hi5), min(max(alpha + beta * c5, lo6), hi6)

    # -- xy block -----------------------------------------------------------------------------

    def _desaturate_xy(
        self, c: tuple[float, float, float, float], fx: float, fy: float, mx: float, my: float
    ) -> tuple[float, ...]:
        edge = self._zonotope.closest_edge(mx, my)
        if edge is None:
            return self._closest_force_move(c)
        return self._zonotope.fiber(edge, mx, my, self._force_xy, fx, fy)

    def _closest_force_move(self, c: Sequence[float]) -> tuple[float, ...]:
        """``c + P δ`` for the smallest δ (N) that puts it in the box; T c is the commanded
        torque, which P keeps.

        The KKT points of min ½|δ|² over the four slabs ``lo_k ≤ c_k + p_k·δ ≤ hi_k``: one
        active bound (δ its projection), or two (δ = Σ σ λ p with λ ≥ 0, σ = +1 at a lower
        bound, −1 at an upper one). At least one active bound is one that ``c`` violates
        (else δ = 0 would do better). A feasible KKT point is the optimum.
        """
        lo, hi, moves = self._lo, self._hi, self._force_moves
        lo_tol, hi_tol = self._lo_tol, self._hi_tol
        violated = [(k, lo[k] - c[k], 1.0) for k in range(4) if c[k] < lo[k]]
        violated += [(k, hi[k] - c[k], -1.0) for k in range(4) if c[k] > hi[k]]
        for k, r, _ in violated:
            px, py = moves[k]
            s = r / (px * px + py * py)
            if _outside(c, moves, s * px, s * py, lo_tol, hi_tol) <= 0.0:
                return _clamped(c, moves, s * px, s * py, lo, hi)
        vertices: list[tuple[float, float]] = []
        for k, rk, sk in violated:
            px, py = moves[k]
            for j in range(4):
                if j == k:
                    continue
                qx, qy = moves[j]
                det = px * qy - py * qx
                if abs(det) < 1e-12 * math.hypot(px, py) * math.hypot(qx, qy):
                    continue
                for rj, sj in ((lo[j] - c[j], 1.0), (hi[j] - c[j], -1.0)):
                    dx, dy = (rk * qy - rj * py) / det, (px * rj - qx * rk) / det
                    # δ = sk λk p_k + sj λj p_j: λ = diag(σ) [p_k p_j]⁻¹ δ.
                    lk, lj = sk * (qy * dx - qx * dy) / det, sj * (px * dy - py * dx) / det
                    if lk >= 0.0 and lj >= 0.0 and _outside(c, moves, dx, dy, lo_tol, hi_tol) <= 0.0:
                        return _clamped(c, moves, dx, dy, lo, hi)
                    vertices.append((dx, dy))
        # Round-off left no exact KKT point (a torque a hair inside the zonotope's boundary):
        # the least infeasible vertex, clamped.
        dx, dy = min(vertices, key=lambda d: _outside(c, moves, d[0], d[1], lo, hi))
        return _clamped(c, moves, dx, dy, lo, hi)


def _outside(c: Sequence[float], moves: Sequence[tuple[float, float]], dx: float, dy: float,
             lo: Sequence[float], hi: Sequence[float]) -> float:  # fmt: skip
    """How far ``c + P δ`` is out of the box ``[lo, hi]``, at most (≤ 0: inside)."""
    (p0, q0), (p1, q1), (p2, q2), (p3, q3) = moves
    a, b = c[0] + p0 * dx + q0 * dy, c[1] + p1 * dx + q1 * dy
    e, f = c[2] + p2 * dx + q2 * dy, c[3] + p3 * dx + q3 * dy
    return max(lo[0] - a, a - hi[0], lo[1] - b, b - hi[1], lo[2] - e, e - hi[2], lo[3] - f, f - hi[3])


def _clamped(c: Sequence[float], moves: Sequence[tuple[float, float]], dx: float, dy: float,
             lo: Sequence[float], hi: Sequence[float]) -> tuple[float, float, float, float]:  # fmt: skip
    """``c + P δ`` clamped into the box (a correction of round-off size)."""
    (p0, q0), (p1, q1), (p2, q2), (p3, q3) = moves
    return (
        min(max(c[0] + p0 * dx + q0 * dy, lo[0]), hi[0]),
        min(max(c[1] + p1 * dx + q1 * dy, lo[1]), hi[1]),
        min(max(c[2] + p2 * dx + q2 * dy, lo[2]), hi[2]),
        min(max(c[3] + p3 * dx + q3 * dy, lo[3]), hi[3]),
    )


class _Edge:
    """One edge of the torque zonotope, from ``start`` along ``direction`` (both N·m).

    ``normal`` is its outward unit normal, ``offset`` = normal · start. ``c_start`` and
    ``c_end`` are the pair efforts at its two ends; only the ``members`` (the pairs whose
    generators are parallel to this edge) differ between them.
    """

    __slots__ = ("c_end", "c_start", "direction", "members", "normal", "offset", "start")

    def __init__(self, start: tuple[float, float], direction: tuple[float, float],
                 c_start: list[float], c_end: list[float], members: tuple[int, ...]) -> None:  # fmt: skip
        self.start, self.direction = start, direction
        length = math.hypot(*direction)
        self.normal = (direction[1] / length, -direction[0] / length)  # right side: outward (CCW)
        self.offset = self.normal[0] * start[0] + self.normal[1] * start[1]
        self.c_start, self.c_end, self.members = tuple(c_start), tuple(c_end), members


class _Zonotope:
    """The torques (M_x, M_y) that pair efforts c1..c4 within their box can make.

    ``{Σ_k g_k c_k : lo ≤ c ≤ hi}`` with g_k the torque column of pair k: a centre plus the
    segments ``[-G_k, G_k]``, G_k = g_k (hi_k − lo_k)/2. Its boundary, counter-clockwise, adds
    2G_k in order of direction angle (directions folded into [0, π)) and then subtracts them in
    the same order; parallel generators share an edge.
    """

    def __init__(
        self, columns: Sequence[tuple[float, float]], lo: Sequence[float], hi: Sequence[float]
    ) -> None:
        self.size = max(math.hypot(*g) * (h - low) for g, low, h in zip(columns, lo, hi)) + 1.0
        groups: list[tuple[float, list[tuple[int, int]]]] = []  # (angle, [(pair, sign)])
        for k, (gx, gy) in enumerate(columns):
            if hi[k] <= lo[k]:
                continue  # a pair with both rotors failed: a fixed effort, no generator
            sign = 1 if gy > 0.0 or (gy == 0.0 and gx > 0.0) else -1
            angle = math.atan2(sign * gy, sign * gx)
            for g_angle, members in groups:
                if abs(math.sin(angle - g_angle)) < 1e-12:  # parallel; near 0 and π, opposite
                    members.append((k, sign if math.cos(angle - g_angle) > 0.0 else -sign))
                    break
            else:
                groups.append((angle, [(k, sign)]))
        groups.sort()
        # t = +1 puts pair k at hi when its generator was not flipped, at lo when it was.
        plus = [hi[k] for k in range(4)]
        minus = [lo[k] for k in range(4)]
        for _, members in groups:
            for k, sign in members:
                if sign < 0:
                    plus[k], minus[k] = lo[k], hi[k]
        c = list(minus)
        point = _torque(columns, c)
        self.edges: list[_Edge] = []
        for flip in (plus, minus):
            for _, members in groups:
                c_end = list(c)
                for k, _sign in members:
                    c_end[k] = flip[k]
                end = _torque(columns, c_end)
                self.edges.append(_Edge(point, (end[0] - point[0], end[1] - point[1]), c, c_end,
                                        tuple(k for k, _ in members)))  # fmt: skip
                c, point = c_end, end
        self.columns = columns
        self.lo, self.hi = lo, hi
        # Fewer than two directions: a segment or a point, with no inside.
        self.flat = len(groups) < 2
        tol = REL_TOL * self.size
        self.inner = tuple((e.normal[0], e.normal[1], e.offset - tol) for e in self.edges)

    def closest_edge(self, mx: float, my: float) -> tuple[_Edge, float] | None:
        """None if (mx, my) is inside by more than the tolerance, else the closest boundary
        point as (edge, t ∈ [0, 1] along it)."""
        tol = REL_TOL * self.size
        if not self.flat:
            for nx, ny, limit in self.inner:
                if nx * mx + ny * my > limit:
                    break
            else:
                return None  # inside every edge by more than the tolerance
        best: tuple[float, _Edge, float] | None = None
        for e in self.edges:
            if not self.flat and e.normal[0] * mx + e.normal[1] * my <= e.offset - tol:
                continue
            dx, dy = e.direction
            length2 = dx * dx + dy * dy
            rx, ry = mx - e.start[0], my - e.start[1]
            t = min(max((rx * dx + ry * dy) / length2, 0.0), 1.0) if length2 > 0.0 else 0.0
            ex, ey = rx - t * dx, ry - t * dy
            d2 = ex * ex + ey * ey
            if best is None or d2 < best[0]:
                best = (d2, e, t)
        if best is None:
            return None
        inside = not self.flat and all(
            e.normal[0] * mx + e.normal[1] * my <= e.offset + tol for e in self.edges
        )
        if inside and best[0] > tol * tol:
            return None
        return best[1], best[2]

    def fiber(self, edge_t: tuple[_Edge, float], mx: float, my: float, force_rows: Sequence[Sequence[float]],
              fx: float, fy: float) -> tuple[float, ...]:  # fmt: skip
        """The box point making the boundary torque at ``edge_t`` with the force closest to
        (fx, fy). One member: that point is unique. Two parallel members a, b: they trade off
        along a segment, on which the force is linear in c_a."""
        edge, t = edge_t
        c = [s + t * (e - s) for s, e in zip(edge.c_start, edge.c_end)]
        if len(edge.members) == 1 or t in (0.0, 1.0):
            return tuple(c)
        if len(edge.members) != 2:
            raise ValueError("three parallel torque generators: Γ would be singular")
        a, b = edge.members
        ga, gb = self.columns[a], self.columns[b]
        # g_b = γ g_a; keep γ_a c_a + γ_b c_b (their torque along g_a) fixed.
        axis = 0 if abs(ga[0]) >= abs(ga[1]) else 1
        gamma = gb[axis] / ga[axis]
        total = c[a] + gamma * c[b]
        lo, hi = self.lo, self.hi
        e1, e2 = total - gamma * lo[b], total - gamma * hi[b]
        ca_lo, ca_hi = max(lo[a], min(e1, e2)), min(hi[a], max(e1, e2))
        if ca_lo > ca_hi:
            ca_lo = ca_hi = 0.5 * (ca_lo + ca_hi)
        # Force along the segment: F(c) + (F_a − F_b/γ) (c_a − c[a]).
        da = (force_rows[0][a] - force_rows[0][b] / gamma, force_rows[1][a] - force_rows[1][b] / gamma)
        f0 = [sum(force_rows[r][k] * c[k] for k in range(4)) for r in range(2)]
        d2 = da[0] * da[0] + da[1] * da[1]
        step = ((fx - f0[0]) * da[0] + (fy - f0[1]) * da[1]) / d2 if d2 > 0.0 else 0.0
        ca = min(max(c[a] + step, ca_lo), ca_hi)
        c[a], c[b] = ca, min(max((total - ca) / gamma, lo[b]), hi[b])
        return tuple(c)


def _torque(columns: Sequence[tuple[float, float]], c: Sequence[float]) -> tuple[float, float]:
    return (sum(g[0] * ck for g, ck in zip(columns, c)), sum(g[1] * ck for g, ck in zip(columns, c)))
