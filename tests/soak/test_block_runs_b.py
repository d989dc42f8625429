"""Issue 12's soak, second half: seeds 6-11 (see test_block_runs_a.py)."""

import pytest
from test_host_robustness import check_block_runs_complete


@pytest.mark.slow
def test_six_two_cycle_block_runs_do_not_abort_seeds_6_to_11(tmp_path):
    check_block_runs_complete(range(6, 12), tmp_path)
