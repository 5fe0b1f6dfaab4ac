"""An independent implementation of the paper's Section VI closed loop, for the tests to check
FOFRO against.

Written from the paper's equations in matrix form with numpy and scipy, sharing no code with
the packages under test: Γ₀ from (3), (4), (17); the STSMC laws (45)/(47) and (56)/(58); the
allocation (23)/(33); the prefilter (71)-(72) discretised by ``scipy.signal.cont2discrete``
and run by ``scipy.signal.dlsim``; Euler 1-2-3 commands (63)-(70) through ``scipy.spatial``;
the rigid body (13)-(16) with the disturbances (76), integrated by classic RK4 over a
zero-order hold (Section VI, ERRATA 16). The numbers are the paper's Section VI values,
written here again: a changed airframe file or gain table must not change what is expected.

Every function takes arrays with any leading (batch) shape, so that :func:`replay_steps`
checks every step of a recorded run at once.

Why step by step, from each recorded state, rather than a second free flight: each step is
the same arithmetic in another order, so one step's results differ by round-off only. Two free
flights agree as long (measured: 1e-13 m over the 12 s of Section VI) until a component of a
sliding variable lands within round-off of zero and sgn(·) of (47)/(58) flips in one run and
not in the other; from then on they chatter differently, µm apart, and a change of evaluation
order anywhere (a refactor) can set that off. Replayed step by step nothing accumulates, and
the comparison stays at round-off whatever the order of operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.spatial.transform import Rotation

# Section VI.
MASS_KG = 5.3
GRAVITY_MPS2 = 9.807
C_T, C_M = 0.5, 0.3  # (17)
L1_M, L2_M = 0.35, 0.15  # (4)
J_KGM2 = np.array([[2.5, 0.50, -0.84], [0.50, 2.5, 0.52], [-0.84, 0.52, 1.7]])  # (75)
DRAG_NSPM = np.array([0.25, 0.25, 0.75])  # C_DX, C_DY, C_DZ of (76)
SLIDING = np.array([7.0, 7.0, 7.0])  # c
C = 7.0  # the same c on every axis
K1 = np.array([17.73, 17.73, 25.49])  # k_1i = k'_1i
K2 = np.array([70.0, 70.0, 150.0])  # k_2i = k'_2i
PREFILTER_ORDER, CUTOFF_HZ = 3, 1.0  # p, f_c of (71)
TAU_S = 1.0 / (2.0 * math.pi * CUTOFF_HZ)
DT_S = 0.001
ROTOR_PAIRS = ((1, 3), (5, 7), (2, 4), (6, 8), (9, 11), (10, 12))  # (22), 1-based

# The chatter scale of the discretised super-twisting law, per axis: one zero-order-held step
# of −k₁ S/‖S‖^½ moves S by k₁ dt ‖S‖^½, which exceeds S itself below ‖S‖ = (k₁ dt)². Outside
# that band each step shrinks S; inside it the step overshoots and S flips sign: the law holds
# S at that scale, not at zero (it is O(dt²), as for any second-order sliding mode).
CHATTER = (K1 * DT_S) ** 2  # 3.1e-4, 3.1e-4, 6.5e-4

J_INV = np.linalg.inv(J_KGM2)
I3 = np.eye(3)
WEIGHT_ENU_N = np.array([0.0, 0.0, -MASS_KG * GRAVITY_MPS2])  # W of (5)


def first_order_bound(
    error: np.ndarray, drive: np.ndarray, rate: float, t: np.ndarray, t0: float
) -> np.ndarray:
    """The comparison bound for ė = −rate·e + u, per column, for t ≥ t0:
    |e(t)| ≤ e^{−rate(t−t0)}|e(t0)| + sup_{[t0,t]}|u|/rate. The sliding surfaces make the
    tracking errors such filters of the sliding variables: P_e of S' by (56)/(62), and |q_e|
    of |S| by (45) with the error kinematics."""
    after = t >= t0
    start = np.abs(error[after][0])
    decay = np.exp(-rate * (t[after] - t0))[:, None]
    return decay * start + np.maximum.accumulate(np.abs(drive[after]), axis=0) / rate


def mv(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Matrix times vector over leading axes: (..., n, k) @ (..., k) → (..., n)."""
    return (m @ v[..., None])[..., 0]


