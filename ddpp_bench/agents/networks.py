"""Networks shared by every agent (docs/method.md §3): the Nature CNN body and its three heads.

All networks map uint8 images (B, C, H, W) to one value per action (B, m): Q-values for the
DQN family, action preferences P(s, ·) for the DDPP family. Scaling to [0, 1] happens inside.
State vectors (B, d) (the reaching arm's joint angles, to separate perception from RL) get an
MLP body in place of the CNN, under the same heads.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from ddpp_bench.choices import check_choice


class NatureCNN(nn.Module):
    """Mnih et al. (2015) body: 32×8×8/4, 64×4×4/2, 64×3×3/1, all ReLU, then flatten."""

    def __init__(self, obs_shape: tuple[int, int, int]):
        super().__init__()
        channels = obs_shape[0]
        self.convs = nn.Sequential(
            nn.Conv2d(channels, 32, kernel_size=8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():  # 3136 for 84×84; computed so that other sizes fail loudly here
            self.out_features = self.convs(torch.zeros(1, *obs_shape)).shape[1]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.convs(obs.float() / 255.0)


class MLPTorso(nn.Module):
    """Two fully connected layers of 256 ReLU units on a state vector (our choice: the
    paper has no state-based agent)."""

    def __init__(self, obs_shape: tuple[int]):
        super().__init__()
        self.out_features = 256
        self.layers = nn.Sequential(nn.Linear(obs_shape[0], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs.float())


class PlainHead(nn.Module):
    """Fully connected 512 ReLU units, then m linear outputs."""

    def __init__(self, in_features: int, num_actions: int):
        super().__init__()
        self.fc = nn.Sequential(nn.Linear(in_features, 512), nn.ReLU(), nn.Linear(512, num_actions))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.fc(features)


class DuelingHead(nn.Module):
    """Two streams of 256 ReLU units: a value V(s) and an advantage Â(s, ·).

    ``aggregate="mean"`` (Duel DQN, Wang et al. 2016): Q = V + Â − mean_a Â.

    ``aggregate="log_softmax"`` (Duel DDPP): P = V + (1/η)·log_softmax(η·Â). The advantage
    stream thus stands for (1/η)·log π(a|s) of Eq. 15, P(s,a) = V(s) + (1/η)·log π(a|s), and
    L_η P(s) = (1/η)·log Σ_a exp(η·P(s,a)) = V(s) exactly, because Σ_a π(a|s) = 1.
    """

    def __init__(self, in_features: int, num_actions: int,
                 aggregate: Literal["mean", "log_softmax"], eta: float = 1.0):
        super().__init__()
        self.value = nn.Sequential(nn.Linear(in_features, 256), nn.ReLU(), nn.Linear(256, 1))
        self.advantage = nn.Sequential(nn.Linear(in_features, 256), nn.ReLU(), nn.Linear(256, num_actions))
        self.aggregate = aggregate
        self.eta = eta

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        value, adv = self.value(features), self.advantage(features)
        if self.aggregate == "mean":
            return value + adv - adv.mean(dim=1, keepdim=True)
        return value + torch.log_softmax(self.eta * adv, dim=1) / self.eta  # Eq. 15


class EnsembleHeads(nn.Module):
    """K linear heads, (B, F) -> (B, K, m), as one batched matmul; each initialised as its own
    nn.Linear would be."""

    def __init__(self, in_features: int, num_actions: int, heads: int):
        super().__init__()
        layers = [nn.Linear(in_features, num_actions) for _ in range(heads)]
        self.weight = nn.Parameter(torch.stack([layer.weight.t() for layer in layers]))  # (K, F, m)
        self.bias = nn.Parameter(torch.stack([layer.bias for layer in layers]).unsqueeze(1))  # (K, 1, m)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        K = self.weight.shape[0]
        return torch.baddbmm(self.bias, features.unsqueeze(0).expand(K, -1, -1), self.weight).transpose(0, 1)


class EnsembleNetwork(nn.Module):
    """Bootstrapped ensemble with randomized prior functions (Osband et al. 2016, 2018): one
    trained torso (the Nature CNN or MLP body, then 512 ReLU units, as PlainHead's first layer)
    under K linear heads, Q_k(s) = f_k(s) + β·p_k(s), where the priors p_k are K heads on a
    second torso, all random and frozen. One prior torso for all K (K prior networks would cost
    K CNNs): the priors differ in their heads. Output (B, K, m)."""

    def __init__(self, obs_shape: tuple[int, ...], num_actions: int, heads: int, prior_scale: float):
        super().__init__()
        self.torso = _torso(obs_shape)
        self.heads = EnsembleHeads(512, num_actions, heads)
        self.prior_torso = _torso(obs_shape).requires_grad_(False)
        self.prior_heads = EnsembleHeads(512, num_actions, heads).requires_grad_(False)
        self.prior_scale = prior_scale

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.heads(self.torso(obs))
        if self.prior_scale == 0:
            return out
        with torch.no_grad():
            prior = self.prior_heads(self.prior_torso(obs))
        return out + self.prior_scale * prior


def _torso(obs_shape: tuple[int, ...]) -> nn.Module:
    body = _body(obs_shape)
    return nn.Sequential(body, nn.Linear(body.out_features, 512), nn.ReLU())


def _body(obs_shape: tuple[int, ...]) -> nn.Module:
    if len(obs_shape) not in (1, 3):
        raise ValueError(f"observations must be images (C, H, W) or vectors (d,), got shape {tuple(obs_shape)}")
    return NatureCNN(obs_shape) if len(obs_shape) == 3 else MLPTorso(obs_shape)


Head = Literal["plain", "dueling_q", "dueling_dpp"]


def build_network(obs_shape: tuple[int, ...], num_actions: int, head: Head, eta: float = 1.0) -> nn.Module:
    """Nature CNN body (images) or MLP body (state vectors) with the requested head; ``eta`` is
    used by the Duel DDPP head only."""
    body = _body(obs_shape)
    heads = {"plain": lambda: PlainHead(body.out_features, num_actions),
             "dueling_q": lambda: DuelingHead(body.out_features, num_actions, "mean"),
             "dueling_dpp": lambda: DuelingHead(body.out_features, num_actions, "log_softmax", eta)}
    top = heads[check_choice(head, Head, "head")]()
    return nn.Sequential(body, top)
