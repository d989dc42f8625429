"""The live page as a person sees it: headless Debian chromium driven by Playwright (pointed
at /usr/bin/chromium; no browser is downloaded) during a virtual run, and on a finished one.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from urllib.parse import urlparse

import pytest
from _live_helpers import (
    CHROMIUM,
    LiveRun,
    ServerThread,
    browser,
    http,
    keep_artefact,
    make_finished_run,
)

pytestmark = pytest.mark.chromium

if not Path(CHROMIUM).exists():
    pytest.skip("Debian's chromium is not installed (make setup)", allow_module_level=True)
pytest.importorskip("playwright.sync_api")


def _only_loopback(urls: list[str]) -> None:
    assert urls, "no request recorded"
    outside = [u for u in urls if urlparse(u).hostname != "127.0.0.1"]
    assert outside == [], outside


def _text(page, sel: str) -> str:
    return page.inner_text(sel).strip()


def _wait(page, run, js: str, timeout_ms: int = 60_000) -> None:
    """page.wait_for_function, and on a timeout what the page and the run said."""
    try:
        page.wait_for_function(js, timeout=timeout_ms)
    except Exception as exc:
        said = {k: _text(page, "#" + k) for k in ("status", "conn", "t", "msg", "reason")}
        raise AssertionError(
            f"{js}: {exc}; page {said}; run rc {run.proc.poll()}, stderr:\n"
            + "\n".join(run.stderr_lines[-15:])
        ) from None


def _check_push_rate(seen: list[float], folder: Path) -> None:
    """At least two updates a second: the run time the page showed never moved by more than
    0.5 s at once, beyond a stall of the run itself (its own largest gap between samples in
    that stretch, measured from samples.csv: a run that wrote nothing cannot be shown) and
    the readout's 0.1 s rounding."""
    from rig.runs import read_run

    assert len(seen) >= 4, seen
    t = read_run(folder).samples["t_s"].to_numpy(float)
    steps = []
    for a, b in zip(seen, seen[1:]):
        inside = t[(t >= a - 0.05) & (t <= b + 0.05)]
        run_gap = float((inside[1:] - inside[:-1]).max()) if len(inside) > 1 else 0.0
        steps.append((round(b - a, 2), round(run_gap, 3)))
    print(f"page run-time steps (s) with the run's own largest sample gap: {steps}")
    bad = [(d, g) for d, g in steps if d > 0.5 + g + 0.1]
    assert not bad, steps