def cross_matrix(a) -> np.ndarray:
    """Eq. (2): a× as a matrix, (..., 3) → (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    m = np.zeros((*a.shape[:-1], 3, 3))
    m[..., 0, 1], m[..., 0, 2], m[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    m[..., 1, 0], m[..., 2, 0], m[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    return m


def dcm(q) -> np.ndarray:
    """Eq. (1): ᴳCᴮ = (q0² − qᵀq) I + 2 q qᵀ + 2 q0 q× of a unit quaternion (scalar first)."""
    q = np.asarray(q, dtype=float)
    q0, v = q[..., 0, None, None], q[..., 1:]
    vv = (v * v).sum(-1)[..., None, None]
    return (q0 * q0 - vv) * I3 + 2.0 * v[..., :, None] * v[..., None, :] + 2.0 * q0 * cross_matrix(v)


def left_product_matrix(a) -> np.ndarray:
    """[a⊗]: the 4×4 matrix with a ⊗ b = [a⊗] b (Hamilton product, scalar first)."""
    a = np.asarray(a, dtype=float)
    a0, a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    rows = [[a0, -a1, -a2, -a3], [a1, a0, -a3, a2], [a2, a3, a0, -a1], [a3, -a2, a1, a0]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def quat_multiply(a, b) -> np.ndarray:
    return mv(left_product_matrix(a), np.asarray(b, dtype=float))


def quat_conjugate(q) -> np.ndarray:
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def wrench_eq3_eq4(omega, ct=C_T, cm=C_M, l1=L1_M, l2=L2_M) -> np.ndarray:
    """Body force and torque (FLU) of 12 rotor speeds: eqs. (3), (4) with (17), as printed
    (1-based rotor numbers)."""
    F = {i + 1: ct * omega[i] ** 2 for i in range(12)}
    tau = {i + 1: cm * omega[i] ** 2 for i in range(12)}
    return np.array([
        -(F[1] - F[3] + F[5] - F[7]),
        -(F[2] - F[4] + F[6] - F[8]),
        -(F[9] + F[10] - F[11] - F[12]),
        tau[1] - tau[3] - tau[5] + tau[7] + (F[2] - F[4]) * l1 - (F[6] - F[8]) * l2,
        -tau[2] + tau[4] + tau[6] - tau[8] - (F[1] - F[3]) * l1 + (F[5] - F[7]) * l2,
        tau[9] - tau[10] - tau[11] + tau[12],
    ])  # fmt: skip


def gamma0(ct=C_T, cm=C_M, l1=L1_M, l2=L2_M) -> np.ndarray:
    """Γ₀ (19) column by column: the wrench of one rotor at unit Ω² (ERRATA 2)."""
    return np.column_stack([wrench_eq3_eq4(np.eye(12)[i], ct, cm, l1, l2) for i in range(12)])


GAMMA0 = gamma0()
GAMMA = GAMMA0[:, [j - 1 for j, _ in ROTOR_PAIRS]]  # (22): the first rotor of each pair
# Γ⁻¹ once, as (23) writes it: its block zeros come out exact (a pivoting solve per step would
# leave round-off there, and in a calm run ∫sgn(S) of (47)/(58) turns a 1e-17 into a torque).
GAMMA_INV = np.linalg.inv(GAMMA)


def allocate(wrench) -> np.ndarray:
    """(23) + (33): c = Γ⁻¹ w; Ω_j = √c if c ≥ 0, else Ω_{j+2} = √−c. (..., 6) → (..., 12)."""
    c = mv(GAMMA_INV, np.asarray(wrench, dtype=float))
    omega = np.zeros((*c.shape[:-1], 12))
    for i, (j, k) in enumerate(ROTOR_PAIRS):
        root = np.sqrt(np.abs(c[..., i]))
        omega[..., j - 1] = np.where(c[..., i] >= 0.0, root, 0.0)
        omega[..., k - 1] = np.where(c[..., i] >= 0.0, 0.0, root)
    return omega


def paper_position_command(t: float) -> np.ndarray:
    """Raw P_d of (73), ENU, m."""
    return np.array([0.0, 0.0, 20.0]) if t < 5.0 else np.array([5.0 * t, 25.0 * math.cos(t - 5.0), 20.0])


def paper_euler_command(t: float) -> np.ndarray:
    """Raw θ_d of (74): Euler 1-2-3 (φ, θ, ψ), rad."""
    if t < 2.5:
        return np.zeros(3)
    return np.array([0.0, 0.5 * math.pi, 0.0 if t < 5.0 else 0.25 * math.pi * (t - 5.0)])


def prefilter_system(order: int = PREFILTER_ORDER, tau: float = TAU_S, dt: float = DT_S):
    """(71): 1/(τs+1)^p with state [x_f, ẋ_f, ẍ_f, …] (all of it the output), discretised
    with a zero-order hold on the command."""
    den = np.poly1d([tau, 1.0]) ** order
    a = np.zeros((order, order))
    a[:-1, 1:] = np.eye(order - 1)
    a[-1] = -den.coeffs[::-1][:-1] / den.coeffs[0]
    b = np.zeros((order, 1))
    b[-1, 0] = 1.0 / den.coeffs[0]
    return signal.cont2discrete((a, b, np.eye(order), np.zeros((order, 1))), dt, method="zoh")


def euler123_reference(angles, rates, accelerations):
    """Q_d, ω_d, ω̇_d of (63)-(70) (ERRATA 7-9): Q_d = q_x(φ) ⊗ q_y(θ) ⊗ q_z(ψ), ω_d = T θ̇_d
    in the desired frame with T(θ, ψ) of (65), ω̇_d = Ṫ θ̇_d + T θ̈_d. Arrays (n, 3)."""
    theta, psi = angles[:, 1], angles[:, 2]
    xyzw = Rotation.from_euler("XYZ", angles).as_quat()  # intrinsic x, then y, then z
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    zero, one = np.zeros_like(theta), np.ones_like(theta)

    def matrix(rows):
        return np.moveaxis(np.array(rows), (0, 1), (-2, -1))

    t = matrix([[cp * ct, sp, zero], [-ct * sp, cp, zero], [st, zero, one]])
    dt_dtheta = matrix([[-cp * st, zero, zero], [st * sp, zero, zero], [ct, zero, zero]])
    dt_dpsi = matrix([[-sp * ct, cp, zero], [-ct * cp, -sp, zero], [zero, zero, zero]])
    t_dot = dt_dtheta * rates[:, 1, None, None] + dt_dpsi * rates[:, 2, None, None]
    return xyzw[:, [3, 0, 1, 2]], mv(t, rates), mv(t_dot, rates) + mv(t, accelerations)


@dataclass
class References:
    """The smoothed references of every step k = 0..n-1 (open loop: they never see the state)."""

    p_d: np.ndarray  # (n, 3) ENU, m
    v_d: np.ndarray
    a_d: np.ndarray
    q_d: np.ndarray  # (n, 4), desired → ENU
    omega_d: np.ndarray  # (n, 3), desired frame
    omega_dot_d: np.ndarray


def section_vi_references(steps: int) -> References:
    """Raw (73)-(74) sampled at t_k and held over the step, filtered by (71) from rest at the
    initial state (ERRATA 13), then (68)-(70)."""
    system = prefilter_system()
    t = np.arange(steps) * DT_S
    commands = np.array([[*paper_position_command(tk), *paper_euler_command(tk)] for tk in t])
    # dlsim's output at k is the state at k: it depends on the commands before t_k only.
    filtered = np.stack([signal.dlsim(system, commands[:, i])[1] for i in range(6)], axis=-1)
    x, v, a = filtered[:, 0], filtered[:, 1], filtered[:, 2]  # (steps, 6) each
    q_d, w_d, dw_d = euler123_reference(x[:, 3:], v[:, 3:], a[:, 3:])
    return References(x[:, :3], v[:, :3], a[:, :3], q_d, w_d, dw_d)


def sgn_integral(sliding: np.ndarray) -> np.ndarray:
    """∫sgn(S) before each step: forward Euler, advanced after each step's control (ERRATA 16),
    sgn(0) = 0 (ERRATA 10). (n, 3) → (n, 3)."""
    return np.concatenate([np.zeros((1, 3)), np.cumsum(np.sign(sliding[:-1]) * DT_S, axis=0)])


def stsmc_term(s: np.ndarray, integral: np.ndarray, k1=K1, k2=K2) -> np.ndarray:
    """(47)/(58): −K₁ S/‖S‖^½ − K₂ ∫sgn(S), with the Euclidean norm of the 3-vector (ERRATA 10)."""
    norm = np.linalg.norm(s, axis=-1, keepdims=True)
    root = np.sqrt(np.where(norm > 0.0, norm, 1.0))
    return -k1 * np.where(norm > 0.0, s / root, 0.0) - k2 * integral


def attitude_law(q, omega, q_d, omega_d, omega_dot_d, integral, c=SLIDING, k1=K1, k2=K2, j=J_KGM2):
    """(36), (39), (45), (47): M_a and S. Hemisphere q0e ≥ 0 (ERRATA 15)."""
    omega_d, omega_dot_d = np.asarray(omega_d, dtype=float), np.asarray(omega_dot_d, dtype=float)
    q_e = quat_multiply(quat_conjugate(q_d), q)
    q_e = np.where(q_e[..., :1] < 0.0, -q_e, q_e)
    r_et = np.swapaxes(dcm(q_e), -1, -2)
    w = np.asarray(omega, dtype=float)
    w_e = w - mv(r_et, omega_d)
    s = w_e + c * q_e[..., 1:]
    bracket = (
        mv(np.swapaxes(dcm(q_e) @ cross_matrix(w_e), -1, -2), omega_d) + mv(r_et, omega_dot_d)
        - 0.5 * c * mv(q_e[..., :1, None] * I3 + cross_matrix(q_e[..., 1:]), w_e)
        + stsmc_term(s, integral, k1, k2)
    )  # fmt: skip
    return mv(cross_matrix(w) @ j, w) + mv(j, bracket), s


def position_law(p, v, q, p_d, v_d, a_d, integral, c=SLIDING, k1=K1, k2=K2, m=MASS_KG, g=GRAVITY_MPS2):
    """(56), (58): F_a = ᴮCᴳ[−W + m(P̈_d − C Ṗ_e + F_a,N)] with W = (0, 0, −mg) of (5); and S'."""
    p_e, v_e = np.asarray(p) - p_d, np.asarray(v) - v_d
    s = v_e + c * p_e
    weight = np.array([0.0, 0.0, -m * g])
    inner = -weight + m * (np.asarray(a_d) - c * v_e + stsmc_term(s, integral, k1, k2))
    return mv(np.swapaxes(dcm(q), -1, -2), inner), s


