"""One-line motions against a running plcd: move, rotate, stiffness, reach, submit from standard
input — the same dry run as a task file, a one-line error for bad input, $PLCD_SOCKET honoured."""

from __future__ import annotations

import io
import json

import pytest

from plc_ctrl.commands import cli, client
from tests.shell.test_api import Plcd

pytestmark = pytest.mark.slow  # (a real-time plcd)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    d = Plcd(tmp_path_factory.mktemp("one_line") / "state")
    api = d.api()
    d.wait_state(api, "IDLE")
    api.close()
    yield d
    d.kill()


def _status(d: Plcd, capsys) -> dict:
    capsys.readouterr()
    assert cli.main(["status", "--socket", str(d.sock), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_move_and_rotate_move_the_joint_and_wait_for_it(daemon, capsys):
    sock = str(daemon.sock)
    assert cli.main(["move", "--joint", "2", "--q-deg", "36", "--wait", "--socket", sock]) == 0
    assert "every goal done" in capsys.readouterr().out
    assert _status(daemon, capsys)["q_deg_estimated"][1] == 36.0
    assert cli.main(["rotate", "--joint", "2", "--delta-deg", "-72", "--wait", "--socket", sock]) == 0
    assert _status(daemon, capsys)["q_deg_estimated"][1] == 324.0


def test_a_bad_one_line_motion_is_one_line_and_exit_2(daemon, capsys):
    sock = str(daemon.sock)
    capsys.readouterr()
    assert cli.main(["move", "--joint", "2", "--q-deg", "40", "--socket", sock]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("plc move: request: steps[0].move_joint.q_deg: must be a multiple of 36°"), err
    assert "\n" not in err
    with pytest.raises(SystemExit) as e:
        cli.main(["move", "--joint", "2", "--q-deg", "nan", "--socket", sock])
    assert e.value.code == 2 and "argument --q-deg: must be finite, got 'nan'" in capsys.readouterr().err
    assert cli.main(["wait", "-1", "--socket", sock]) == 2
    assert capsys.readouterr().err.strip() == "plc wait: request: submission: must be at least 0, got -1"


def test_stiffness_and_locate_find_the_daemon_by_plcd_socket(daemon, capsys, monkeypatch):
    monkeypatch.setenv("PLCD_SOCKET", str(daemon.sock))
    assert client.wants_client(["stiffness", "--tension-n", "firm"])
    assert not client.wants_client(["stiffness", "--config", "c.yaml", "--q-deg", "0"])  # the model
    assert cli.main(["stiffness", "--tension-n", "firm", "--joints", "1", "--wait", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and [g["kind"] for g in out["goals"]] == ["stiffness"]
    assert cli.main(["stiffness", "--tension-n", "medium", "--wait"]) == 0
    capsys.readouterr()
    # plc locate with the socket from the environment: plcd answers (not "give --config")
    here = _status(daemon, capsys)["tip_mm"]
    assert cli.main(["locate", "--tip-mm", *map(str, here), "--wait", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and [g["kind"] for g in out["goals"]] == ["locate"]


def test_reach_and_submit_from_standard_input(daemon, capsys, monkeypatch):
    sock = str(daemon.sock)
    here = _status(daemon, capsys)["tip_mm"]
    assert cli.main(["reach", "--target-mm", *map(str, here), "--tolerance-mm", "1", "--wait", "--socket", sock]) == 0
    assert _status(daemon, capsys)["tip_mm"] == pytest.approx(here, abs=1.0)
    task = b"name: from stdin\nsteps:\n  - move_joint: {joint: 3, q_deg: 72}\n"
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(task)))
    assert cli.main(["submit", "-", "--wait", "--socket", sock]) == 0
    assert _status(daemon, capsys)["q_deg_estimated"][2] == 72.0
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(b"steps: [")))
    assert cli.main(["submit", "-", "--socket", sock]) == 2
    assert capsys.readouterr().err.startswith("plc submit: <stdin>")
