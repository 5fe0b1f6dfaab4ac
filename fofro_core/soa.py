"""Structure-of-arrays algebra for batched simulation: N vehicles per numpy operation.

A quantity of N vehicles is an array whose *last* axis runs over the vehicles: a 3-vector is
(3, N), a 3×3 matrix (3, 3, N). A last axis of length 1 broadcasts one value to every vehicle
(a shared model or a shared reference).

**Bit-for-bit agreement with the scalar code.** Each function evaluates, element by element,
the same IEEE operations in the same order as the scalar code it names (``a*b + c*d - e*f``
is ``((a*b) + (c*d)) - (e*f)`` in both), so a batched run reproduces a scalar run exactly:
+, −, ×, ÷ and sqrt are correctly rounded everywhere. Nothing here uses a matrix product,
whose summation order and fused multiply-adds belong to the BLAS. Subtraction may become
addition of a negated product, which is exact: ``x - y*z == x + y*(-z)``.

**Cyclic 3-vectors.** Cross products and quaternion rotations pair each component with the
next two. A 3-vector kept as five rows ``[x, y, z, x, y]`` (:class:`Cyclic`) offers those
pairings as views, ``(y, z, x)`` and ``(z, x, y)``, so ``a × b`` is
``a.yzx*b.zxy - a.zxy*b.yzx``: three operations on (3, N) instead of nine on rows.

**Speed.** For the batch sizes of a campaign (10²-10³ vehicles) a numpy call costs more in
dispatch than in arithmetic, so the hot paths take views made once (:class:`Cyclic`), write
into preallocated buffers and pass ``out`` positionally.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fofro_core.airframe import ROTOR_COUNT, ROTOR_PAIRS

multiply, add, subtract = np.multiply, np.add, np.subtract


class Cyclic:
    """A 3-vector (per vehicle) stored as rows ``[x, y, z, x, y]`` of ``rows`` (5, ...),
    with its views made once: ``xyz``, ``yzx``, ``zxy``. Call :meth:`wrap` after writing
    ``xyz`` to refresh the copies."""

    __slots__ = ("_head", "_tail", "rows", "xyz", "yzx", "zxy")

    def __init__(self, rows: np.ndarray) -> None:
        if rows.shape[0] != 5:
            raise ValueError(f"a cyclic vector has 5 rows, got {rows.shape[0]}")
        self.rows = rows
        self.xyz, self.yzx, self.zxy = rows[0:3], rows[1:4], rows[2:5]
        self._head, self._tail = rows[0:2], rows[3:5]

    @classmethod
    def empty(cls, *shape: int) -> Cyclic:
        return cls(np.empty((5, *shape)))

    def wrap(self) -> Cyclic:
        np.copyto(self._tail, self._head)
        return self


def cross(a: Cyclic, b: Cyclic, out: np.ndarray, work: np.ndarray) -> np.ndarray:
    """``a × b`` into ``out`` (3, ...): ``a_y b_z - a_z b_y`` per row; ``work`` like ``out``."""
    multiply(a.yzx, b.zxy, out)
    multiply(a.zxy, b.yzx, work)
    return subtract(out, work, out)


def rotate(q0: np.ndarray, qv: Cyclic, v: Cyclic, t: Cyclic, out: np.ndarray, work: np.ndarray) -> np.ndarray:
    """``C(Q) v`` (eq. 1) into ``out`` (3, ...), as :func:`fofro_core.quaternion.rotate`:
    ``t = 2 q × v``, then ``((v + q0 t) + q_a t_b) - q_c t_d`` per row.

    ``q0`` is the scalar part and ``qv`` the vector part of Q; ``t`` and ``work`` are
    buffers (``t`` ends holding ``2 q × v``).
    """
    tv = cross(qv, v, t.xyz, work)
    multiply(tv, 2.0, tv)
    t.wrap()
    multiply(q0, tv, out)
    add(v.xyz, out, out)
    multiply(qv.yzx, t.zxy, work)
    add(out, work, out)
    multiply(qv.zxy, t.yzx, work)
    return subtract(out, work, out)


def rotate_inverse(
    q0: np.ndarray, qv: Cyclic, v: Cyclic, t: Cyclic, out: np.ndarray, work: np.ndarray
) -> np.ndarray:
    """``C(Q)ᵀ v`` into ``out``, as :func:`fofro_core.quaternion.rotate_inverse`:
    ``t = 2 v × q``, then ``((v + q0 t) - q_a t_b) + q_c t_d`` (arguments as :func:`rotate`)."""
    tv = t.xyz
    multiply(qv.zxy, v.yzx, tv)  # tx = 2 (q3 y - q2 z)
    multiply(qv.yzx, v.zxy, work)
    subtract(tv, work, tv)
    multiply(tv, 2.0, tv)
    t.wrap()
    multiply(q0, tv, out)
    add(v.xyz, out, out)
    multiply(qv.yzx, t.zxy, work)
    subtract(out, work, out)
    multiply(qv.zxy, t.yzx, work)
    return add(out, work, out)


class MatVec:
    """``m v`` for per-vehicle matrices ``m`` (R, C, N) or one shared (R, C, 1), each row
    summed left to right as the unrolled scalar products (``j00*wx + j01*wy + j02*wz``,
    ``fofro_core.airframe.matvec6``), with its buffers made once for ``size`` vehicles.

    The matrices are kept column-major, (C, R, N), so that the partial sums run over
    contiguous (R, N) blocks.
    """

    def __init__(self, m: np.ndarray, size: int) -> None:
        rows, cols = m.shape[0], m.shape[1]
        self.m = np.broadcast_to(m, (rows, cols, size))
        self._columns_of_m = np.ascontiguousarray(self.m.transpose(1, 0, 2))
        self._products = np.empty((cols, rows, size))

    def __call__(self, v: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``out`` (R, N) = ``m v`` for ``v`` (C, N)."""
        products = multiply(self._columns_of_m, v[:, None, :], self._products)
        add(products[0], products[1], out)
        for column in products[2:]:
            add(out, column, out)
        return out