def derivative(t, x, wrench, disturbances: bool = True) -> np.ndarray:
    """(13)-(16) with (76): x = [P, V, Q, ω] (ENU, ENU, body → ENU, FLU), (..., 13)."""
    t = np.asarray(t, dtype=float)[..., None]
    v, q, w = x[..., 3:6], x[..., 6:10], x[..., 10:13]
    d = np.concatenate([np.sin(t), np.cos(t), -np.sin(t)], axis=-1) * disturbances
    d_f = d - DRAG_NSPM * v * disturbances
    acc = (mv(dcm(q), wrench[..., :3]) + WEIGHT_ENU_N + d_f) / MASS_KG  # (13), ERRATA 1
    omega4 = np.concatenate([np.zeros_like(w[..., :1]), w], axis=-1)
    q_dot = 0.5 * mv(left_product_matrix(q), omega4)  # (14)-(15)
    w_dot = mv(J_INV, wrench[..., 3:] + d - mv(cross_matrix(w), mv(J_KGM2, w)))  # (16)
    return np.concatenate([v, acc, q_dot, w_dot], axis=-1)


def rk4_step(t, x, wrench, disturbances: bool = True, h=DT_S) -> np.ndarray:
    """Classic RK4 with the wrench held over the step; Q renormalised (RK4 drifts its norm by
    O(h⁵) per step)."""
    k1 = derivative(t, x, wrench, disturbances)
    k2 = derivative(t + h / 2, x + h / 2 * k1, wrench, disturbances)
    k3 = derivative(t + h / 2, x + h / 2 * k2, wrench, disturbances)
    k4 = derivative(t + h, x + h * k3, wrench, disturbances)
    new = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    new[..., 6:10] /= np.linalg.norm(new[..., 6:10], axis=-1, keepdims=True)
    return new


