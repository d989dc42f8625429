"""Every command in COMMISSIONING.md runs on the virtual rig (or is skipped, with the reason).

The ```bash blocks are extracted; each line is a command. Hardware-only commands run in
their virtual or dry-run form (`--rig rig.toml` -> `--rig virtual`, `firmware flash` ->
`--dry-run`) or are listed in SKIPPED with the reason. A line ending in `# exit N` must exit
N. The virtual rig uses the paper's line as its prediction here (SOFTBEND_VIRTUAL_PREDICTION
= paper) so the ramps do not wait for an FE solve.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "COMMISSIONING.md"

SKIPPED = {
    "make setup": "builds the environment the tests already run in (minutes)",
    "ls -l /dev/serial/by-id/": "lists real USB serial devices; none on a test machine",
    "sudo usermod": "changes the user's groups (root, real machine)",
    'echo "$USER - rtprio 1"': "writes the machine's limits.d (root, real machine)",
    "ffmpeg -f v4l2": "needs a V4L2 camera; the test renders the board views instead",
}


def doc_commands() -> list[str]:
    text = DOC.read_text(encoding="utf-8")
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            if line.strip() and not line.strip().startswith("#"):
                out.append(line.strip())
    return out


def virtual_form(cmd: str) -> tuple[str | None, int, str]:
    """(the command to run or None, the exit code it must give, why it is changed)."""
    m = re.search(r"#\s*exit\s+(\d+)\s*$", cmd)
    want = int(m.group(1)) if m else 0
    cmd = re.sub(r"\s*#.*$", "", cmd)
    for prefix, reason in SKIPPED.items():
        if cmd.startswith(prefix):
            return None, want, reason
    if not cmd.startswith("softbend "):
        raise AssertionError(f"COMMISSIONING.md command neither runnable nor skipped: {cmd}")
    why = ""
    if " --rig rig.toml" in cmd and not cmd.startswith("softbend rig "):
        cmd, why = cmd.replace("--rig rig.toml", "--rig virtual"), "virtual rig"
    if cmd.startswith("softbend firmware flash"):
        cmd, why = cmd + " --dry-run", "dry run"
    if cmd.startswith(("softbend ramp", "softbend block")) and "--dry-run" not in cmd:
        cmd += " --quiet"
    return cmd, want, why


def test_every_command_is_runnable_or_skipped_with_a_reason():
    cmds = doc_commands()
    assert len(cmds) >= 15
    for c in cmds:
        virtual_form(c)  # raises for a command the test does not know
    text = " ".join(cmds)
    for needed in (
        "softbend doctor",
        "softbend rig init",
        "firmware flash",
        "--valve-calibration",
        "calibrate-camera",
        "markers",
        "--dry-run",
        "softbend report",
    ):
        assert needed in text


def test_readme_links_commissioning():
    assert "COMMISSIONING.md" in (ROOT / "README.md").read_text(encoding="utf-8")


def _board_views(folder: Path) -> None:
    """The virtual form of photographing the printed board: rendered views."""
    import cv2

    from vision.calibration import synthetic_views
    from vision.synth import CameraModel

    folder.mkdir()
    for i, view in enumerate(synthetic_views(CameraModel(), count=12, seed=3)):
        image = view[0] if isinstance(view, tuple) else view
        cv2.imwrite(str(folder / f"view{i:02d}.png"), image)


@pytest.mark.slow
def test_every_command_runs_on_the_virtual_rig(tmp_path):
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    env["SOFTBEND_VIRTUAL_PREDICTION"] = "paper"
    env["SOFTBEND_CACHE"] = str(tmp_path / "cache")
    ran, skipped = [], []
    for line in doc_commands():
        cmd, want, why = virtual_form(line)
        if cmd is None:
            skipped.append((line, why))
            continue
        if cmd.startswith("softbend calibrate-camera"):
            _board_views(tmp_path / "board-views")
        proc = subprocess.run(
            ["bash", "-c", cmd],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == want, (
            f"{cmd} ({why}): exit {proc.returncode}\n{proc.stderr[-2000:]}"
        )
        assert "Traceback" not in proc.stderr, cmd
        ran.append(shlex.split(cmd)[1])
    assert {"rig", "doctor", "firmware", "ramp", "calibrate-camera", "report"} <= set(ran)
    assert len(skipped) == len(SKIPPED)
    assert (tmp_path / "rig.toml").exists() and (tmp_path / "camera.json").exists()
    assert '"ok": true' in (tmp_path / "doctor.json").read_text()
