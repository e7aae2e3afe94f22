"""pinocchio (backend) and MuJoCo (plant) agree on JIMI's rigid-body dynamics.

1,000 random states per mount; errors are relative to the largest entry of MuJoCo's value,
so the bound reads "agree to 12 digits" whatever the units.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from backend.robot.dynamics import JimiDynamics
from backend.robot.scenario import Mount, Scenario
from sim.jimi_plant import JimiPlant

N_STATES = 1000
REL_TOL = 1e-12


def _rel(mine: np.ndarray, truth: np.ndarray) -> float:
    return float(np.abs(mine - truth).max() / max(np.abs(truth).max(), 1e-300))


def _states(nv: int, seed: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    for _ in range(N_STATES):
        # Wide ranges on purpose: the models must agree beyond the joint limits too.
        yield rng.uniform(-3.0, 3.0, nv), rng.uniform(-8.0, 8.0, nv)


@pytest.fixture(scope="module", params=list(Mount), ids=lambda m: m.value)
def pair(request: pytest.FixtureRequest) -> tuple[JimiDynamics, JimiPlant]:
    scenario = Scenario(request.param)
    return JimiDynamics(scenario=scenario), JimiPlant.generated(scenario=scenario)


def agreement(dyn: JimiDynamics, plant: JimiPlant, seed: int = 0) -> dict[str, float]:
    """Largest relative error of each quantity over the random states."""
    data = dyn.create_data()
    worst = dict.fromkeys(("M", "bias", "g", "J_foot", "Jdot_v", "p_foot", "com", "h"), 0.0)

    def record(key: str, mine: np.ndarray, truth: np.ndarray) -> None:
        worst[key] = max(worst[key], _rel(mine, truth))

    for q, v in _states(dyn.nv, seed):
        plant.set_state(q, v)
        terms = dyn.terms(data, q, v)
        record("M", terms.mass_matrix, plant.mass_matrix())
        record("bias", terms.coriolis_v + terms.gravity, plant.bias_forces())
        record("J_foot", dyn.world_J_foot(data, q), plant.world_J_foot())
        record("Jdot_v", dyn.world_Jdot_v_foot(data, q, v), plant.world_Jdot_v_foot())
        record("p_foot", dyn.world_p_foot(data, q), plant.data.site("foot").xpos)
        record("com", terms.world_p_com, plant.world_p_com())
        record("h", terms.centroidal_momentum, plant.centroidal_momentum())
        plant.set_state(q, np.zeros(dyn.nv))
        record("g", terms.gravity, plant.bias_forces())
    return worst


def test_mass_matrix_bias_jacobians_com_and_momentum_agree(
    pair: tuple[JimiDynamics, JimiPlant],
) -> None:
    worst = agreement(*pair)
    assert max(worst.values()) < REL_TOL, worst


def test_single_queries_equal_the_one_pass_terms(pair: tuple[JimiDynamics, JimiPlant]) -> None:
    dyn, _ = pair
    data = dyn.create_data()
    for q, v in list(_states(dyn.nv, 1))[:50]:
        terms = dyn.terms(data, q, v)
        m = dyn.mass_matrix(data, q)
        np.testing.assert_allclose(m, terms.mass_matrix, rtol=0, atol=1e-14)
        # The bindings fill the lower triangle (C++ crba fills only the upper): guard it.
        assert np.array_equal(m, m.T) and np.array_equal(terms.mass_matrix, terms.mass_matrix.T)
        np.testing.assert_allclose(
            dyn.bias_forces(data, q, v), terms.coriolis_v + terms.gravity, rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(dyn.coriolis_v(data, q, v), terms.coriolis_v, atol=1e-12)
        np.testing.assert_allclose(dyn.gravity(data, q), terms.gravity, atol=1e-12)
        np.testing.assert_allclose(dyn.world_p_com(data, q), terms.world_p_com, atol=1e-15)
        np.testing.assert_allclose(
            dyn.centroidal_momentum(data, q, v), terms.centroidal_momentum, atol=1e-13
        )
    assert not terms.mass_matrix.flags.writeable and not terms.gravity.flags.writeable


def test_rnea_reproduces_mujoco_accelerations(pair: tuple[JimiDynamics, JimiPlant]) -> None:
    """tau = rnea(q, v, qdd) applied in MuJoCo (no contact, no limits) gives back qdd."""
    dyn, plant = pair
    saved = plant.model.opt.disableflags
    plant.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | (
        mujoco.mjtDisableBit.mjDSBL_LIMIT
    )
    data = dyn.create_data()
    rng = np.random.default_rng(2)
    damping = plant.model.dof_damping[plant.state_map.dof_index]
    worst = 0.0
    try:
        for q, v in _states(dyn.nv, 3):
            qdd = rng.uniform(-20.0, 20.0, dyn.nv)
            tau = dyn.inverse_dynamics(data, q, v, qdd)
            plant.set_state(q, v)
            # MuJoCo adds the joint damping -b v as a passive force: cancel it.
            _, applied = plant.state_map.to_mujoco(q, tau + damping * v)
            plant.data.qfrc_applied[:] = applied
            mujoco.mj_forward(plant.model, plant.data)
            worst = max(worst, _rel(plant.data.qacc[plant.state_map.dof_index], qdd))
    finally:
        plant.data.qfrc_applied[:] = 0.0
        plant.model.opt.disableflags = saved
    assert worst < REL_TOL


def test_armature_is_counted_on_both_sides(pair: tuple[JimiDynamics, JimiPlant]) -> None:
    dyn, plant = pair
    armature = plant.model.dof_armature[plant.state_map.dof_index]
    assert np.array_equal(np.asarray(dyn.model.armature), armature)
    assert armature[-2:] == pytest.approx([2.5e-5 * 17**2] * 2, rel=1e-15)


def test_total_mass_is_the_same(pair: tuple[JimiDynamics, JimiPlant]) -> None:
    dyn, plant = pair
    body = plant.model.body("body").id
    assert dyn.total_mass_kg == pytest.approx(float(plant.model.body_subtreemass[body]), abs=1e-13)
    assert dyn.total_mass_kg == pytest.approx(8.3, abs=1e-12)
