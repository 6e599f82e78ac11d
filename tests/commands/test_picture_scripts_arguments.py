"""`python -m plc_ctrl.commands.plots` and `python tools/gen_pictures.py` parse their arguments:
--help prints help and exits 0, an unknown option is an error (exit 2), and neither writes a
folder named after the option (they used to render every picture into `--help/`)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import ROOT

SCRIPTS = {
    "plots": [sys.executable, "-m", "plc_ctrl.commands.plots"],
    "gen_pictures": [sys.executable, str(ROOT / "tools" / "gen_pictures.py")],
}
DEFAULT_OUTDIR = {"plots": "(default: docs)", "gen_pictures": "(default: docs/img of the checkout)"}


def run(cwd, argv):
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.slow  # a python process each
@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_help_prints_help_and_writes_nothing(tmp_path, name):
    r = run(tmp_path, SCRIPTS[name] + ["--help"])
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: ") and "[OUTDIR]" in r.stdout
    assert DEFAULT_OUTDIR[name] in " ".join(r.stdout.split())
    assert r.stderr == ""
    assert list(tmp_path.iterdir()) == []  # no --help/ (nor anything else)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_an_unknown_option_is_an_error(tmp_path, name):
    r = run(tmp_path, SCRIPTS[name] + ["--bogus"])
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines()[-1].endswith("error: unrecognized arguments: --bogus")
    assert list(tmp_path.iterdir()) == []
    r = run(tmp_path, SCRIPTS[name] + ["out", "extra"])  # one OUTDIR at most
    assert r.returncode == 2 and "unrecognized arguments: extra" in r.stderr
    assert list(tmp_path.iterdir()) == []
