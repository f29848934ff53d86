"""The experiment scripts: valid bash, and bad arguments refused before anything trains."""

import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((REPO / "scripts").glob("*.sh"))


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_script_parses(script):
    subprocess.run(["bash", "-n", str(script)], check=True)


@pytest.mark.parametrize("args, env, message", [
    (["scripts/tune_studies.sh", "everything"], {}, "usage"),
    (["scripts/tune_studies.sh", "reach"], {"STREAMS": "1 3"}, "unknown stream 3"),
    (["scripts/tune_studies.sh", "reach"], {"STREAMS": "2 2"}, "names a stream twice"),
])
def test_bad_arguments_are_refused(args, env, message):
    # PY=false: anything that got as far as Python would fail differently (and train nothing)
    out = subprocess.run(["bash", *args], cwd=REPO, capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "PY": "false", **env})
    assert out.returncode == 2 and message in out.stderr
