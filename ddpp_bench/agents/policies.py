"""Action selection: the softmax policy of Eq. 9, ε-greedy, and ε's linear schedule.

Inputs are (B, m) values on any device; actions come back as int64 (B,) on the CPU, drawn
from the agent's own CPU ``torch.Generator``.
"""

from __future__ import annotations

import torch


def softmax_log_policy(prefs: torch.Tensor, eta: float) -> torch.Tensor:
    """log π(a|s) = η·P(s,a) − log Σ_b exp(η·P(s,b)) (Eq. 9); log_softmax subtracts the max."""
    return torch.log_softmax(eta * prefs, dim=-1)


def sample_softmax(prefs: torch.Tensor, eta: float, generator: torch.Generator) -> torch.Tensor:
    """a ~ π(·|s) = softmax(η·P(s,·)) (Eq. 9)."""
    probs = softmax_log_policy(prefs.detach().float().cpu(), eta).exp()
    return torch.multinomial(probs, 1, generator=generator).squeeze(1)


def greedy(values: torch.Tensor) -> torch.Tensor:
    return values.detach().argmax(dim=-1).cpu()


def epsilon_greedy(values: torch.Tensor, epsilon: float, generator: torch.Generator) -> torch.Tensor:
    """With probability ε a uniformly random action, otherwise argmax (one draw per row)."""
    batch, num_actions = values.shape
    explore = torch.rand(batch, generator=generator) < epsilon
    random_actions = torch.randint(num_actions, (batch,), generator=generator)
    return torch.where(explore, random_actions, greedy(values))


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """``start`` at t = 0, linearly to ``end`` at t = duration, constant afterwards."""
    return end + (start - end) * max(0.0, 1.0 - t / duration)
