"""Issue 12's soak: two-cycle block runs with no false abort, seeds 0-5 here and 6-11 in
test_block_runs_b.py (two files, so that pytest-xdist runs them side by side). Twelve in the
suite (it was twenty: the suite's 10-minute budget); `softbend bench soak --runs 20 --load 2`
soaks the demo's ramp the same way for longer."""

import pytest
from test_host_robustness import check_block_runs_complete


@pytest.mark.slow
def test_six_two_cycle_block_runs_do_not_abort_seeds_0_to_5(tmp_path):
    check_block_runs_complete(range(0, 6), tmp_path)
