"""The control library on the stand: the HypoSEA plant driven by its emulated boards.

Every run goes telemetry -> controller -> torque loop -> POSITION commands to the Knee and
Hip boards, every datagram encoded and decoded (``console.control_run.run_headless`` on
simulated time; ``test_control_udp`` runs the same loop over UDP). Each run costs 2-6 s.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from backend.control.controllers import SERVO_RAD_S, ControllerOptions
from backend.control.stand import sea_leg
from backend.control.tasks import LINE_M, PRESS_N, StandTask
from console.cli import main
from sim.emulator import Emulator
from sim.params import TrueParams


@pytest.mark.parametrize("controller", ["computed_torque", "resolved_acceleration"])
def test_the_foot_follows_a_10_cm_line_in_1_s_within_5_mm(controller: str) -> None:
    result = run(controller, "line")
    assert result["faults"] == {"Knee": 0, "Hip": 0}
    assert result["saturated_torque_requests"] == 0
    assert result["peak_error_mm"] < 5.0
    assert result["rms_error_mm"] < result["peak_error_mm"]


def test_resolved_motion_rate_control_follows_the_line_within_1_mm() -> None:
    """RMRC's joint rates through the joint rate servo, over the torque loop and the wire."""
    result = run("resolved_rate", "line")
    assert result["faults"] == {"Knee": 0, "Hip": 0}
    assert result["saturated_torque_requests"] == 0
    assert result["peak_error_mm"] < 1.0