def control(state, ref: References, k, int_att, int_pos):
    """Both laws at steps ``k`` from ``state``: (wrench (..., 6), S (..., 3), S' (..., 3))."""
    force, s_p = position_law(
        state[..., :3], state[..., 3:6], state[..., 6:10], ref.p_d[k], ref.v_d[k], ref.a_d[k], int_pos
    )
    torque, s = attitude_law(
        state[..., 6:10], state[..., 10:13], ref.q_d[k], ref.omega_d[k], ref.omega_dot_d[k], int_att
    )
    return np.concatenate([force, torque], axis=-1), s, s_p


@dataclass
class StepCheck:
    """A recorded run replayed step by step through the model: what the model computes from
    each recorded state, to compare with what was recorded."""

    ref: References
    wrench: np.ndarray  # (n, 6) the laws at each recorded state and reference
    sliding: np.ndarray  # (n, 6)
    thrust_n: np.ndarray  # (n, 12) C_T Ω² of the allocation of each recorded wrench
    next_state: np.ndarray  # (n-1, 13) RK4 from each recorded state under its recorded rotor speeds


def replay_steps(state: np.ndarray, sliding: np.ndarray, wrench: np.ndarray, rotor_speeds: np.ndarray,
                 disturbances: bool = True) -> StepCheck:  # fmt: skip
    """Each step of a recorded Section VI run from its own recorded inputs. Arrays over the
    steps k = 0..n-1 of 1 ms: the 13-element state [P, V, Q, ω] (ENU, ENU, body → ENU, FLU),
    S then S' (6), F_a then M_a (6, FLU) and the 12 rotor speeds. The integrals of (47)/(58)
    come from the recorded S and S'."""
    n = len(state)
    ref = section_vi_references(n)
    k = np.arange(n)
    model_wrench, s, s_p = control(state, ref, k, sgn_integral(sliding[:, :3]), sgn_integral(sliding[:, 3:]))
    thrust = C_T * allocate(wrench) ** 2
    nxt = rk4_step(k[:-1] * DT_S, state[:-1], mv(GAMMA0, rotor_speeds[:-1] ** 2), disturbances)
    return StepCheck(ref, model_wrench, np.concatenate([s, s_p], axis=-1), thrust, nxt)
