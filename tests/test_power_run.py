"""jimi power: the balance closure on a headless bench run, and its refusals."""

from __future__ import annotations

import json

import pytest

from console.cli import main as jimi
from console.power_run import PowerRunError, power_closure


def test_closure_with_the_truth_and_with_a_wrong_resistance(capsys) -> None:  # type: ignore[no-untyped-def]
    assert (
        jimi(["power", "--scenario", "bench", "--input", "sine", "--seconds", "3", "--json"]) == 0
    )
    good = json.loads(capsys.readouterr().out)
    assert good["total_error_ratio"] < 0.01  # issue 4's bound is 2 %; 0.7 % measured
    assert set(good["group_error_ratio"]) == {"electrical", "rotor", "spring", "link"}
    assert all(ratio < 0.01 for ratio in good["group_error_ratio"].values())
    wrong = power_closure(seconds=3, observer_overrides={"r_m": 1.3 * good["observer"]["r_m"]})
    assert wrong["group_error_ratio"]["electrical"] > 5 * good["group_error_ratio"]["electrical"]
    assert wrong["group_error_ratio"]["rotor"] == pytest.approx(good["group_error_ratio"]["rotor"])


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"scenario": "jimi"}, "bench"),
        ({"input_mode": "dance"}, "--input"),
        ({"seconds": 0.5}, "--seconds"),
        ({"seconds": 1.0001}, "no samples"),
    ],
)
def test_bad_requests_are_refused(kwargs: dict[str, object], says: str) -> None:
    with pytest.raises(PowerRunError, match=says):
        power_closure(**kwargs)  # type: ignore[arg-type]


def test_cli_names_a_bad_observer_override(capsys) -> None:  # type: ignore[no-untyped-def]
    assert jimi(["power", "--seconds", "2", "--observer", "r_m=fast"]) == 2
    assert "NAME=NUMBER" in capsys.readouterr().err


def test_a_hold_with_no_power_reports_null_ratios_in_valid_json(capsys) -> None:  # type: ignore[no-untyped-def]
    # Holding still, no power flows: the ratios are undefined, and NaN is not JSON.
    assert jimi(["power", "--input", "hold", "--seconds", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out, parse_constant=pytest.fail)
    assert report["total_error_ratio"] is None
    assert set(report["group_error_ratio"].values()) == {None}
    assert jimi(["power", "--input", "hold", "--seconds", "2"]) == 0  # and as text
    assert "n/a" in capsys.readouterr().out
