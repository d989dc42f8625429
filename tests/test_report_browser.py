"""The report as a person sees it: opened in headless Chromium (Debian's /usr/bin/chromium)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from _live_helpers import CHROMIUM, CHROMIUM_ARGS
from _report_helpers import shared_three_run_report

pytestmark = pytest.mark.chromium

if not Path(CHROMIUM).exists():
    pytest.skip("Debian's chromium is not installed (make setup)", allow_module_level=True)


def chromium(url: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [
        CHROMIUM,
        *CHROMIUM_ARGS,
        f"--user-data-dir={profile}",
        "--virtual-time-budget=3000",
        *args,
        url,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def load_check(dom: str) -> dict:
    m = re.search(r'<div id="load-check"([^>]*)>', dom)
    assert m, "no #load-check in the dumped DOM"
    return dict(re.findall(r'data-([a-z-]+)="([^"]*)"', m.group(1)))


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    return shared_three_run_report(tmp_path_factory)


def test_every_image_loads_and_nothing_is_requested_from_outside(three, tmp_path):
    import cv2

    html = three["html"]
    n_img = html.read_text().count("<img ")
    shot = html.parent / "report_screenshot.png"
    res = chromium(
        html.as_uri(), tmp_path / "profile", "--dump-dom", f"--screenshot={shot}",
        "--window-size=1100,2600", "--hide-scrollbars",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    print(f"screenshot: {shot}")
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (2600, 1100)
    assert img.std() > 20  # not a blank page
    # the summary table's paper column (light yellow, #fff8e1) is on screen
    assert ((img[..., 0] == 0xE1) & (img[..., 1] == 0xF8) & (img[..., 2] == 0xFF)).sum() > 5000
    check = load_check(res.stdout)
    assert check["state"] == "ok", check
    assert int(check["images-total"]) == n_img == 14
    assert int(check["images-loaded"]) == n_img
    assert check["outside-requests"] == "0"
    assert "Bending actuator: simulation vs experiment" in res.stdout


def test_the_check_catches_an_outside_request_and_a_broken_image(three, tmp_path):
    """A negative control: the same page with an outside image and a broken one."""
    text = three["html"].read_text()
    text = text.replace(
        "<body>",
        '<body><img src="http://127.0.0.1:9/leak.png" alt="leak">'
        '<img src="data:image/png;base64,AAAA" alt="broken">',
        1,
    )
    bad = tmp_path / "bad.html"
    bad.write_text(text)
    res = chromium(bad.as_uri(), tmp_path / "profile", "--dump-dom")
    check = load_check(res.stdout)
    assert check["state"] == "failed"
    assert int(check["images-loaded"]) == int(check["images-total"]) - 2
    assert int(check["outside-requests"]) >= 1 and "127.0.0.1" in check["outside-list"]


def test_it_prints(three, tmp_path):
    html = three["html"]
    pdf = tmp_path / "report.pdf"
    res = chromium(
        html.as_uri(), tmp_path / "p2", f"--print-to-pdf={pdf}", "--no-pdf-header-footer"
    )
    assert res.returncode == 0 and pdf.is_file(), res.stderr[-2000:]
    pages = len(re.findall(rb"/Type\s*/Page[^s]", pdf.read_bytes()))
    assert pages >= 4  # the summary, then each run starting on a new page


def test_the_study_page_loads_in_chromium_with_its_figures_and_verdicts(tmp_path):
    """The study section (hand-made runs of two specimens, a band file): every image
    decodes, nothing is requested from outside, the verdict is on the page."""
    import json

    import cv2
    from _study_helpers import BAND, make_study

    from rig.report import write_report

    dirs = make_study(tmp_path / "runs")
    band = tmp_path / "band.json"
    band.write_text(json.dumps(BAND))
    html = write_report(dirs, out=tmp_path / "study.html", sim="none", band=str(band))
    shot = tmp_path / "study.png"
    res = chromium(
        html.as_uri(), tmp_path / "profile", "--dump-dom", f"--screenshot={shot}",
        "--window-size=1100,1800", "--hide-scrollbars",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    check = load_check(res.stdout)
    assert check["state"] == "ok", check
    assert (
        int(check["images-loaded"]) == int(check["images-total"]) == html.read_text().count("<img ")
    )
    assert check["outside-requests"] == "0"
    dom = res.stdout
    assert dom.count('class="study-group"') == 1 and 'data-inside-band="false"' in dom
    assert "Angle against pressure" in dom and "Blocking force against pressure" in dom
    img = cv2.imread(str(shot))
    assert img is not None and img.std() > 20  # not a blank page
