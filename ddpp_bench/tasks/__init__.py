"""Importing this package registers the ddpp-bench tasks with ManiSkill (and gymnasium)."""

from ddpp_bench.tasks.flip_cloth import FlipClothEnv
from ddpp_bench.tasks.planar_reach import PlanarReach6Env, PlanarReach15Env, PlanarReachEnv

__all__ = ["FlipClothEnv", "PlanarReachEnv", "PlanarReach6Env", "PlanarReach15Env"]
