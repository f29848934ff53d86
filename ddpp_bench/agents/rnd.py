"""Random network distillation (Burda, Edwards, Storkey, Klimov, ICLR 2019): an exploration
bonus any agent can switch on (``AgentConfig.rnd_weight`` > 0).

A fixed random target network g and a trained predictor ĝ read the observation s' a
transition leads to, whitened by running per-pixel statistics and clipped to ±5 (Burda et al.
§2.4). The intrinsic reward is the prediction error ‖ĝ(s') − g(s')‖² (mean over the 512
features), divided by the running root mean square of the errors so far (Burda et al. divide
by a running deviation of intrinsic returns; the RMS is defined from the first sample on,
where a deviation of one sample is 0); the memory stores
r + rnd_weight·r_int, and the predictor takes one Adam step on every observed batch. States the
agent has seen often are predicted well and pay little, new ones pay more. Rollouts and
evaluation report the task's (extrinsic) reward only: the bonus lives in the agent's memory.
"""

from __future__ import annotations

import torch
from torch import nn

from .networks import NatureCNN


class RunningMeanStd:
    """Mean and variance of everything seen so far, merged batch by batch (Chan et al.'s
    parallel update, as in OpenAI baselines' RunningMeanStd)."""

    def __init__(self, shape: tuple[int, ...], device: torch.device):
        self.mean = torch.zeros(shape, device=device)
        self.var = torch.ones(shape, device=device)
        self.count = 0

    def update(self, x: torch.Tensor) -> None:
        n = x.shape[0]
        mean, var = x.mean(0), x.var(0, unbiased=False)
        if self.count == 0:
            self.mean, self.var, self.count = mean, var, n
            return
        total = self.count + n
        delta = mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.var = (self.var * self.count + var * n + delta ** 2 * (self.count * n / total)) / total
        self.count = total

    def state_dict(self) -> dict:
        return {"mean": self.mean.cpu(), "var": self.var.cpu(), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        device = self.mean.device
        self.mean, self.var, self.count = state["mean"].to(device), state["var"].to(device), state["count"]


def _features(obs_shape: tuple[int, ...]) -> tuple[nn.Module, int]:
    """The Nature CNN's convolutions (images, already whitened) or a two-layer MLP (vectors)."""
    if len(obs_shape) == 3:
        convs = NatureCNN(obs_shape)
        return convs.convs, convs.out_features
    return nn.Sequential(nn.Linear(obs_shape[0], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU()), 256


class RND:
    """The bonus of one agent: target g (frozen), predictor ĝ, its optimiser, the statistics."""

    OUT = 512  # Burda et al.'s embedding size

    def __init__(self, obs_shape: tuple[int, ...], lr: float, device: torch.device):
        body, width = _features(obs_shape)
        self.target = nn.Sequential(body, nn.Linear(width, self.OUT)).to(device).requires_grad_(False)
        body, width = _features(obs_shape)
        self.predictor = nn.Sequential(body, nn.Linear(width, self.OUT), nn.ReLU(),
                                       nn.Linear(self.OUT, self.OUT)).to(device)
        self.optimizer = torch.optim.Adam(self.predictor.parameters(), lr=lr)
        self.obs_stats = RunningMeanStd(tuple(obs_shape), device)
        self.error_stats = RunningMeanStd((), device)
        self.device = device

    def bonus(self, next_obs: torch.Tensor) -> torch.Tensor:
        """Normalised intrinsic rewards (B,) of the observed next observations; updates the
        statistics and takes one predictor step on them."""
        x = next_obs.to(self.device).float()
        self.obs_stats.update(x)
        x = ((x - self.obs_stats.mean) / (self.obs_stats.var.sqrt() + 1e-8)).clamp(-5.0, 5.0)
        with torch.no_grad():
            goal = self.target(x)
        error = (self.predictor(x) - goal).pow(2).mean(dim=1)
        self.optimizer.zero_grad(set_to_none=True)
        error.mean().backward()
        self.optimizer.step()
        error = error.detach()
        self.error_stats.update(error)
        rms = (self.error_stats.var + self.error_stats.mean ** 2).sqrt()
        return (error / (rms + 1e-8)).cpu()

    def state_dict(self) -> dict:
        return {"target": self.target.state_dict(), "predictor": self.predictor.state_dict(),
                "optimizer": self.optimizer.state_dict(), "obs_stats": self.obs_stats.state_dict(),
                "error_stats": self.error_stats.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.target.load_state_dict(state["target"])
        self.predictor.load_state_dict(state["predictor"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_stats.load_state_dict(state["obs_stats"])
        self.error_stats.load_state_dict(state["error_stats"])