def test_the_five_pd_variants_rank_as_the_study_found(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plot = tmp_path / "pd.png"
    assert main(["compare-pd", "--headless", "--json", "--plot", str(plot)]) == 0
    report = json.loads(capsys.readouterr().out)
    names = [row["name"] for row in report["variants"]]
    assert sorted(names) == sorted(
        ["pd", "pd_gravity", "pd_velocity", "pd_velocity_gravity", "pd_full_dynamics"]
    )
    rms = {row["name"]: row["rms_error_rad"] for row in report["variants"]}
    # Best first: full-dynamics feedforward; worst: PD on position alone.
    assert names[0] == "pd_full_dynamics" and names[-1] == "pd"
    assert rms == dict(sorted(rms.items(), key=lambda item: item[1]))
    # The velocity reference and the gravity term each help (the study's two steps).
    assert rms["pd_velocity_gravity"] < min(rms["pd_velocity"], rms["pd_gravity"])
    assert rms["pd_velocity_gravity"] < rms["pd"] / 5
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_computed_torque_with_a_20_percent_mass_error_keeps_the_predicted_error() -> None:
    """At rest the closed loop of eq. 10.25 leaves M^ Kp e = g - g^: e = Kp^-1 M^-1 (g - g^).

    The model believes every mass is 1.2 times the truth (M^ = 1.2 M, g^ = 1.2 g); an
    integral of the joint error removes what is left.
    """
    params = TrueParams().hyposea
    biased = run("computed_torque", "hold", ControllerOptions(model_error=1.2))
    leg, model = sea_leg(params), sea_leg(params, 1.2)
    emulator = Emulator("stand")
    hip, knee = emulator.firmwares[1].telemetry(), emulator.firmwares[0].telemetry()
    task = StandTask("hold", leg, np.array([hip.twin_pos, knee.twin_pos]) * 1e-5)
    t_end = task.duration_s
    q = task.joint_reference(t_end, task.reference(t_end).foot).position
    predicted = np.linalg.solve(model.mass_matrix(q), leg.gravity(q) - model.gravity(q))
    predicted /= SERVO_RAD_S**2
    measured = np.array(biased["final_error_rad"])
    assert np.abs(predicted).max() > 5e-3  # large enough to tell from the loop's own error
    np.testing.assert_allclose(measured, predicted, rtol=0.05)
    exact = run("computed_torque", "hold")
    assert np.abs(exact["final_error_rad"]).max() < np.abs(predicted).max() / 10
    integral = run(
        "computed_torque", "hold", ControllerOptions(model_error=1.2, integral_gain=4000)
    )
    assert np.abs(integral["final_error_rad"]).max() < np.abs(predicted).max() / 100


@pytest.mark.parametrize("controller", ["force", "hybrid"])
def test_the_foot_presses_40_n_on_the_plate_within_5_percent(controller: str) -> None:
    result = run(controller, "press")
    assert result["peak_force_error_n"] < 0.05 * PRESS_N
    assert abs(result["mean_force_n"] - PRESS_N) < 0.05 * PRESS_N


#: A rubber mat on the plate: a softer contact impedance (MuJoCo's solimp 0.5-0.6, was
#: 0.9-0.95) on the foot's and the plate's geoms, so 3.8 mm at 40 N (10 kN/m).
MAT_SOLIMP = (0.5, 0.6, 0.001)
#: The time constant the two geoms' mix gives the plate contact anyway (5 and 20 ms averaged).
MAT_SOLREF_S = 0.0125


@pytest.fixture(scope="module")
def scrape() -> Callable[[float, bool], dict[str, object]]:
    """The hybrid scrape on a plate of friction mu (on the rubber mat), each run once."""
    results: dict[tuple[float, bool], dict[str, object]] = {}

    def at(friction: float, mat: bool = False) -> dict[str, object]:
        if (friction, mat) not in results:
            emulator = Emulator("stand")
            model = emulator.plant.model
            model.geom_friction[:, 0] = friction
            if mat:
                for name in ("foot", "force_plate"):
                    model.geom(name).solimp[:3] = MAT_SOLIMP
                    model.geom(name).solref[0] = MAT_SOLREF_S
            options = ControllerOptions(plate_friction=friction)
            results[friction, mat] = run("hybrid", "scrape", options, emulator=emulator)
        return results[friction, mat]

    return at


@pytest.mark.parametrize("friction", [0.2, 1.0])
def test_hybrid_scraping_slides_10_cm_within_5_mm_on_average_40_n(
    scrape: Callable[[float], dict[str, object]], friction: float
) -> None:
    """The friction fed forward (not the measured force cancelled) lets the foot start from
    rest without sticking: the old cancellation left 12-13 mm at mu 0.2 and 9.5 mm at 1.0."""
    result = scrape(friction)
    assert result["faults"] == {"Knee": 0, "Hip": 0}
    assert result["saturated_torque_requests"] == 0
    assert result["peak_error_mm"] < 5.0
    assert abs(result["mean_force_n"] - PRESS_N) < 0.05 * PRESS_N


@pytest.mark.parametrize(
    "friction",
    [
        0.2,
        pytest.param(
            1.0,
            marks=pytest.mark.xfail(
                strict=True,
                reason="a limit of the plant's contact: its damping lifts a foot sliding at mu 1 "
                "faster than r_0 / (2 mu d_max tc) = 2.7 cm/s off the plate for single steps "
                "(the 1 s scrape reaches 19 cm/s; slides of 1.5-6 s, 4 kHz physics, a capsule, "
                "box or cylinder foot, noslip, solreffriction, margin, condim 6 all lose "
                "contact); it holds on a rubber mat, tested below (see docs/control.md)",
            ),
        ),
    ],
)
def test_hybrid_scraping_holds_40_n_within_5_percent_while_sliding(
    scrape: Callable[[float], dict[str, object]], friction: float
) -> None:
    result = scrape(friction)
    assert result["peak_force_error_n"] < 0.05 * PRESS_N


def test_hybrid_scraping_at_mu_1_on_a_rubber_mat_holds_40_n_within_5_percent(
    scrape: Callable[[float, bool], dict[str, object]],
) -> None:
    """On a compliant mat the sliding foot keeps the plate, and the knee keeps the normal
    force while the hip's spring lags the 20 Nm the friction asks of it: without the knee's
    share of it (``spring_lag_compensation``) the plate read 53.7 and 29.8 N at the start and
    the end of the slide, 34 % off."""
    result = scrape(1.0, True)
    assert result["faults"] == {"Knee": 0, "Hip": 0}
    assert result["peak_error_mm"] < 5.0
    assert result["peak_force_error_n"] < 0.05 * PRESS_N


@pytest.mark.parametrize("controller", ["stiffness", "impedance"])
def test_stiffness_control_holds_the_prescribed_stiffness_within_10_percent(
    controller: str,
) -> None:
    """The plant pushes the lifted foot with (6, 6) N; the foot gives way by K^-1 f."""
    result = run(controller, "push", ControllerOptions(stiffness_n_per_m=250.0))
    assert result["prescribed_stiffness_n_per_m"] == 250.0
    assert all(abs(d) > 10.0 for d in result["displacement_mm"])  # a push the loop must resist
    assert result["stiffness_error_ratio"] < 0.10


def test_the_line_is_really_10_cm_long() -> None:
    """The task moves the reference 10 cm forward, 4 cm above the plate, in 1 s."""
    leg = sea_leg(TrueParams().hyposea)
    q0 = leg.dynamics.home()
    task = StandTask("line", leg, q0)
    start, end = task.reference(1.0).foot.position, task.reference(2.0).foot.position
    np.testing.assert_allclose(end - start, [LINE_M, 0.0], atol=1e-12)
    np.testing.assert_allclose(start - task.start, [0.0, 0.04], atol=1e-12)
    np.testing.assert_allclose(task.reference(2.0).foot.velocity, 0.0, atol=1e-12)


def run(
    controller: str,
    task: str,
    options: ControllerOptions | None = None,
    emulator: Emulator | None = None,
) -> dict[str, object]:
    """One headless run, through the CLI's own runner."""
    from console.stand_run import run_headless

    return run_headless(controller, task, options, emulator=emulator)
