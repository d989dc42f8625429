"""Shared pytest set-up: the hypothesis profiles, and SIGINT as a terminal has it.

- "ci": derandomized (the same examples every run, so CI never depends on the draw), no
  example database, no deadline (a loaded machine is not a failure). Selected when the
  environment has CI set, and by `make test` / `make test-load` (HYPOTHESIS_PROFILE=ci).
- "dev": random exploration with more examples, the database on (a failure found once is
  replayed first next time). The default for a plain `pytest` run.

Examples that once failed stay in the tests as explicit `@example(...)` cases, so they are
checked under both profiles.

Several tests send SIGINT to a softbend child and expect Ctrl-C's behaviour. A shell that
starts a job in the background without job control (`cmd &` in a script, nohup) hands it
SIGINT ignored, every descendant inherits that, and Python then never raises
KeyboardInterrupt: three such tests failed for that reason alone. So the suite puts SIGINT
back to Python's default handler here; its children then start with SIGINT at its default.
"""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import tempfile

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=200, deadline=None)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "dev")
)

signal.signal(signal.SIGINT, signal.default_int_handler)

# The catalogue (rig/catalogue.py): a run given only --out is indexed in the data folder
# ($SOFTBEND_DATA, else ./runs). The suite's runs go to a data folder of its own, never the
# checkout's ./runs nor a lab's $SOFTBEND_DATA; its children inherit it.
_TEST_DATA = tempfile.mkdtemp(prefix="softbend-test-data-")
os.environ["SOFTBEND_DATA"] = _TEST_DATA
atexit.register(shutil.rmtree, _TEST_DATA, True)

# The longest files first (measured with --durations=0, 2026-12-18): `make test` hands whole
# files to 4 workers in collection order (--dist loadfile --no-loadscope-reorder), so a long
# file handed out last would run alone at the end. Longest first keeps the workers even.
LONG_FILES_FIRST = (
    "tests/test_commissioning.py",
    "tests/soak/test_host_stops.py",
    "tests/test_sim_actuator.py",
    "tests/test_campaign.py",
    "tests/test_host_robustness.py",
    "tests/test_campaign_resume.py",
    "tests/soak/test_block_runs_a.py",
    "tests/soak/test_block_runs_b.py",
    "tests/test_sweep_reproduce.py",
    "tests/test_fit_law.py",
    "tests/test_sim_mechanics.py",
    "tests/soak/test_stuck_valves.py",
    "tests/test_doctor.py",
    "tests/test_examples.py",
    "tests/test_live_browser.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONG_FILES_FIRST)}

    def key(pair):
        index, item = pair
        path = item.nodeid.split("::", 1)[0]
        return (rank.get(path, len(rank)), index)

    items[:] = [item for _, item in sorted(enumerate(items), key=key)]
