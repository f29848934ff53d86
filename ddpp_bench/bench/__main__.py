"""``python -m ddpp_bench.bench {env,learner,collect,visibility,cloth,population} [--help]``."""

from __future__ import annotations

from typing import Annotated, Union

import tyro

from ddpp_bench.bench.env import EnvBenchConfig
from ddpp_bench.bench.env import main as env_main
from ddpp_bench.cli import command


@command
def cli() -> None:
    from ddpp_bench.bench.learner import LearnerBenchConfig
    from ddpp_bench.bench.learner import main as learner_main

    from ddpp_bench.bench.collect import CollectBenchConfig
    from ddpp_bench.bench.collect import main as collect_main

    from ddpp_bench.bench.visibility import VisibilityBenchConfig
    from ddpp_bench.bench.visibility import main as visibility_main

    from ddpp_bench.bench.cloth import ClothBenchConfig
    from ddpp_bench.bench.cloth import main as cloth_main

    from ddpp_bench.bench.population import PopulationBenchConfig
    from ddpp_bench.bench.population import main as population_main

    commands = {EnvBenchConfig: env_main, LearnerBenchConfig: learner_main, CollectBenchConfig: collect_main,
                VisibilityBenchConfig: visibility_main, ClothBenchConfig: cloth_main,
                PopulationBenchConfig: population_main}
    cfg = tyro.cli(Union[
        Annotated[EnvBenchConfig, tyro.conf.subcommand("env", description="env steps/s against a ManiSkill anchor")],
        Annotated[LearnerBenchConfig, tyro.conf.subcommand("learner", description="agent update steps/s against a raw forward+backward")],
        Annotated[CollectBenchConfig, tyro.conf.subcommand("collect", description="an iteration's data collection: sequential vs parallel envs")],
        Annotated[VisibilityBenchConfig, tyro.conf.subcommand("visibility", description="reaching moves that leave the image unchanged")],
        Annotated[ClothBenchConfig, tyro.conf.subcommand("cloth", description="one pick-and-place of the bare cloth (physics, optional render)")],
        Annotated[PopulationBenchConfig, tyro.conf.subcommand("population", description="K seeds in lockstep: per-seed against population learners")],
    ])
    commands[type(cfg)](cfg)


if __name__ == "__main__":
    cli()
