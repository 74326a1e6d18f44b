"""The relight editor's command line: bad input is refused before any work."""

import json
import shutil

import pytest

from conftest import run_cli


@pytest.fixture()
def sunny_room(room, tmp_path):
    dst = tmp_path / "room"
    shutil.copytree(room, dst)
    data = json.loads((dst / "scene.json").read_text())
    data["lighting"]["sun"] = {"direction": [0.5, 0.5, 0.70710678]}
    (dst / "scene.json").write_text(json.dumps(data))
    return dst


def bad(p, *needles, out=None):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    for n in needles:
        assert n in p.stderr, (n, p.stderr)
    if out is not None:
        assert not out.exists()


def test_sun_below_horizon(sunny_room, tmp_path):
    out = tmp_path / "o"
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,-5", "--weights",
                sunny_room / "scene.json", "--out", out), "below the horizon", out=out)
    bad(run_cli("chain", sunny_room, "relight", "--sun", "north", "--out", out), "--sun",
        out=out)


def test_missing_and_corrupt_weights(sunny_room, tmp_path):
    out = tmp_path / "o"
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,30", "--weights",
                tmp_path / "none.safetensors", "--out", out), "none.safetensors", "not found",
        out=out)
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"\x00\x01garbage")
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,30", "--weights", broken,
                "--out", out), "broken.safetensors", out=out)


def test_no_proxy(sunny_room, tmp_path):
    data = json.loads((sunny_room / "scene.json").read_text())
    data["proxy"] = None
    (sunny_room / "scene.json").write_text(json.dumps(data))
    out = tmp_path / "o"
    bad(run_cli("chain", sunny_room, "relight", "--sun", "120,30", "--out", out),
        "needs a proxy", "mvframe reconstruct", out=out)


def test_no_source_sun(room, tmp_path):
    out = tmp_path / "o"
    w = tmp_path / "w.safetensors"
    w.write_bytes(b"x")
    bad(run_cli("chain", room, "relight", "--sun", "120,30", "--weights", w, "--out", out),
        "no sun direction", "--source-sun", out=out)
