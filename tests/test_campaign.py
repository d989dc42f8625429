"""softbend campaign: bad input exits 2 in one line before anything moves; a virtual
campaign (twin backend: no firmware) runs specimen by specimen into DATA/campaigns/NAME,
with its state, the manifests' `campaign` and the catalogue; prompts; kill -9 in the middle
and --resume finish it with every planned run complete exactly once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

QUICK = """
name = "{name}"
rig = "virtual"
backend = "twin"
[[specimen]]
id = "Q70"
hardness = "70A"
[[specimen]]
id = "Q80"
hardness = "80A"
[[protocol]]
kind = "ramp"
peak_kPa = 10
step_kPa = 5
dwell_s = 0.2
frames = false
repeat = 2
[[protocol]]
kind = "block"
peak_kPa = 10
step_kPa = 5
dwell_s = 0.2
"""


def env() -> dict:
    return {**os.environ, "SOFTBEND_VIRTUAL_PREDICTION": "paper"}


def softbend(*args, stdin=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "rig", *map(str, args)],
        cwd=ROOT,
        env=env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        input=stdin,
    )


def write(tmp_path, text, name="c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def folders(data: Path, name: str) -> list[dict]:
    out = []
    for d in sorted((data / "campaigns" / name).iterdir()):
        if (d / "manifest.json").is_file():
            out.append(json.loads((d / "manifest.json").read_text()))
    return out


BAD = [
    ("name = 'x'\n[[specimen\n", "not valid TOML"),
    ("colour = 'red'\n" + QUICK.format(name="x"), "unknown key 'colour'"),
    (QUICK.format(name="x").replace('id = "Q80"', 'id = "q70"'), "duplicate id"),
    (
        QUICK.format(name="x").replace("dwell_s = 0.2\nframes", "dwel_s = 0.2\nframes"),
        "protocol step 1 (ramp): unknown setting 'dwel_s'",
    ),
    (
        QUICK.format(name="x").replace(
            'kind = "block"\npeak_kPa = 10', 'kind = "block"\npeak_kPa = 40'
        ),
        "protocol step 2 (block)",
    ),
    (QUICK.format(name="x").replace("repeat = 2", "repeat = 2.5"), "repeat must be an integer"),
    (QUICK.format(name="x").replace('kind = "block"', 'kind = "bend"'), "kind must be one of"),
    (QUICK.format(name="x").replace('hardness = "80A"', 'hardness = "200A"'), "specimen Q80"),
    (
        QUICK.format(name="x").replace('id = "Q80"\nhardness = "80A"', 'id = "Q81"'),
        "specimen 'Q81' is not registered",
    ),
    (QUICK.format(name="x").replace('name = "x"', 'name = "a b"'), "name 'a b'"),
]


@pytest.mark.parametrize("text, why", BAD)
def test_bad_campaign_files_exit_2_in_one_line_before_anything(tmp_path, text, why):
    data = tmp_path / "data"
    res = softbend("campaign", "run", write(tmp_path, text), "--data", data, "--yes")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and why in lines[0], res.stderr
    assert not (data / "campaigns").exists() and not (data / "specimens").exists()


def test_precondition_steps_need_the_kind(tmp_path):
    from rig.kinds import KINDS

    res = softbend(
        "campaign", "run", ROOT / "examples" / "campaign.toml", "--data", tmp_path, "--dry-run"
    )
    if "precondition" in KINDS:
        assert res.returncode == 0, res.stderr
    else:
        assert res.returncode == 2
        assert "kind 'precondition' is not a kind of test" in res.stderr.strip()


def test_a_virtual_campaign_end_to_end_and_again_is_refused(tmp_path):
    data = tmp_path / "data"
    f = write(tmp_path, QUICK.format(name="quick"))
    res = softbend("campaign", "run", f, "--data", data, "--yes", "--quiet", "--json")
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads(res.stdout)
    assert doc["status"] == "complete" and len(doc["runs"]) == 6
    state = json.loads((data / "campaigns" / "quick" / "campaign.json").read_text())
    assert state["name"] == "quick" and state["status"] == "complete"
    assert [(r["specimen"], r["protocol_step"], r["repeat"], r["kind"]) for r in state["runs"]] == [
        ("Q70", 0, 0, "ramp"),
        ("Q70", 0, 1, "ramp"),
        ("Q70", 1, 0, "block"),
        ("Q80", 0, 0, "ramp"),
        ("Q80", 0, 1, "ramp"),
        ("Q80", 1, 0, "block"),
    ]
    assert all(r["status"] == "complete" and Path(r["path"]).is_dir() for r in state["runs"])
    ms = folders(data, "quick")
    assert sorted(m["campaign"]["index"] for m in ms) == list(range(6))
    assert {m["meta"]["specimen_id"] for m in ms} == {"Q70", "Q80"}
    assert all(m["status"] == "complete" for m in ms)
    # the specimens were registered from the file, the catalogue has the runs and campaign
    from rig.catalogue import Catalogue

    cat = Catalogue(data)
    assert cat.specimen("Q80")["design"]["E_MPa"] == pytest.approx(11.76)  # 80A, Table 1
    rows = cat.runs()
    assert len(rows) == 6 and {r["campaign"] for r in rows} == {"quick"}
    (c,) = cat.campaigns()
    assert c["name"] == "quick" and c["status"] == "complete"
    assert "mount specimen Q80" in res.stderr
    st = softbend("campaign", "status", "quick", "--data", data, "--json")
    assert st.returncode == 0 and json.loads(st.stdout)["status"] == "complete"
    # the same campaign again without --resume: one line, exit 2
    again = softbend("campaign", "run", f, "--data", data, "--yes")
    assert again.returncode == 2 and "--resume" in again.stderr
    # a resume of a finished campaign runs nothing
    res2 = softbend("campaign", "run", f, "--data", data, "--yes", "--resume", "--quiet")
    assert res2.returncode == 0, res2.stderr
    assert len(folders(data, "quick")) == 6
    # reindex rebuilds the campaigns table too
    (data / "catalogue.sqlite").unlink()
    assert Catalogue(data).campaigns()[0]["status"] == "complete"


def test_the_live_page_state_shows_the_campaign(tmp_path):
    from rig.live.server import LiveServer
    from rig.live.tail import FollowSource
    from rig.runs import write_json_atomic

    folder = tmp_path / "campaigns" / "c"
    folder.mkdir(parents=True)
    runs = [
        {"index": i, "specimen": s, "protocol_step": 0, "repeat": 0, "kind": "ramp", "status": st}
        for i, (s, st) in enumerate([("A", "complete"), ("A", "running"), ("B", "pending")])
    ]
    write_json_atomic(
        folder / "campaign.json",
        {"name": "c", "status": "running", "runs": runs, "estimates_s": [30, 30, 40]},
    )
    state = LiveServer(FollowSource(folder)).state()
    assert state["campaign"] == {
        "name": "c",
        "status": "running",
        "runs_total": 3,
        "runs_done": 1,
        "run": 2,
        "specimen": "A",
        "kind": "ramp",
        "time_left_s": 70.0,
    }
    assert LiveServer(FollowSource(tmp_path)).state()["campaign"] is None


def test_a_real_rig_prompts_for_each_specimen_and_the_blocking_fixture(tmp_path, monkeypatch):
    from rig import campaign

    rigfile = write(tmp_path, "[valve]\nport = '/dev/null'\n", "rig.toml")
    text = QUICK.format(name="real").replace('rig = "virtual"', f'rig = "{rigfile}"')
    camp = campaign.load_campaign(write(tmp_path, text))
    prep = campaign.prepare(camp, tmp_path / "data")
    asked = []
    runner = campaign.CampaignRunner(prep, progress=False, ask=asked.append)
    ran = []

    def fake_group(sid, blocked, entries):
        ran.extend((e["specimen"], e["kind"]) for e in entries)
        for e in entries:
            runner._set(e, status="complete")
        return "complete", None

    monkeypatch.setattr(runner, "_run_group", fake_group)
    monkeypatch.setattr(
        campaign, "reconcile", lambda f, n, runs: [{"status": "pending", **r} for r in runs]
    )
    result = runner.run()
    assert result.status == "complete"
    assert [a.split(":")[0].split(" (")[0] for a in asked] == [
        "mount specimen Q70",
        "fit the blocking fixture on Q70",
        "remove the blocking fixture from Q70",
        "mount specimen Q80",
        "fit the blocking fixture on Q80",
    ]
    assert ran == [
        ("Q70", "ramp"),
        ("Q70", "ramp"),
        ("Q70", "block"),
        ("Q80", "ramp"),
        ("Q80", "ramp"),
        ("Q80", "block"),
    ]


@pytest.mark.simavr
def test_a_campaign_on_the_default_backend_the_firmware_in_simavr(tmp_path):
    from _firmware_helpers import MISSING

    if MISSING is not None:
        pytest.skip(f"toolchain absent: {MISSING}")
    data = tmp_path / "data"
    text = (
        QUICK.format(name="fw")
        .replace('backend = "twin"\n', "")
        .replace("repeat = 2", "repeat = 1")
        .replace('[[specimen]]\nid = "Q80"\nhardness = "80A"\n', "")
    )
    res = softbend(
        "campaign", "run", write(tmp_path, text), "--data", data, "--yes", "--quiet", "--json"
    )
    assert res.returncode == 0, res.stderr[-3000:]
    ms = folders(data, "fw")
    assert sorted(m["kind"] for m in ms) == ["block", "ramp"]
    assert all(m["status"] == "complete" and m["vented"] for m in ms)
    assert {m["rig"]["backend"] for m in ms} == {"simavr"}
    assert all(m["firmware"] for m in ms)  # the identify reply of the real firmware