def test_a_live_run_in_the_browser_updates_shows_the_frame_and_aborts(tmp_path):
    # the firmware's protocol (the emulator) behind a pty: the page shows its state, Abort
    # vents through it. (simavr works too, but on this shared 2-core machine its 500 ms host
    # watchdog trips now and then under load and ends the run, rightly, before the Abort.)
    run = LiveRun(
        tmp_path / "runs", "--peak", "20", "--step", "2.5", "--dwell", "0.5", backend="emulator"
    )
    try:
        run.start()
        with browser(tmp_path / "profile") as page:
            page.goto(run.url)
            _wait(page, run, "() => document.getElementById('status').textContent === 'running'")
            # values change by push: the page records when its run-time readout changes
            page.evaluate(
                "() => { window.seenT = []; const el = document.getElementById('t');"
                " new MutationObserver(() => window.seenT.push(parseFloat(el.textContent)))"
                ".observe(el, {childList: true, characterData: true, subtree: true}); }"
            )
            time.sleep(4.0)
            seen = page.evaluate("() => window.seenT")
            # a second browser tab watches too, then goes away: the first goes on updating
            other = page.context.new_page()
            other.goto(run.base + "/")  # watching needs no token
            _wait(other, run, "() => document.getElementById('status').textContent === 'running'")
            t_other = _text(other, "#t")
            _wait(other, run, f"() => document.getElementById('t').textContent !== '{t_other}'")
            assert other.is_disabled("#abort") and "watching only" in _text(other, "#control-note")
            other.close()
            t_first = _text(page, "#t")
            _wait(page, run, f"() => document.getElementById('t').textContent !== '{t_first}'")
            # the frame of a step: a decoded JPEG with the markers drawn on
            _wait(
                page,
                run,
                "() => { const i = document.getElementById('frame');"
                " return i.complete && i.naturalWidth > 300; }",
                60_000,
            )
            assert "/api/frame/step" in page.get_attribute("#frame", "src")
            _wait(
                page,
                run,
                "() => document.getElementById('angle').textContent.endsWith('deg')",
                60_000,
            )
            # wait for a bend worth seeing, then the screenshot (the test's artefact)
            run.wait_state(lambda s: (s["calibrator_kPa"] or 0) > 9.0, timeout_s=90)
            time.sleep(1.5)
            shot = tmp_path / "live_page_during_run.png"
            page.screenshot(path=str(shot), full_page=True)
            print(f"screenshot: {keep_artefact(shot)}")
            assert shot.stat().st_size > 50_000
            # a request without the token, or with a wrong one: 403, and the run goes on
            before = run.state()
            # a wrong token: the last character changed (to "x" unless it is one: 1 in 64)
            wrong = run.token[:-1] + ("y" if run.token.endswith("x") else "x")
            for headers in ({}, {"Authorization": "Bearer " + wrong}):
                status, _, _ = http("POST", run.base + "/api/abort", headers, b"")
                assert status == 403
            st = run.wait_state(lambda s: (s["t_s"] or 0) > before["t_s"] + 1.0, timeout_s=20)
            assert st["status"] == "running" and run.proc.poll() is None
            assert page.is_enabled("#abort")
            assert _text(page, "#fwstate") == "ARMED" and _text(page, "#faults") == "none"
            # Abort from the page (it sends the token): vented, aborted, recorded
            page.click("#abort")
            _wait(
                page,
                run,
                "() => document.getElementById('status').textContent === 'aborted'",
                30_000,
            )
            _wait(
                page, run, "() => document.getElementById('vented').textContent === 'yes'", 30_000
            )
            assert "abort from live page" in _text(page, "#reason")
            assert page.is_disabled("#abort")
            rc = run.wait(60)
            assert not [c for c in page.console if c.startswith(("error", "pageerror"))], (
                page.console
            )
            _only_loopback(page.requests)
    finally:
        run.close()
    assert rc == 130  # the Ctrl-C path
    (folder,) = (tmp_path / "runs").glob("ramp-*")
    _check_push_rate(seen, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "aborted" and manifest["vented"] is True
    assert manifest["reason"] == "abort from live page (client 127.0.0.1)"
    assert manifest["final"]["calibrator_kPa"] < 2.0
    events = (folder / "events.log").read_text()
    assert "abort from live page (client 127.0.0.1)" in events
    assert any(line.startswith("live: http://127.0.0.1:") for line in run.stderr_lines)


def test_pause_holds_at_a_step_boundary_and_continue_goes_on(tmp_path):
    """Through the API (the page's own calls) with the token: no browser needed here."""
    run = LiveRun(tmp_path / "runs", "--peak", "20", "--step", "5", "--dwell", "0.4", "--no-frames")
    try:
        run.start()
        good = {"Authorization": "Bearer " + run.token, "Content-Type": "application/json"}
        run.wait_state(lambda s: s["steps_done"] >= 1)
        assert http("POST", run.base + "/api/pause", good, b'{"pause": true}')[0] == 202
        st = run.wait_state(lambda s: s["paused"], timeout_s=30)
        held = st["steps_done"]
        t0 = st["t_s"]
        time.sleep(2.0)
        st = run.state()
        assert st["steps_done"] == held and st["paused"]  # no step while paused
        assert st["t_s"] > t0 + 1.0  # sampling (and safety) go on
        assert http("POST", run.base + "/api/pause", good, b'{"pause": false}')[0] == 202
        run.wait_state(lambda s: s["steps_done"] > held and not s["paused"], timeout_s=30)
        run.wait_state(lambda s: s["status"] == "complete", timeout_s=90)
        assert run.wait(30) == 0
    finally:
        run.close()
    (folder,) = (tmp_path / "runs").glob("ramp-*")
    events = (folder / "events.log").read_text()
    assert "paused before step" in events and "continued (live page, client 127.0.0.1)" in events


def test_a_finished_run_replays_with_the_slider(tmp_path):
    folder = make_finished_run(tmp_path / "runs")
    from rig.live.tail import FollowSource

    with ServerThread(FollowSource(folder)) as srv, browser(tmp_path / "profile") as page:
        page.goto(srv.url + "/")
        page.wait_for_function("() => document.getElementById('status').textContent === 'complete'")
        page.wait_for_function(
            "() => { const i = document.getElementById('frame');"
            " return i.complete && i.naturalWidth > 300; }"
        )
        end_frame = page.get_attribute("#frame", "src")
        t_end = float(_text(page, "#t").split()[0])
        assert "end of the run" in _text(page, "#slider-t")
        assert page.is_disabled("#abort") and "read-only" in _text(page, "#control-note")
        # back to a third of the run: the readouts, the frame and the events follow the slider
        page.eval_on_selector(
            "#slider",
            "(el, t) => { el.value = t; el.dispatchEvent(new Event('input')); }",
            t_end / 3,
        )
        t_mid = float(_text(page, "#t").split()[0])
        assert t_mid <= t_end / 3 + 0.2 and t_mid < t_end - 2
        assert page.get_attribute("#frame", "src") != end_frame
        n_events = page.eval_on_selector_all("#events li", "els => els.length")
        page.click("#follow")
        assert float(_text(page, "#t").split()[0]) == t_end
        assert page.eval_on_selector_all("#events li", "els => els.length") > n_events
        shot = tmp_path / "live_page_replay.png"
        page.screenshot(path=str(shot), full_page=True)
        keep_artefact(shot)
        _only_loopback(page.requests)
