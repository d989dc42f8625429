"""The rig-file schema (rig/rigfile.py), `softbend rig init|check`, and bad rig files."""

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig import rigfile
from rig.cli import main

ROOT = Path(__file__).resolve().parent.parent


def run_main(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_example_rig_file_is_what_rig_init_writes():
    text = (ROOT / "examples" / "rig.toml").read_text(encoding="utf-8")
    assert text == rigfile.render(), "regenerate: softbend rig init examples/rig.toml --force"


def test_rendered_file_has_every_key_at_its_default():
    text = rigfile.render()
    config = rigfile.validate(rigfile.parse(text))
    for key in rigfile.KEYS:
        if key.default is None:  # unset by default: shown commented, with an example
            assert key.name not in config[key.section], key
            assert f"# {key.name} = " in text, key
            # the example is valid: uncommented, it passes validation
            one = rigfile.parse(
                f"[{key.section}]\n"
                + f"{key.name} = "
                + text.split(f"# {key.name} = ")[1].split("  #")[0].split("\n")[0]
            )
            rigfile.validate(one, require_valve=False)
        else:
            assert config[key.section][key.name] == key.default, key
    assert all(len(line) <= 99 for line in text.splitlines())
    for section in ("actuator", "meta", "camera"):
        assert f"[{section}]" in text
    for name in ("calibration", "marker_mm", "zero_frame", "resolution", "exposure", "fps"):
        assert name in {k.name for k in rigfile.KEYS if k.section == "camera"}


def test_meta_keeps_other_keys_and_actuator_takes_design_fields():
    doc = rigfile.parse("[valve]\nport = 'x'\n[meta]\nbatch = 'B7'\n[actuator]\nT_mm = 2.0\n")
    config = rigfile.validate(doc)
    assert config["meta"] == {"batch": "B7"} and config["actuator"] == {"T_mm": 2.0}


def test_rig_init_writes_refuses_to_overwrite_and_forces(tmp_path, capsys):
    f = tmp_path / "rig.toml"
    code, _, err = run_main(capsys, "rig", "init", str(f))
    assert code == 0 and f.read_text() == rigfile.render()
    f.write_text("# mine\n")
    code, _, err = run_main(capsys, "rig", "init", str(f))
    assert code == 2 and "exists" in err and len(err.strip().splitlines()) == 1
    assert f.read_text() == "# mine\n"  # bad input changes nothing
    code, _, _ = run_main(capsys, "rig", "init", str(f), "--force")
    assert code == 0 and f.read_text() == rigfile.render()
    code, _, err = run_main(capsys, "rig", "check", str(f))
    assert code == 0 and "ok" in err


BAD = [
    ('[force]\nbaud = "fast"\n', "[force] baud", "expected an integer"),
    ("[valve]\nport = 'x'\nbaud = 1234\n", "[valve] baud", "must be one of"),
    ("[valve]\nport = 'x'\nspeed = 1\n", "unknown key [valve] speed", "known:"),
    ("[valves]\nport = 'x'\n", "unknown section [valves]", ""),
    ("port = 'x'\n", "outside a section", ""),
    ("[valve]\nport = 'x'\n[force]\nrate_hz = nan\n", "[force] rate_hz", "finite"),
    ("[valve]\nport = 'x'\n[force]\nrate_hz = inf\n", "[force] rate_hz", "finite"),
    ("[valve]\nport = 'x'\n[force]\nchannel = 9\n", "[force] channel", "<= 8"),
    ("[valve]\nport = 'x'\n[force]\nsign = 2\n", "[force] sign", "one of"),
    ("[valve]\nport = 'x'\n[calibrator]\nregex = '(\\d+)'\n", "regex", "(?P<value>"),
    ("[valve]\nport = 'x'\n[calibrator]\nregex = '(?P<value>'\n", "regex", "regular"),
    ("[valve]\nport = 'x'\n[calibrator]\nunit = 'furlong'\n", "unit", "pressure unit"),
    ("[valve]\nport = 'x'\n[actuator]\nhardness = 'hard'\n", "hardness", "Shore"),
    ("[valve]\nport = 'x'\n[actuator]\nn = 2.5\n", "[actuator] n", "integer"),
    ("[valve]\nport = 'x'\n[meta]\nnote = 3\n", "[meta] note", "string"),
    ("[valve]\nport = 'x'\n[camera]\nfps = true\n", "[camera] fps", "a number"),
    ("[valve]\nport = 'x'\n[camera]\nresolution = '1280'\n", "[camera] resolution", "WIDTHxHEIGHT"),
    ("[valve]\nport = 'x'\n[camera]\nmethod = 'eyes'\n", "[camera] method", "one of"),
    ("[valve]\nport = 'x'\n[actuator]\nnu = 0.7\n", "[actuator] nu", "<= 0.5"),
    ("[valve]\nport = 'x'\n[meta]\nbatch = [1, 2]\n", "[meta] batch", "a string, number"),
    ("[valve]\nport = 'x'\ncamera = 3\n", "[valve] camera", "unknown key"),
    ("[valve]\nbaud = 115200\n", "[valve] port is required", ""),
    ("[valve\nport = 'x'\n", "not valid TOML", ""),
]


@pytest.mark.parametrize(("text", "names", "problem"), BAD)
def test_bad_rig_files_exit_2_in_one_line(tmp_path, capsys, text, names, problem):
    f = tmp_path / "rig.toml"
    f.write_text(text, encoding="utf-8")
    code, out, err = run_main(capsys, "rig", "check", str(f))
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert names in lines[0] and problem in lines[0]


@pytest.mark.parametrize(
    "make",
    [
        lambda p: p.mkdir(),
        lambda p: p.write_bytes(bytes(range(256)) * 4),
        lambda p: p.write_text("[valve]\nport = 'x'\n", encoding="utf-16"),
        lambda p: p.write_bytes(b"[valve]\nport = '\xff\xfe'\n"),
        lambda p: None,  # missing
    ],
    ids=["folder", "binary", "utf-16", "latin-1", "missing"],
)
def test_unreadable_rig_files_exit_2_on_ramp(tmp_path, capsys, make):
    f = tmp_path / "rig.toml"
    make(f)
    code, out, err = run_main(capsys, "ramp", "--rig", str(f), "--quiet")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(f) in err


def test_bad_baud_exits_2_from_the_real_command_line(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text('[valve]\nport = "/dev/null"\nbaud = "fast"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "rig", "ramp", "--rig", str(f)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == (
        f'softbend ramp: error: {f}: [valve] baud = "fast": expected an integer'
    )


# -- the property: any rig file -> exit 0 or 2, one line, no traceback, under a second ---------
_scalars = st.one_of(
    st.text(max_size=12),
    st.integers(min_value=-(10**12), max_value=10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
)
_values = st.one_of(_scalars, st.lists(_scalars, max_size=3))
_names = st.one_of(
    st.sampled_from([k.name for k in rigfile.KEYS]), st.from_regex(r"[a-z_]{1,8}", fullmatch=True)
)
_sections = st.one_of(
    st.sampled_from(list(rigfile.SECTIONS)), st.from_regex(r"[a-z]{1,8}", fullmatch=True)
)


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return '"' + "".join(c if c.isalnum() or c in " ._-/" else "" for c in v) + '"'


_docs = st.dictionaries(_sections, st.dictionaries(_names, _values, max_size=6), max_size=5)


@st.composite
def rig_texts(draw):
    kind = draw(st.sampled_from(["doc", "default-mutated", "bytes"]))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    if kind == "doc":
        doc = draw(_docs)
        parts = []
        for s, table in doc.items():
            parts.append(f"[{s}]")
            parts += [f"{k} = {_toml(v)}" for k, v in table.items()]
        return ("\n".join(parts) + "\n").encode()
    lines = rigfile.render().splitlines()
    i = draw(st.integers(0, len(lines) - 1))
    key = lines[i].split(" = ")[0] if " = " in lines[i] else "x"
    lines[i] = f"{key} = {_toml(draw(_values))}"
    return ("\n".join(lines) + "\n").encode()


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(rig_texts())
def test_any_rig_file_gives_exit_0_or_2_in_one_line(tmp_path, capsys, data):
    f = tmp_path / "rig.toml"
    f.write_bytes(data)
    t0 = time.monotonic()
    code, out, err = run_main(capsys, "rig", "check", str(f))
    elapsed = time.monotonic() - t0
    assert code in (0, 2), err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and "failed:" not in err
    # no device is opened, nothing waits (a generous bound: this machine is shared and busy)
    assert elapsed < 10.0
