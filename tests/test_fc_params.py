"""The parameter table (fofro_fc.params): specs, validation and file loading."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fofro_fc.params import SPECS, ParameterError, Parameters


def test_every_default_is_within_its_range_and_valid():
    assert len(SPECS) == len({s.name for s in SPECS})
    for spec in SPECS:
        assert spec.minimum <= spec.default <= spec.maximum, spec.name
        assert spec.check(spec.default) == spec.default
        assert 1 <= len(spec.name) <= 16, spec.name
        assert spec.name.isascii() and spec.name == spec.name.upper()
        assert spec.unit and spec.description
        if spec.integer:
            assert spec.default == int(spec.default)


def test_table_holds_the_defaults_in_spec_order_with_indices():
    p = Parameters()
    assert len(p) == len(SPECS)
    assert list(p) == [s.name for s in SPECS]
    for i, spec in enumerate(SPECS):
        assert p[spec.name] == spec.default
        assert p.index(spec.name) == i
        assert p.name_at(i) == spec.name
    with pytest.raises(ParameterError, match="index 999"):
        p.name_at(999)
    with pytest.raises(ParameterError, match="-1"):
        p.name_at(-1)


def test_expected_parameters_exist_with_documented_defaults():
    p = Parameters()
    assert p["COM_OF_LOSS_T"] == 0.5
    assert p["MIS_TAKEOFF_ALT"] == 2.5
    assert p["REF_ORDER"] == 3
    assert p["REF_POS_FC_HZ"] == 1.0
    for name in (
        "ATT_C",
        "ATT_K1_X",
        "ATT_K2_Z",
        "POS_K1_Y",
        "POS_C_Z",
        "COM_DL_LOSS_T",
        "TGT_MAX_VEL",
        "TGT_MAX_DIST",
        "TGT_MAX_ACC",
        "TGT_MAX_RATE",
        "MPC_LAND_SPEED",
        "COM_SIM_LOSS_T",
    ):
        assert name in list(p)


def _refused(p: Parameters, name: str, value, *fragments: str) -> None:
    before = p.as_dict()
    with pytest.raises(ParameterError) as info:
        p.set(name, value)
    text = str(info.value)
    assert name in text
    for f in fragments:
        assert f in text, text
    assert p.as_dict() == before


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_out_of_range_refused_naming_parameter_and_value(spec):
    p = Parameters()
    below = spec.minimum - max(1.0, abs(spec.minimum))
    above = spec.maximum * 2 + 1
    _refused(p, spec.name, below, f"{below:g}")
    _refused(p, spec.name, above, f"{above:g}")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "1.0", None, True])
def test_non_numbers_refused(bad):
    _refused(Parameters(), "COM_OF_LOSS_T", bad, repr(bad))


def test_integer_parameter_refuses_fractions():
    p = Parameters()
    _refused(p, "REF_ORDER", 4.5, "4.5", "whole")
    assert p.set("REF_ORDER", 5.0) == 5.0
    assert p["REF_ORDER"] == 5.0


def test_unknown_name_refused():
    with pytest.raises(ParameterError, match="NO_SUCH_PARAM"):
        Parameters().set("NO_SUCH_PARAM", 1.0)


def test_range_edges_accepted_and_listeners_hear_accepted_changes_only():
    p = Parameters()
    heard = []
    p.on_change(lambda n, v: heard.append((n, v)))
    assert p.set("COM_OF_LOSS_T", 0.05) == 0.05
    assert p.set("COM_OF_LOSS_T", 60.0) == 60.0
    with pytest.raises(ParameterError):
        p.set("COM_OF_LOSS_T", 60.0001)
    assert heard == [("COM_OF_LOSS_T", 0.05), ("COM_OF_LOSS_T", 60.0)]


def test_validator_veto_leaves_table_unchanged():
    p = Parameters()

    def veto(name, value):
        raise ParameterError(f"{name}: {value:g} vetoed")

    with pytest.raises(ParameterError, match="vetoed"):
        p.set("ATT_C", 2.0, veto)
    assert p["ATT_C"] == Parameters()["ATT_C"]


@given(st.floats(allow_nan=True, allow_infinity=True))
@settings(max_examples=200, deadline=None)
def test_check_property(value):
    p = Parameters()
    spec = p.spec("MPC_LAND_SPEED")
    ok = math.isfinite(value) and spec.minimum <= value <= spec.maximum
    if ok:
        assert p.set("MPC_LAND_SPEED", value) == value
    else:
        with pytest.raises(ParameterError, match="MPC_LAND_SPEED"):
            p.set("MPC_LAND_SPEED", value)
        assert p["MPC_LAND_SPEED"] == spec.default


# -- files ----------------------------------------------------------------------------------


def test_load_mavproxy_format_with_comments(tmp_path):
    f = tmp_path / "p.parm"
    f.write_text(
        "# saved by MAVProxy\n\nCOM_OF_LOSS_T 1.5\nMIS_TAKEOFF_ALT   4.0  # climb more\nREF_ORDER 4\n"
    )
    p = Parameters()
    assert p.load_file(f) == ["COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "REF_ORDER"]
    assert (p["COM_OF_LOSS_T"], p["MIS_TAKEOFF_ALT"], p["REF_ORDER"]) == (1.5, 4.0, 4.0)


def test_load_qgc_tab_separated_format(tmp_path):
    f = tmp_path / "p.params"
    f.write_text(
        "# Onboard parameters for Vehicle 1\n#\n# Vehicle-Id Component-Id Name Value Type\n"
        "1\t1\tCOM_DL_LOSS_T\t5.000000000000000000\t9\n"
        "1\t1\tTGT_MAX_VEL\t12.5\t9\n"
    )
    p = Parameters()
    assert p.load_file(f) == ["COM_DL_LOSS_T", "TGT_MAX_VEL"]
    assert p["COM_DL_LOSS_T"] == 5.0 and p["TGT_MAX_VEL"] == 12.5


@pytest.mark.parametrize(
    "bad_line,fragment",
    [
        ("MIS_TAKEOFF_ALT 5000", "MIS_TAKEOFF_ALT"),  # out of range
        ("MIS_TAKEOFF_ALT nan", "MIS_TAKEOFF_ALT"),  # NaN
        ("REF_ORDER 3.5", "REF_ORDER"),  # not whole
        ("NO_SUCH_PARAM 1", "NO_SUCH_PARAM"),  # unknown
        ("JUST_A_NAME", "JUST_A_NAME"),  # wrong shape
        ("A B C", "A B C"),
        ("1\t1\tCOM_OF_LOSS_T\t-3\t9", "COM_OF_LOSS_T"),
    ],
)
def test_bad_line_refused_with_file_and_line_all_or_nothing(tmp_path, bad_line, fragment):
    f = tmp_path / "p.parm"
    f.write_text(f"COM_OF_LOSS_T 2.0\n# comment\n{bad_line}\nMPC_LAND_SPEED 1.0\n")
    p = Parameters()
    before = p.as_dict()
    with pytest.raises(ParameterError) as info:
        p.load_file(f)
    text = str(info.value)
    assert f"{f}:3" in text
    assert fragment in text
    assert p.as_dict() == before  # nothing applied, not even line 1


def test_non_numeric_value_in_file_names_the_parameter(tmp_path):
    f = tmp_path / "p.parm"
    f.write_text("COM_OF_LOSS_T abc\n")
    with pytest.raises(ParameterError) as info:
        Parameters().load_file(f)
    text = str(info.value)
    assert f"{f}:1" in text and "abc" in text
    assert "COM_OF_LOSS_T" in text


def test_missing_file_refused_naming_it(tmp_path):
    with pytest.raises(ParameterError, match=r"nope\.parm"):
        Parameters().load_file(tmp_path / "nope.parm")
