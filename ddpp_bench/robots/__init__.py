"""Robots for ddpp-bench. Importing this package registers the ``nextage`` ManiSkill agent."""

from ddpp_bench.robots.kinematics import NextageKinematics
from ddpp_bench.robots.nextage import Nextage

__all__ = ["Nextage", "NextageKinematics"]
