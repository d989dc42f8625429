import pytest

from simulator.materials import SHORE_A_TO_E_MPA, parse_shore, shore_to_E_MPa


def test_table1_values_are_the_papers():
    assert SHORE_A_TO_E_MPA == {
        30: 1.15,
        40: 1.44,
        50: 2.09,
        60: 3.67,
        70: 7.02,
        80: 11.76,
        90: 19.46,
    }


@pytest.mark.parametrize("text", ["70A", "70", "Shore 70A", " 70a ", 70])
def test_shore_70A_is_7_02_MPa(text):
    assert shore_to_E_MPa(text) == pytest.approx(7.02)


def test_interpolation_is_monotone_and_between_neighbours():
    values = [shore_to_E_MPa(h) for h in range(30, 91)]
    assert all(b > a for a, b in zip(values, values[1:]))
    assert 7.02 < shore_to_E_MPa("75A") < 11.76


@pytest.mark.parametrize("bad", ["20A", "95A", "hard", "", "70B"])
def test_bad_hardness_is_refused(bad):
    with pytest.raises(ValueError):
        parse_shore(bad)
