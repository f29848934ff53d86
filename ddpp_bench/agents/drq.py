"""DrQ(ε) (Agarwal et al., NeurIPS 2021; DrQ: Kostrikov, Yarats & Fergus, ICLR 2021), and its
control Duel DDPP on the same augmented minibatches.

DrQ is a Duel double DQN whose replayed minibatches are randomly shifted images, with n-step
returns and one update per agent step. Every gradient step, for a minibatch of n-step
transitions (s, a, R, s', d) from the memory (d = γ^k·(1 − terminated), ``memory.py``):

    ŝ, ŝ' = aug(s), aug(s')                        independent random shifts (``augment.py``)
    y     = R + d·Q(ŝ', argmax_a' Q(ŝ', a'; θ); θ⁻)  (``dqn_target``, double DQN)
    loss  = Huber(y − Q(ŝ, a; θ))                    (``base.fit_minibatch``)

then θ⁻ = θ (target period 1). All of it is the DQN family's code driven by ``DrQConfig``:
the agent itself is Duel DQN. ``duel_ddpp_aug`` is Duel DDPP (Eq. 12 and its sub-problems)
fed the same augmentation, to separate the augmentation's effect from the update rule's.
"""

from __future__ import annotations

from .configs import AugDDPPConfig, DrQConfig
from .ddpp import DuelDDPPAgent
from .dqn import DuelDQNAgent


class DrQAgent(DuelDQNAgent):
    """Duel double DQN driven by DrQConfig: n-step memory, augmented minibatches, Adam, C = 1."""

    config_cls = DrQConfig


class DuelDDPPAugAgent(DuelDDPPAgent):
    """Duel DDPP trained on DrQ-augmented minibatches (teaching signals computed per minibatch)."""

    config_cls = AugDDPPConfig
