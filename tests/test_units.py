import argparse
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.units import UnitError, parse_list, parse_quantity, parse_range, quantity_arg


@pytest.mark.parametrize(
    "text,expected_kPa",
    [
        ("25kPa", 25.0),
        ("0.025MPa", 25.0),
        ("0.25bar", 25.0),
        ("3.6psi", 3.6 * 6.894757293168361),
        ("25", 25.0),
        ("25000 Pa", 25.0),
        (" 25 kpa ", 25.0),
        ("250mbar", 25.0),
        ("-1.5kPa", -1.5),
        ("2.5e1", 25.0),
    ],
)
def test_pressure_examples(text, expected_kPa):
    assert parse_quantity(text, "pressure", "kPa") == pytest.approx(expected_kPa)


def test_result_in_requested_unit():
    assert parse_quantity("25kPa", "pressure", "MPa") == pytest.approx(0.025)
    assert parse_quantity("25", "pressure", "MPa") == pytest.approx(25.0)
    assert parse_quantity("1rad", "angle", "deg") == pytest.approx(180 / math.pi)


@pytest.mark.parametrize(
    "bad", ["12 parsecs", "-", "nan", "", "   ", "inf", "kPa", "1.2.3kPa", "1e999"]
)
def test_bad_pressures_are_refused_in_one_line(bad):
    with pytest.raises(UnitError) as info:
        parse_quantity(bad, "pressure", "kPa")
    assert "\n" not in str(info.value)
    assert str(info.value)


def test_unknown_unit_names_the_unit_and_the_choices():
    with pytest.raises(UnitError, match="parsecs.*kPa"):
        parse_quantity("12 parsecs", "pressure", "kPa")


def test_length_unit_is_not_a_pressure():
    with pytest.raises(UnitError):
        parse_quantity("5mm", "pressure", "kPa")


def test_limits():
    assert parse_quantity("30kPa", "pressure", "kPa", maximum=30) == 30
    with pytest.raises(UnitError, match="maximum"):
        parse_quantity("0.031MPa", "pressure", "kPa", maximum=30)
    with pytest.raises(UnitError, match="minimum"):
        parse_quantity("-1", "pressure", "kPa", minimum=0)


def test_lists_and_ranges():
    assert parse_list("5,15,25,30", "pressure", "kPa") == [5, 15, 25, 30]
    assert parse_list("5kPa,0.015MPa", "pressure", "kPa") == pytest.approx([5, 15])
    assert parse_range("6:12", "pressure") == [6, 7, 8, 9, 10, 11, 12]
    assert len(parse_range("4:20:1", "modulus", "MPa")) == 17
    assert parse_range("0:25:2.5", "pressure")[-1] == pytest.approx(25)
    with pytest.raises(UnitError):
        parse_range("12:6", "pressure")
    with pytest.raises(UnitError):
        parse_range("1:2:0", "pressure")
    with pytest.raises(UnitError):
        parse_list("5,,6", "pressure")


def test_argparse_type_gives_usage_error():
    parser = argparse.ArgumentParser()
    parser.add_argument("--p", type=quantity_arg("pressure", "kPa"))
    assert parser.parse_args(["--p", "0.02MPa"]).p == pytest.approx(20)
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["--p", "12 parsecs"])
    assert info.value.code == 2


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@given(value=finite, unit=st.sampled_from(["Pa", "kPa", "MPa", "bar", "mbar", "psi", "hPa"]))
def test_round_trip_through_any_pressure_unit(value, unit):
    from rig.units import UNITS

    text = f"{value!r}{unit}"
    expected = value * UNITS["pressure"][unit]
    assert parse_quantity(text, "pressure", "kPa") == pytest.approx(expected, rel=1e-12, abs=1e-12)


@given(value=finite)
def test_plain_number_is_in_the_options_unit(value):
    assert parse_quantity(repr(value), "pressure", "kPa") == pytest.approx(value)
    assert parse_quantity(repr(value), "length", "mm") == pytest.approx(value)


@given(text=st.text(max_size=20))
def test_arbitrary_text_parses_or_raises_unit_error(text):
    try:
        value = parse_quantity(text, "pressure", "kPa")
    except UnitError as exc:
        assert "\n" not in str(exc)
    else:
        assert math.isfinite(value)
