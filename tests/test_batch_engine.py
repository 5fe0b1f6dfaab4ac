"""The batched pieces (fofro_fc.batch, sim_bridge.batch_plant) against their scalar
counterparts: every vehicle of a batch must compute exactly what the scalar code computes,
bit for bit, since one flipped sgn(S) changes a sliding-mode trajectory."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fofro_core import airframe as airframe_mod
from fofro_core import soa
from fofro_core.constants import DT_S
from fofro_core.disturbances import Disturbances
from fofro_core.quaternion import normalized
from fofro_fc.batch.control import BatchPoseController
from fofro_fc.batch.reference import BatchEulerReferenceGenerator, BatchReference
from fofro_fc.control import PoseController, paper_attitude_gains, paper_position_gains
from fofro_fc.reference import EulerReferenceGenerator, Reference
from sim_bridge.batch_plant import BatchPlantModel, BatchRigidBodyPlant
from sim_bridge.plant import RigidBodyPlant

DT = DT_S


def airframes(rng: np.random.Generator, n: int, motors: bool = False) -> list[airframe_mod.Airframe]:
    """n airframes around the paper's, each quantity off by up to ±20 %; with ``motors``,
    every other one with a speed limit and an idle (sim_bridge.motors)."""
    base = airframe_mod.paper()
    out = []
    for _ in range(n):
        f = rng.uniform(0.8, 1.2, 7)
        j = [list(r) for r in base.inertia_kgm2]
        for i in range(3):
            j[i][i] *= f[i]
        out.append(
            dataclasses.replace(
                base,
                mass_kg=base.mass_kg * f[3],
                thrust_coefficient=base.thrust_coefficient * f[4],
                torque_coefficient=base.torque_coefficient * f[5],
                arm_top_m=base.arm_top_m * f[6],
                inertia_kgm2=tuple(tuple(r) for r in j),
            )
        )
        if motors and len(out) % 2:
            out[-1] = dataclasses.replace(out[-1], omega_max=20.0, omega_min=3.0)
    return out


def random_state(rng: np.random.Generator) -> list[float]:
    q = normalized(tuple(rng.normal(size=4)))
    return [*rng.normal(0, 5, 3), *rng.normal(0, 2, 3), *q, *rng.normal(0, 1, 3)]


def test_plant_matches_scalar_bit_for_bit():
    rng = np.random.default_rng(7)
    n = 5
    afs = airframes(rng, n, motors=True)
    dists = [
        Disturbances(
            drag_coefficients=tuple(rng.uniform(0.1, 1.0, 3)),
            force_amplitude_n=float(rng.uniform(0.5, 2)),
            torque_amplitude_nm=float(rng.uniform(0.5, 2)),
        )
        for _ in range(n)
    ]
    states = [random_state(rng) for _ in range(n)]
    scalar = [RigidBodyPlant(af, s, d, dt_s=DT, t0_s=0.3) for af, s, d in zip(afs, states, dists)]
    batch = BatchRigidBodyPlant(BatchPlantModel.from_members(afs, dists), np.array(states).T, DT, t0_s=0.3)
    for _ in range(200):
        speeds = rng.uniform(0.0, 30.0, (12, n))
        for i, plant in enumerate(scalar):
            plant.step(speeds[:, i].tolist())
        pairs = np.stack((speeds[[0, 4, 1, 5, 8, 9]], speeds[[2, 6, 3, 7, 10, 11]]))
        batch.step(pairs)
    got = batch.state.stacked()
    for i, plant in enumerate(scalar):
        np.testing.assert_array_equal(got[:, i], plant.state)
    assert batch.t_s == scalar[0].t_s


def test_reference_matches_scalar_bit_for_bit():
    rng = np.random.default_rng(3)
    m = 4
    starts = rng.normal(0, 3, (6, m))
    scalar = [
        EulerReferenceGenerator(tuple(starts[:3, j]), tuple(starts[3:, j]), 3, 1.0, DT) for j in range(m)
    ]
    batch = BatchEulerReferenceGenerator(starts[:3], starts[3:], 3, 1.0, DT)
    shared = BatchEulerReferenceGenerator(starts[:3, :1], starts[3:, :1], 3, 1.0, DT)
    for _ in range(300):
        cmd = rng.normal(0, 2, (6, m))
        refs = [g.step(tuple(cmd[:3, j]), tuple(cmd[3:, j])) for j, g in enumerate(scalar)]
        got = batch.step(cmd[:3], cmd[3:])
        one = shared.step(cmd[:3, :1], cmd[3:, :1])  # the float path for a shared reference
        for j, ref in enumerate(refs):
            for field, value in zip(Reference._fields, ref):
                np.testing.assert_array_equal(getattr(got, field)[:, j], value, err_msg=field)
        for field, value in zip(Reference._fields, refs[0]):
            np.testing.assert_array_equal(getattr(one, field)[:, 0], value, err_msg=field)


@pytest.mark.parametrize("shared_model", [True, False])
def test_controller_matches_scalar_bit_for_bit(shared_model):
    rng = np.random.default_rng(11)
    n = 6
    afs = [airframe_mod.paper()] * n if shared_model else airframes(rng, n)
    att, pos = paper_attitude_gains(), paper_position_gains()
    scalar = [PoseController(af, att, pos, DT) for af in afs]
    batch = BatchPoseController(afs[:1] if shared_model else afs, att, pos, DT, n)
    plant = BatchRigidBodyPlant(
        BatchPlantModel.from_members(afs, [Disturbances()] * n),
        np.array([random_state(rng) for _ in range(n)]).T,
        DT,
    )
    for step in range(100):
        ref = Reference(
            tuple(rng.normal(0, 5, 3)), tuple(rng.normal(0, 1, 3)), tuple(rng.normal(0, 1, 3)),
            normalized(tuple(rng.normal(size=4))), tuple(rng.normal(0, 1, 3)), tuple(rng.normal(0, 1, 3)),
        )  # fmt: skip
        if step % 7 == 0:
            ref = ref._replace(q_d=tuple(-x for x in ref.q_d))  # the far hemisphere (ERRATA 15)
        batch_ref = BatchReference(*(np.array(v, dtype=float).reshape(-1, 1) for v in ref))
        state = plant.state.stacked()
        out = batch.update(plant.state, batch_ref)
        rotors = soa.rotor_order(out.rotor_pairs)
        for i, ctl in enumerate(scalar):
            expect = ctl.update(state[:, i].tolist(), ref)
            np.testing.assert_array_equal(out.wrench[:, i], [*expect.force_flu_n, *expect.torque_flu_nm])
            np.testing.assert_array_equal(rotors[:, i], expect.rotor_speeds)
            np.testing.assert_array_equal(out.sliding[0, :, i], ctl.attitude.sliding)
            np.testing.assert_array_equal(out.sliding[1, :, i], ctl.position.sliding)
        plant.step(out.rotor_pairs)
