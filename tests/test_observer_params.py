"""ObserverParams: the panel's names and defaults, validation, files, and the truth mapping."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

import pytest

from backend.observer import ObserverError, ObserverParams
from backend.observer.params import EMULATOR_NAMES
from sim.params import TrueParams, parse_params

PANEL = {
    "deflection_offset": -23,
    "position_offset": 0,
    "g1_reduction": 17,
    "g2_reduction": -1,
    "k_t": 0.3,
    "l_m": 0.003,
    "r_m": 2.64,
    "j_r": 0,
    "j_l": 0.001,
    "b_r": 0.01,
    "b_l": 0.01,
    "l_l": 0.012,
    "m_l": 5.3,
    "k_e": 10000,
    "r": 0.025,
    "p": 0.01,
    "k_stp": 0.5,
    "q_lmax": 0.1,
    "q_lmin": -1.8,
}


def test_names_and_defaults_are_the_panels() -> None:
    params = ObserverParams()
    assert [f.name for f in fields(ObserverParams)] == list(PANEL)
    assert params.as_dict() == PANEL
    assert isinstance(params.deflection_offset, int)
    assert isinstance(params.k_e, float)


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"r_m": 0.0}, "r_m must be > 0"),
        ({"k_t": -1.0}, "k_t must be > 0"),
        ({"b_r": -0.1}, "b_r must be >= 0"),
        ({"g2_reduction": 0}, "g2_reduction must be non-zero"),
        ({"q_lmin": 0.2}, "q_lmin 0.2 must be below q_lmax"),
        ({"deflection_offset": 1.5}, "whole number of counts"),
        ({"l_m": math.nan}, "l_m must be finite"),
        ({"m_l": "5"}, "m_l must be a number"),
        ({"j_l": True}, "j_l must be a number"),
        ({"spring": 1.0}, "unknown observer parameter(s) ['spring']"),
    ],
)
def test_bad_values_are_refused_with_a_clear_message(
    changes: dict[str, object], fragment: str
) -> None:
    with pytest.raises(ObserverError) as err:
        ObserverParams.from_mapping(changes)  # type: ignore[arg-type]
    assert fragment in str(err.value)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_save_and_load_round_trip(tmp_path: Path, suffix: str) -> None:
    params = ObserverParams().with_changes(r_m=1.234567890123, j_r=2.5e-5, deflection_offset=-7)
    path = tmp_path / f"observer{suffix}"
    params.save(path)
    assert ObserverParams.load(path) == params
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temp file left


def test_partial_file_keeps_defaults_and_bad_files_change_nothing(tmp_path: Path) -> None:
    path = tmp_path / "observer.toml"
    path.write_text("r_m = 1.5\n", encoding="utf-8")
    assert ObserverParams.load(path) == ObserverParams().with_changes(r_m=1.5)
    path.write_text("r_m = [1\n", encoding="utf-8")
    with pytest.raises(ObserverError, match="not valid TOML"):
        ObserverParams.load(path)
    json_path = tmp_path / "observer.json"
    json_path.write_text(json.dumps([1, 2]), encoding="utf-8")
    with pytest.raises(ObserverError, match="table of name = number"):
        ObserverParams.load(json_path)
    with pytest.raises(ObserverError, match=r"\.toml or \.json"):
        ObserverParams().save(tmp_path / "observer.txt")
    with pytest.raises(ObserverError, match="cannot read"):
        ObserverParams.load(tmp_path / "missing.toml")


def test_failed_save_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "observer.toml"
    ObserverParams().save(path)
    before = path.read_bytes()
    with pytest.raises(ObserverError, match="cannot write"):
        ObserverParams().save(tmp_path / "no-such-folder" / "observer.toml")
    assert path.read_bytes() == before


def test_from_true_copies_the_emulator_truth() -> None:
    truth = TrueParams()
    params = ObserverParams.from_true(truth)
    hs, bench = truth.hyposea, truth.bench
    assert params.g1_reduction == hs.gear_ratio
    assert params.g2_reduction == -1.0
    assert params.deflection_offset == 0
    assert (params.k_t, params.l_m, params.r_m) == (hs.k_t_nm_per_a, hs.l_h, hs.r_ohm)
    assert (params.j_r, params.b_r) == (hs.j_rotor_kgm2, hs.b_rotor_nms)
    assert (params.k_e, params.r, params.p) == (30_820.0, 0.024, hs.pretension_m)
    assert params.m_l == pytest.approx(2.2)
    assert params.l_l == pytest.approx((0.2 * 0.15 + 2.0 * 0.3) / 2.2)
    assert params.j_l == pytest.approx((0.2 / 3 + 2.0) * 0.09)
    assert params.b_l == bench.link_damping_nms
    assert (params.q_lmin, params.q_lmax) == (-bench.hard_stop_rad, bench.hard_stop_rad)


def test_emulator_overrides_are_a_valid_params_file_with_the_same_truth() -> None:
    belief = ObserverParams.from_true(TrueParams()).with_changes(r_m=1.5, k_t=0.28, m_l=2.5)
    tables = belief.emulator_overrides()
    text = "".join(
        f"[{section}]\n" + "".join(f"{k} = {v!r}\n" for k, v in values.items())
        for section, values in tables.items()
    )
    back = ObserverParams.from_true(parse_params(text))
    for name in EMULATOR_NAMES:
        assert getattr(back, name) == pytest.approx(getattr(belief, name))
    assert back.m_l == pytest.approx(2.5)
    assert back.l_l == pytest.approx(belief.l_l)