def tiled(value: np.ndarray | float, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` broadcast to ``shape`` as a new contiguous array: numpy's fast path wants
    operands of one shape, and a broadcast costs it more than the arithmetic."""
    return np.ascontiguousarray(np.broadcast_to(value, shape), dtype=float)


def dot(a: np.ndarray, b: np.ndarray, out: np.ndarray, work: np.ndarray) -> np.ndarray:
    """``a0*b0 + a1*b1 + ...`` over the first axis, left to right, into ``out``; ``work`` is
    shaped like ``a``."""
    multiply(a, b, work)
    add(work[0], work[1], out)
    for row in work[2:]:
        add(out, row, out)
    return out


def matrices(rows: Sequence[Any]) -> np.ndarray:
    """Per-vehicle matrices (each R×C) stacked as (R, C, N)."""
    return np.ascontiguousarray(np.moveaxis(np.array(rows, dtype=float), 0, -1))


# Rotor speeds of N vehicles in pair layout, shape (2, 6, N): [0, k] is rotor j and [1, k]
# rotor j+2 of the k-th pair (j, j+2) of ROTOR_PAIRS, the column order of Γ (22).
_PAIR_ROWS = [j - 1 for j, _ in ROTOR_PAIRS] + [k - 1 for _, k in ROTOR_PAIRS]
_ROTOR_FROM_PAIR = [_PAIR_ROWS.index(i) for i in range(ROTOR_COUNT)]


def rotor_order(pairs: np.ndarray) -> np.ndarray:
    """Pair-layout rotor speeds (2, 6, N) → (12, N), row i being rotor i+1."""
    return pairs.reshape(ROTOR_COUNT, -1)[_ROTOR_FROM_PAIR]


@dataclass(frozen=True)
class BatchState:
    """The 13-element plant state of N vehicles (``sim_bridge.plant``'s, ENU/FLU), as views
    of the plant's buffers, which each step updates in place.

    Attributes:
        pos_enu_m: P, (3, N).
        vel_enu_mps: V, (3, N).
        q: Q body → ENU, scalar first, (4, N).
        q0: the scalar part of Q, three equal rows (3, N), for (3, N) products.
        qv: the vector part of Q.
        omega_flu_radps: ω.
    """

    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    q: np.ndarray
    q0: np.ndarray
    qv: Cyclic
    omega_flu_radps: Cyclic

    def stacked(self) -> np.ndarray:
        """The state as (13, N) in the scalar plant's order (a copy)."""
        return np.concatenate((self.pos_enu_m, self.vel_enu_mps, self.q, self.omega_flu_radps.xyz))
