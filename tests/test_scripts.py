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
    (["scripts/final_runs.sh"], {"STAGES": "reach6_demos bogus"}, "unknown stage bogus"),
])
def test_bad_arguments_are_refused(args, env, message):
    # PY=false: anything that got as far as Python would fail differently (and train nothing)
    out = subprocess.run(["bash", *args], cwd=REPO, capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "PY": "false", **env})
    assert out.returncode == 2 and message in out.stderr


def test_final_runs_stages_algorithms_settings_and_seeds(tmp_path):
    # A stub interpreter: `tune --best` answers a tuned flag, every sweep is logged, nothing trains.
    log = tmp_path / "calls"
    stub = tmp_path / "py"
    stub.write_text('#!/bin/bash\nif [[ " $* " == *" --best "* ]]; then a=${@: -2:1}; echo "--algos $a --tuned-$a"; '
                    f'else echo "$*" >> {log}; fi\n')
    stub.chmod(0o755)
    def sweeps(**env):
        log.unlink(missing_ok=True)
        subprocess.run(["bash", "scripts/final_runs.sh"], cwd=REPO, check=True,
                       env={"PATH": "/usr/bin:/bin", "PY": str(stub), **env})
        return [line.split() for line in log.read_text().splitlines()]
    def value(call, flag):
        return call[call.index(flag) + 1]
    def algos(call):  # the names after --algos, up to the next flag
        rest = call[call.index("--algos") + 1:]
        return rest[:next((i for i, a in enumerate(rest) if a.startswith("--")), len(rest))]

    agents = ["duel_ddpp", "ddpp", "dqn", "duel_dqn", "mdqn", "drq"]
    calls = sweeps(STAGES="reach6_demos cloth_transfer cloth reach15_paper")
    by_run = {(value(c, "--tasks"), value(c, "--out-root"), algo): c for c in calls for algo in algos(c)}
    assert sorted(by_run) == sorted(
        [("PlanarReach6-v1", "results/final/planner_demos", a) for a in agents + ["duel_ddpp_aug"]]
        + [("FlipCloth-v0", "results/final/cloth_transfer", a) for a in agents]
        + [("FlipCloth-v0", "results/final/paper", a) for a in agents]
        + [("PlanarReach15-v1", "results/final/paper", a) for a in agents])
    # the cloth's defaults in one sweep; every other stage tuned, one sweep per algorithm
    assert [algos(c) for c in calls if value(c, "--out-root") == "results/final/paper"
            and value(c, "--tasks") == "FlipCloth-v0"] == [agents]
    for (task, root, algo), call in by_run.items():
        tuned = task != "FlipCloth-v0" or root.endswith("cloth_transfer")
        assert (f"--tuned-{algo}" in call) == tuned
        assert value(call, "--protocol") == ("planner_demos" if root.endswith("planner_demos") else "paper")
        assert value(call, "--seeds") == {"PlanarReach6-v1": "0-9", "PlanarReach15-v1": "0-4", "FlipCloth-v0": "0-4"}[task]
    # ALGOS narrows every stage
    calls = sweeps(STAGES="reach6_paper cloth", ALGOS="dqn")
    assert [(value(c, "--tasks"), algos(c)) for c in calls] == [("PlanarReach6-v1", ["dqn"]), ("FlipCloth-v0", ["dqn"])]
