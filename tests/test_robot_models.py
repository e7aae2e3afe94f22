"""The exported model files: up to date, loadable, and quiet under random controls."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from backend.robot.export import export_models, generated_models
from backend.robot.scenario import FORCE_PLATE_TOP_M
from sim.jimi_plant import EXPORTED_MOUNTS, MODELS_DIR, load_exported

REPO = Path(__file__).resolve().parents[1]
MASS_KG = {"jimi": 8.3, "boom": 8.3, "stand": 8.3, "jimi_autonomous": 10.9}


def test_committed_model_files_equal_freshly_generated_ones() -> None:
    fresh = generated_models()
    stale = [name for name, text in fresh.items() if (MODELS_DIR / name).read_text() != text]
    assert not stale, f"run `python -m backend.robot.export` to regenerate {stale}"
    committed = {p.name for p in MODELS_DIR.iterdir() if p.suffix in (".xml", ".urdf")}
    assert committed == set(fresh)


def test_export_writes_every_file(tmp_path: Path) -> None:
    written = export_models(tmp_path / "out")
    assert {p.name for p in written} == set(generated_models())
    assert all(p.read_text() for p in written)


def test_model_files_name_no_path_of_this_machine() -> None:
    for name, text in generated_models().items():
        assert str(REPO) not in text, name
        assert str(REPO.parent) not in text, name


def test_backend_never_imports_mujoco() -> None:
    code = (
        "import sys, backend.robot, backend.robot.export, backend.robot.benchmark; "
        "sys.exit('mujoco' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0


@pytest.mark.parametrize("name", sorted(EXPORTED_MOUNTS))
def test_urdf_loads_in_pinocchio_as_the_same_chain(name: str) -> None:
    model = pin.buildModelFromUrdf(str(MODELS_DIR / f"{name}.urdf"))
    plant = load_exported(name)
    assert tuple(model.names)[1:] == plant.scenario.coordinate_names
    assert all(j.nq == 1 for j in list(model.joints)[1:])  # no cos/sin joints
    assert sum(i.mass for i in model.inertias) == pytest.approx(MASS_KG[name], abs=1e-12)
    assert model.existFrame("foot") and model.existFrame("imu")


@pytest.mark.parametrize("name", sorted(EXPORTED_MOUNTS))
def test_mjcf_loads_in_mujoco_with_sites_sensors_and_home(name: str) -> None:
    robot = mujoco.MjModel.from_xml_path(str(MODELS_DIR / f"{name}.xml"))
    assert float(robot.body_subtreemass[1]) == pytest.approx(MASS_KG[name], abs=1e-12)
    for site in ("imu", "hip", "knee", "foot"):
        assert mujoco.mj_name2id(robot, mujoco.mjtObj.mjOBJ_SITE, site) >= 0
    for sensor in ("hip_pos", "knee_vel", "imu_gyro", "imu_acc", "foot_touch"):
        assert mujoco.mj_name2id(robot, mujoco.mjtObj.mjOBJ_SENSOR, sensor) >= 0
    plant = load_exported(name)
    assert mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_GEOM, "floor") >= 0
    # At home the sole just touches the ground (the force plate on the stand).
    foot = plant.data.site("foot").xpos
    ground = FORCE_PLATE_TOP_M if name == "stand" else 0.0
    assert foot[2] - 0.02 == pytest.approx(ground, abs=1e-12)
    assert foot[0] == pytest.approx(0.0, abs=1e-12)


def test_stand_has_a_force_plate_with_force_and_torque_sensors() -> None:
    plant = load_exported("stand")
    for sensor in ("plate_force", "plate_torque"):
        assert mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_SENSOR, sensor) >= 0
    assert plant.model.nq == 2 and plant.model.body("force_plate").jntnum[0] == 0


@pytest.mark.parametrize("name", sorted(EXPORTED_MOUNTS))
@pytest.mark.parametrize("start", ["home", None])
def test_scene_steps_under_random_controls_without_warnings(name: str, start: str | None) -> None:
    """mujoco_menagerie's model test: random controls must not make MuJoCo complain."""
    plant = load_exported(name)
    plant.reset(start)
    rng = np.random.default_rng(7)
    lo, hi = plant.model.actuator_ctrlrange.T
    for _ in range(100):
        plant.data.ctrl[:] = rng.uniform(lo, hi)
        plant.step(10)
    assert plant.warnings() == {}
    assert np.isfinite(plant.data.qpos).all() and np.isfinite(plant.data.qvel).all()
