"""Issue 12's soak: every one of 6 injected stuck valves (random steps) is caught at its step
(the 3 of tests/test_host_robustness.py are its first three; it was 10: the suite's budget)."""

import pytest
from test_host_robustness import check_stuck_valves_caught


@pytest.mark.slow
def test_six_injected_stuck_valves_are_all_caught(tmp_path):
    check_stuck_valves_caught(6, tmp_path)
