"""The reported experiments as data: the stages build the sweeps the flag strings of the tuner
build (the bash script they replace pasted those), and bad choices are refused."""

import functools
import shlex
from pathlib import Path

import pytest
import tyro

from ddpp_bench.evidence.experiments import ExperimentsConfig, plan, stage_sweeps
from ddpp_bench.evidence.stages import REPORTED, STAGES, StageName
from ddpp_bench.sweep import SweepConfig
from ddpp_bench.tune import TuneConfig, best_sweep_flags

REPO = Path(__file__).resolve().parents[1]


def test_every_stage_is_named_and_the_reported_ones_are_the_default():
    assert set(STAGES) == set(StageName.__args__) and ExperimentsConfig().stages == list(REPORTED)
    folders = {(s.task, s.folder) for s in STAGES.values()}
    assert ("PlanarReach15-v1", "paper") in folders and ("FlipCloth-v0", "cloth_transfer") in folders


@functools.cache
def tuned_flags(algo: str, protocol: str) -> str:
    return best_sweep_flags(TuneConfig(task="PlanarReach6-v1", algo=algo, protocol=protocol,
                                       out_root=REPO / "results/tuning"))


@pytest.mark.parametrize("name", [n for n in REPORTED if STAGES[n].tuned_under is not None])
def test_tuned_stages_equal_the_sweeps_their_flags_give(name):
    """Each algorithm's sweep equals the one ``tune --best``'s flags parse into (the route of
    the runs in results/final/)."""
    stage = STAGES[name]
    cfg = ExperimentsConfig(tuning_root=REPO / "results/tuning", out_root=Path("results/final"))
    built = stage_sweeps(stage, cfg)
    assert [s.algos for s in built] == [[a] for a in stage.algos]
    for sweep_cfg in built:
        algo = sweep_cfg.algos[0]
        flags = tuned_flags(algo, stage.tuned_under)
        args = ["--tasks", stage.task, "--seeds", stage.seeds, "--workers", "2", "--protocol", stage.protocol,
                "--out-root", f"results/final/{stage.folder}", *shlex.split(flags)]
        assert sweep_cfg == tyro.cli(SweepConfig, args=args), algo


def test_a_stage_at_the_defaults_is_one_sweep_and_algos_narrow_every_stage():
    [cloth] = stage_sweeps(STAGES["cloth"], ExperimentsConfig())
    assert cloth.algos == list(STAGES["cloth"].algos) and cloth.ddpp == SweepConfig().ddpp
    assert cloth.out_root == Path("results/final/paper") and cloth.seeds == "0-4"
    sweeps = plan(ExperimentsConfig(stages=["reach6_paper", "cloth"], algos=["dqn"],
                                    tuning_root=REPO / "results/tuning"))
    assert [(s.tasks, s.algos) for s in sweeps] == [(["PlanarReach6-v1"], ["dqn"]), (["FlipCloth-v0"], ["dqn"])]


def test_a_stage_without_its_study_is_refused_before_anything_trains(tmp_path):
    with pytest.raises(SystemExit, match="no study"):
        plan(ExperimentsConfig(stages=["explore_reach6"], tuning_root=tmp_path))
    with pytest.raises(SystemExit):
        tyro.cli(ExperimentsConfig, args=["--stages", "bogus"])


@pytest.mark.parametrize("name", list(STAGES))
def test_the_published_runs_are_what_their_stage_trains(name):
    """Every run of a reported stage is in results/final/, finished, and made with the settings
    its stage's sweep gives, so `ddpp-bench experiments` has nothing left to train. A
    stage still being trained (the exploration stages) is held to that for each algorithm it
    has published."""
    from ddpp_bench.run_folder import finished_iterations
    from ddpp_bench.sweep import made_otherwise

    stage = STAGES[name]
    published = [a for a in stage.algos if (REPO / "results/final" / stage.folder / stage.task / a).is_dir()]
    if name in REPORTED:
        assert published == list(stage.algos)
    elif not published:
        pytest.skip(f"{name}: nothing published yet")
    cfg = ExperimentsConfig(algos=published, tuning_root=REPO / "results/tuning", out_root=REPO / "results/final")
    jobs = [job for sweep_cfg in stage_sweeps(stage, cfg) for job in sweep_cfg.jobs()]
    assert jobs and made_otherwise(jobs) == []
    assert [job.run_dir for job in jobs if finished_iterations(job.run_dir) < job.iterations] == []
