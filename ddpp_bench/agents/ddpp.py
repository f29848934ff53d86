"""Deep Dynamic Policy Programming (Tsurumine et al. 2017, Algorithm 1; docs/method.md §1–2).

One DPP step = one sub-problem: regress P(·;θ) on the teaching signal of Eq. 12, computed
with the target preferences θ⁻, until a bias-corrected moving average of the loss is below
``threshold`` (at least ``min_steps``, at most ``max_steps`` gradient steps), then θ⁻ = θ.
θ⁻ is synced after EACH sub-problem, so that N sub-problems are N distinct DPP steps (with a
single sync after all N they would all fit the same target; docs/method.md §2 leaves this open).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import torch
from torch import nn

from .base import Agent, each_head, fit_minibatch, sync_target
from .configs import DDPPConfig, Operator
from .memory import LocalMemory, ReplayMemory, Transitions
from .networks import build_network
from .policies import sample_softmax, softmax_log_policy

def soft_max_operator(prefs: torch.Tensor, eta: float, operator: Operator) -> torch.Tensor:
    """L_η P(s) = (1/η)·log Σ_a exp(η·P(s,a))  or  M_η P(s) = Σ_a π(a|s)·P(s,a)  (docs/method.md §1)."""
    if operator == "lse":
        return torch.logsumexp(eta * prefs, dim=-1) / eta
    return (torch.softmax(eta * prefs, dim=-1) * prefs).sum(dim=-1)


def dpp_teaching_signal(prefs: torch.Tensor, next_prefs: torch.Tensor, batch: Transitions,
                        eta: float, operator: Operator) -> torch.Tensor:
    """Eq. 12: y = P(s,a;θ⁻) − L_η P(s;θ⁻) + r + γ·L_η P(s';θ⁻), with γ the memory's discount:
    0 only at a true terminal state (a time-limit truncation bootstraps). ``prefs``/``next_prefs``
    are P(s;θ⁻) and P(s';θ⁻), shape (B, m)."""
    p_sa = prefs.gather(1, batch.actions[:, None]).squeeze(1)
    bootstrap = batch.discount * soft_max_operator(next_prefs, eta, operator)
    return p_sa - soft_max_operator(prefs, eta, operator) + batch.rewards + bootstrap


def dpp_targets(target_net: nn.Module, batch: Transitions, config: DDPPConfig) -> torch.Tensor:
    """Eq. 12 for a batch, with one forward pass of θ⁻ over [s; s'] (an ensemble's: per head)."""
    with torch.no_grad():
        prefs, next_prefs = target_net(torch.cat([batch.obs, batch.next_obs])).chunk(2)
    return each_head(dpp_teaching_signal, prefs, next_prefs, batch, config.eta, config.operator)


class SubproblemResult(NamedTuple):
    steps: int  # gradient steps taken
    converged: bool  # False: stopped by max_steps (a cap hit)
    average: float  # bias-corrected loss average at the end
    last_loss: float


class StoppingTest:
    """Algorithm 1's inner ``repeat … until average < threshold`` test, bounded by max_steps.

    average_k = ratio·average_{k−1} + (1−ratio)·loss_k from average_0 = 0; the test uses the
    bias-corrected average_k/(1 − ratio^k) (as Adam does), a weighted mean of the losses so
    far whose weights sum to 1 from the first step on, and only after ``min_steps`` steps.
    """

    def __init__(self, threshold: float, ratio: float, min_steps: int, max_steps: int):
        self.threshold, self.ratio, self.min_steps, self.max_steps = threshold, ratio, min_steps, max_steps
        self.steps, self.average, self.corrected, self.loss, self.converged = 0, 0.0, float("inf"), float("nan"), False

    def add(self, loss: float) -> bool:
        """Count step k's loss; True once the sub-problem ends (converged, or at max_steps)."""
        self.steps += 1
        self.loss = loss
        self.average = self.ratio * self.average + (1.0 - self.ratio) * loss
        self.corrected = self.average / (1.0 - self.ratio ** self.steps)
        self.converged = self.steps >= self.min_steps and self.corrected < self.threshold
        return self.converged or self.steps >= self.max_steps

    def result(self) -> SubproblemResult:
        return SubproblemResult(self.steps, self.converged, self.corrected, self.loss)


def run_until_converged(step: Callable[[], float], threshold: float, ratio: float,
                        min_steps: int, max_steps: int) -> SubproblemResult:
    """Take gradient steps (``step`` returns each one's loss) until the StoppingTest ends them."""
    test = StoppingTest(threshold, ratio, min_steps, max_steps)
    while not test.add(step()):
        pass
    return test.result()


def dpp_step(net: nn.Module, target_net: nn.Module, optimizer: torch.optim.Optimizer, memory: ReplayMemory,
             config: DDPPConfig, generator: torch.Generator) -> SubproblemResult:
    """One DPP step by function approximation: one sub-problem of Algorithm 1, then θ⁻ = θ.

    Works with any preference module mapping observations to (B, m) (the tests pass a tabular
    one). The teaching signals come from θ⁻, fixed during the sub-problem, so each sample's y
    (Eq. 12) is computed once and cached in the memory (per minibatch instead when it is
    augmented, ``config.augments``); the loss is Eq. 13.
    """
    result = run_until_converged(
        lambda: fit_minibatch(net, optimizer, memory, lambda batch: dpp_targets(target_net, batch, config),
                              config, generator),
        config.threshold, config.ratio, config.min_steps, config.max_steps)
    sync_target(net, target_net, memory)  # θ⁻ = θ after each sub-problem
    return result


class DDPPAgent(Agent):
    """DDPP: softmax policy over η·P (Eq. 9), local memory of E iterations, N DPP steps per episode."""

    config_cls = DDPPConfig
    config: DDPPConfig
    # iteration_results: this iteration's sub-problems so far; finished_iteration: the last
    # finished iteration's (sub-problems, converged, mean end-of-sub-problem loss average);
    # masked_steps: a population's batched steps this member sat out, its sub-problem solved.
    counters = Agent.counters + ("subproblems", "subproblem_cap_hits", "subproblem_steps", "last_subproblem_steps",
                                 "iteration_results", "finished_iteration", "masked_steps")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.iteration_results: list[tuple[bool, float]] = []  # (converged, end average) per sub-problem
        self.finished_iteration = (0, 0, math.nan)

    def build_network(self) -> nn.Module:
        return build_network(self.obs_shape, self.num_actions, "dueling_dpp" if self.dueling else "plain",
                             self.config.eta)

    def build_memory(self) -> LocalMemory:
        c = self.config
        return LocalMemory(c.memory_capacity, self.obs_shape, c.gamma, c.memory_iterations, self.device)

    def teaching_signal(self, batch: Transitions) -> torch.Tensor:
        return dpp_targets(self.target_net, batch, self.config)

    def explore(self, prefs: torch.Tensor) -> torch.Tensor:
        """a ~ softmax(η·P(s,·)) (Eq. 9)."""
        return sample_softmax(prefs, self.config.eta, self.generator)

    def state_value(self, prefs: torch.Tensor) -> torch.Tensor:
        return soft_max_operator(prefs, self.config.eta, self.config.operator)  # L_η P(s) (Eq. 8)

    def behaviour_probs(self, prefs: torch.Tensor) -> torch.Tensor:
        return softmax_log_policy(prefs, self.config.eta).exp()  # Eq. 9

    def on_episode_end(self, num_episodes: int = 1) -> None:
        self.end_episodes()
        for _ in range(self.subproblems_due(num_episodes)):
            self.count_subproblem(dpp_step(self.net, self.target_net, self.optimizer, self.memory, self.config,
                                           self.generator))

    def subproblems_due(self, num_episodes: int) -> int:
        """N DPP steps per finished episode (Algorithm 1)."""
        return num_episodes * self.config.num_subproblems

    def count_subproblem(self, result: SubproblemResult) -> None:
        """A sub-problem solved and θ⁻ synced (alone, or in a population's batched steps)."""
        self.gradient_steps += result.steps
        self.last_loss = result.last_loss
        self.target_syncs += 1
        self.subproblems += 1
        self.subproblem_cap_hits += not result.converged
        self.subproblem_steps += result.steps
        self.last_subproblem_steps = result.steps
        self.iteration_results.append((result.converged, result.average))

    def on_iteration_end(self) -> None:
        self.memory.end_iteration()
        done = self.iteration_results
        self.finished_iteration = (len(done), sum(converged for converged, _ in done),
                                   sum(average for _, average in done) / len(done) if done else math.nan)
        self.iteration_results = []

    def stats(self) -> dict[str, float]:
        return {**super().stats(), "subproblems": float(self.subproblems),
                "subproblem_cap_hits": float(self.subproblem_cap_hits),
                "last_subproblem_steps": float(self.last_subproblem_steps),
                "mean_subproblem_steps": self.subproblem_steps / max(1, self.subproblems),
                "masked_steps": float(self.masked_steps),
                "iteration_subproblems": float(self.finished_iteration[0]),
                "iteration_subproblems_converged": float(self.finished_iteration[1]),
                "iteration_subproblem_end_loss": float(self.finished_iteration[2]),
                "memory_iterations_held": float(len(self.memory.segments))}


class DuelDDPPAgent(DDPPAgent):
    """DDPP with the dueling head P = V + (1/η)·log_softmax(η·Â), so that L_η P(s) = V(s) (Eq. 15)."""

    dueling = True
