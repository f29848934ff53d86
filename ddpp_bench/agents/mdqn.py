"""Munchausen DQN (Vieillard, Pietquin, Geist, NeurIPS 2020) on the shared body and schedule.

Target: y = r + α·[τ·log π̄(a|s)]_{l0}^{0} + γ·Σ_a' π̄(a'|s')·(q̄(s',a') − τ·log π̄(a'|s')),
with q̄ = Q(·;θ⁻) and π̄ = softmax(q̄/τ) (r and γ: the memory's return R and discount d, see
``dqn_target``). As in the paper (Eq. 2 and its clipping paragraph)
and in Dopamine's implementation, the clip [l0, 0] applies to the scaled term τ·log π̄(a|s).
"""

from __future__ import annotations

import torch

from .configs import MDQNConfig
from .dqn import DQNAgent
from .memory import Transitions
from .policies import sample_softmax, softmax_log_policy


def munchausen_target(q_target: torch.Tensor, next_q_target: torch.Tensor, batch: Transitions,
                      tau: float, alpha: float, l0: float) -> torch.Tensor:
    """The M-DQN target for a batch; q_target = Q(s;θ⁻), next_q_target = Q(s';θ⁻), both (B, m).
    The bootstrap is weighted by the memory's discount (0 at a true terminal state)."""
    log_pi_a = torch.log_softmax(q_target / tau, dim=1).gather(1, batch.actions[:, None]).squeeze(1)
    munchausen = alpha * (tau * log_pi_a).clamp(min=l0, max=0.0)
    next_log_pi = torch.log_softmax(next_q_target / tau, dim=1)
    soft_value = (next_log_pi.exp() * (next_q_target - tau * next_log_pi)).sum(dim=1)
    return batch.rewards + munchausen + batch.discount * soft_value


class MDQNAgent(DQNAgent):
    config_cls = MDQNConfig
    config: MDQNConfig
    cache_targets = True  # the target depends on θ⁻ and the transition only

    def teaching_signal(self, batch: Transitions) -> torch.Tensor:
        with torch.no_grad():
            q, next_q = self.target_net(torch.cat([batch.obs, batch.next_obs])).chunk(2)
        c = self.config
        return munchausen_target(q, next_q, batch, c.tau, c.alpha, c.l0)

    def explore(self, q: torch.Tensor) -> torch.Tensor:
        if self.config.exploration == "softmax":
            return sample_softmax(q, 1.0 / self.config.tau, self.generator)
        return super().explore(q)

    def behaviour_probs(self, q: torch.Tensor) -> torch.Tensor:
        if self.config.exploration == "softmax":
            return softmax_log_policy(q, 1.0 / self.config.tau).exp()
        return super().behaviour_probs(q)
