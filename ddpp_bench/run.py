"""``python -m ddpp_bench.run --task PlanarReach6-v1 --algo duel_ddpp --seed 0``: train (or
resume) one run; ``training.py`` has the schedule and what a run folder holds. Flags are parsed
before torch and the simulator load, so that ``--help`` comes at once."""

from __future__ import annotations

import shlex
import sys

import tyro

from ddpp_bench.config import RunConfig
from ddpp_bench.cli import command


@command
def main() -> None:
    cfg = tyro.cli(RunConfig)
    from ddpp_bench.training import RunInterrupted, train  # loads torch and the simulator

    try:
        train(cfg)
    except RunInterrupted as stop:
        again = sys.argv[1:] + ([] if cfg.resume or not stop.done else ["--resume"])
        raise KeyboardInterrupt(f"{stop}; {'resume' if stop.done else 'start again'} with: "
                                f"ddpp-bench run {shlex.join(again)}") from None
    print(f"run folder: {cfg.run_dir}\nevaluate it: ddpp-bench evaluate --run {shlex.quote(str(cfg.run_dir))} "
          "--episodes 5 --video")


if __name__ == "__main__":
    main()
