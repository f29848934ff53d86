"""Every agent's hyperparameters, as typed dataclasses (the CLIs' ``--ddpp.*``, ``--dqn.*``, ...
groups), and the registry of algorithms (``REGISTRY``: each one's config, agent class, CLI
group and name in the tables), from which every other list of agents is derived. Kept free of
torch, so that a CLI parses its flags and prints ``--help`` without loading it; each algorithm's
module (ddpp.py, dqn.py, ...) holds the update rule its config drives."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

LossKind = Literal["mse", "huber"]
OptimizerKind = Literal["rmsprop", "adam"]


def require(config, name: str, ok: bool, requirement: str) -> None:
    """Raise ValueError naming the field when a config value is invalid."""
    if not ok:
        raise ValueError(f"{type(config).__name__}.{name}={getattr(config, name)!r}: must be {requirement}")



@dataclass
class AgentConfig:
    """Fields every agent has: discount, minibatch, loss, memory size, the optimiser and the
    (optional) augmentation of replayed minibatches.

    The paper names RMSprop and Keras (docs/method.md §2, §5) but gives no setting; the optimiser
    defaults are Keras's RMSprop (rho = 0.9, eps added outside the square root, not centred)
    with Nature DQN's learning rate, and are the same for every algorithm so that the
    comparison is fair, unless the method itself prescribes another (DrQ: Adam).
    """

    gamma: float = 0.95
    """Discount γ ∈ [0, 1). Not in the paper: 30-step truncated episodes, so a horizon of
    1/(1−γ) = 20 steps covers a whole reach while keeping |values| ≈ 20·|r| small."""
    batch_size: int = 32
    """Minibatch size per gradient step (Nature DQN's 32; not given by the paper)."""
    loss: LossKind = "mse"
    """Regression loss on (y − prediction): "mse" squared error, "huber" Huber with δ = 1."""
    optimizer: OptimizerKind = "rmsprop"
    """"rmsprop" (the paper's; settings rms_*) or "adam" (PyTorch's, betas 0.9/0.999; setting adam_eps)."""
    lr: float = 2.5e-4
    """Learning rate (Nature DQN's, for RMSprop)."""
    rms_alpha: float = 0.9
    """RMSprop smoothing constant of the squared-gradient average (Keras's rho)."""
    rms_eps: float = 1e-7
    """RMSprop ε, added to the root of the squared-gradient average (Keras ≥ 2.1's epsilon)."""
    rms_centered: bool = False
    """Centred RMSprop (normalise by the gradient's variance instead of its second moment)."""
    adam_eps: float = 1.5e-4
    """Adam ε (0.01/32, data-efficient Rainbow's, van Hasselt et al. 2019, which DrQ keeps)."""
    augment_pad: int = 0
    """Random shift of the replayed s and s' by up to this many pixels, edges repeated (DrQ's
    4 for 84×84); 0: off. Acting never sees augmented images."""
    augment_intensity: float = 0.0
    """Intensity jitter of the replayed s and s': each image × (1 + this·clip(N(0,1), ±2)),
    in [0, 0.5) (Dopamine's DrQ: 0.05); 0: off."""
    memory_capacity: int = 10_000
    """Preallocated memory slots. Above any run's total samples (paper: ≈2100 reaching, 2400
    cloth), so the DQN family's global memory holds every sample and DDPP's local memory
    (E iterations) never fills; the pages cost nothing until written."""
    exploration_hold: Literal["none", "zeta"] = "none"
    """"zeta": temporally-extended exploration (Dabney et al., ICLR 2021; policies.ActionHolds)
    on top of the agent's own exploring policy; "none": one decision per step, as in the paper."""
    hold_mu: float = 2.0
    """Exponent μ > 1 of the zeta distribution of hold lengths (Dabney et al.'s μ = 2)."""
    hold_max: int = 30
    """Longest hold, in steps (one episode)."""
    rnd_weight: float = 0.0
    """Weight of random network distillation's intrinsic reward in the stored reward (Burda et
    al. 2019; agents/rnd.py); 0: off, as in the paper. The bonus is normalised to RMS 1, and a
    step's reward is ≈ −0.3 to −0.6 on the reaching tasks, so 0.1–1 is the useful range."""
    rnd_lr: float = 1e-4
    """Adam learning rate of RND's predictor (Burda et al.'s)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):  # inf and nan pass every comparison below or fail late
            value = getattr(self, field.name)
            if isinstance(value, float):
                require(self, field.name, math.isfinite(value), "a finite number")
        require(self, "gamma", 0.0 <= self.gamma < 1.0, "in [0, 1)")
        require(self, "batch_size", self.batch_size >= 1, ">= 1")
        require(self, "loss", self.loss in ("mse", "huber"), "'mse' or 'huber'")
        require(self, "optimizer", self.optimizer in ("rmsprop", "adam"), "'rmsprop' or 'adam'")
        require(self, "lr", self.lr > 0.0, "> 0")
        require(self, "rms_alpha", 0.0 <= self.rms_alpha < 1.0, "in [0, 1)")
        require(self, "rms_eps", self.rms_eps > 0.0, "> 0")
        require(self, "adam_eps", self.adam_eps > 0.0, "> 0")
        require(self, "augment_pad", self.augment_pad >= 0, ">= 0")
        require(self, "augment_intensity", 0.0 <= self.augment_intensity < 0.5, "in [0, 0.5)")
        require(self, "memory_capacity", self.memory_capacity >= 1, ">= 1")
        require(self, "exploration_hold", self.exploration_hold in ("none", "zeta"), "'none' or 'zeta'")
        require(self, "hold_mu", self.hold_mu > 1.0, "> 1")
        require(self, "hold_max", self.hold_max >= 1, ">= 1")
        require(self, "rnd_weight", self.rnd_weight >= 0.0, ">= 0")
        require(self, "rnd_lr", self.rnd_lr > 0.0, "> 0")

    @property
    def augments(self) -> bool:
        return self.augment_pad > 0 or self.augment_intensity > 0


def changed_fields(config: AgentConfig) -> dict:
    """The fields of ``config`` whose values differ from its type's defaults, in field order."""
    defaults = type(config)()
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
            if getattr(config, f.name) != getattr(defaults, f.name)}


def completed_config(config_cls: type[AgentConfig], recorded: dict) -> dict:
    """A config as recorded (a checkpoint's, a run's identity), with the fields added since it was
    written at their defaults: every new field's default is the behaviour from before it."""
    return dataclasses.asdict(config_cls()) | recorded


Operator = Literal["lse", "boltzmann"]
# η's valid range. Above it η·P leaves float32 once |P| > 3e35 (nan policies); below it the
# log-sum-exp operator's (1/η)·log m term, the price of a near-uniform policy, swamps every
# reward (≈ 3.6e3 per step at m = 36) and the preferences diverge. Inside it every teaching
# signal and policy is finite (tests/test_agents_targets.py, at both ends).
ETA_RANGE = (1e-3, 1e3)


@dataclass
class DDPPConfig(AgentConfig):
    """DDPP and Duel DDPP (the registry picks the head). The paper gives E = 3 only; every
    other number here is a choice (docs/method.md §2), sized so that a 2100-sample run needs at most
    70 episodes · N · max_steps = 3 500 gradient steps, a few minutes on one CPU core
    (docs/tuning.md: N and the cap are set by that compute budget)."""

    eta: float = 1.0
    """Inverse temperature η ∈ [1e-3, 1e3] (ETA_RANGE) of the KL penalty and of the policy softmax (Eq. 9). Each DPP
    step moves P(s,a) by about the advantage (≈ 0.01–0.05 between reaching actions), so after
    ~140 steps η = 1 gives policy ratios of e^(η·140·0.03) ≈ 70 between good and bad actions,
    while the first iterations still explore almost uniformly."""
    operator: Operator = "lse"
    """Soft-max operator in Eq. 12: "lse" L_η (log-sum-exp, as DDPP's equations write it) or
    "boltzmann" M_η = Σ_a π(a|s)·P(s,a) (as sampling-based DPP uses)."""
    num_subproblems: int = 1
    """N: sub-problems (= DPP steps) per finished episode (1: the budget allows 70 DPP steps
    per 2100-sample run; docs/tuning.md)."""
    threshold: float = 1e-3
    """A sub-problem ends when the bias-corrected loss average is below this (loss units:
    squared preference error; values are ≈ 20·|r| ≈ 1–6 here, so an rms error of ≈ 0.03)."""
    ratio: float = 0.9
    """Decay of the loss average (avg = ratio·avg + (1−ratio)·loss), in [0, 1); ≈ the last 10
    steps. The stopping test uses avg/(1 − ratio^k) after k steps, so the zero start cannot end
    a sub-problem early."""
    min_steps: int = 10
    """Gradient steps every sub-problem takes before the threshold is tested."""
    max_steps: int = 50
    """Cap on a sub-problem's gradient steps; hitting it is counted (``subproblem_cap_hits``)."""
    memory_iterations: int = 3
    """E: the local memory holds the current and the previous E−1 iterations (paper: E = 3)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self, "eta", ETA_RANGE[0] <= self.eta <= ETA_RANGE[1], f"in [{ETA_RANGE[0]:g}, {ETA_RANGE[1]:g}]")
        require(self, "operator", self.operator in ("lse", "boltzmann"), "'lse' or 'boltzmann'")
        require(self, "num_subproblems", self.num_subproblems >= 1, ">= 1")
        require(self, "threshold", self.threshold > 0.0, "> 0")
        require(self, "ratio", 0.0 <= self.ratio < 1.0, "in [0, 1)")
        require(self, "min_steps", self.min_steps >= 1, ">= 1")
        require(self, "max_steps", self.max_steps >= self.min_steps, f">= min_steps ({self.min_steps})")
        require(self, "memory_iterations", self.memory_iterations >= 1, ">= 1")


@dataclass
class ReplayConfig(AgentConfig):
    """The DQN family's schedule. Nature DQN's numbers are for 50 M frames; these are scaled to
    a budget of ≈ 2100 samples (14 iterations · 150) and so ≈ 2000 gradient steps."""

    loss: LossKind = "huber"
    """Nature DQN clips the TD error, i.e. the Huber loss ("mse" or "huber")."""
    learning_starts: int = 150
    """Transitions observed before the first gradient step (one iteration, 5 episodes)."""
    target_update_interval: int = 100
    """C: gradient steps between θ⁻ = θ syncs (≈ 20 syncs in a 2100-sample run)."""
    epsilon_start: float = 1.0
    """ε at the first transition (Nature DQN)."""
    epsilon_end: float = 0.1
    """ε after ``exploration_steps`` transitions and from then on (Nature DQN)."""
    exploration_steps: int = 1000
    """Transitions over which ε decays linearly (about half the budget; Nature: 1 M of 50 M)."""
    n_step: int = 1
    """n of the n-step return R = Σ_{i<n} γ^i·r_{t+i} bootstrapped with γ^n (Nature DQN, M-DQN: 1;
    with M-DQN the Munchausen bonus stays the first step's)."""
    replay_ratio: float = 1.0
    """Gradient steps per observed transition (1: docs/method.md §4's DQN, one step per env step, so
    that the DQN family uses the small budget fully; Nature DQN: 1/4)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self, "learning_starts", self.learning_starts >= 1, ">= 1")
        require(self, "n_step", self.n_step >= 1, ">= 1")
        require(self, "replay_ratio", self.replay_ratio > 0.0, "> 0")
        require(self, "target_update_interval", self.target_update_interval >= 1, ">= 1")
        require(self, "epsilon_start", 0.0 <= self.epsilon_start <= 1.0, "in [0, 1]")
        require(self, "epsilon_end", 0.0 <= self.epsilon_end <= 1.0, "in [0, 1]")
        require(self, "exploration_steps", self.exploration_steps >= 1, ">= 1")
        require(self, "replay_ratio", self.replay_ratio > 0.0, "> 0")


@dataclass
class DQNConfig(ReplayConfig):
    """DQN and Duel DQN (the registry picks the head)."""

    double_dqn: bool = False
    """Double DQN target (van Hasselt et al. 2016): a' chosen by θ, valued by θ⁻. Off: Nature DQN."""


@dataclass
class MDQNConfig(ReplayConfig):
    """M-DQN: DQN's schedule and loss (Huber, as in the paper) plus the Munchausen terms."""

    tau: float = 0.03
    """Entropy temperature τ > 0 of π̄ = softmax(q̄/τ) (paper: 0.03)."""
    alpha: float = 0.9
    """Munchausen scaling α ∈ [0, 1] (paper: 0.9; 0 gives soft DQN)."""
    l0: float = -1.0
    """Lower clip of τ·log π̄(a|s), < 0 (paper: −1)."""
    exploration: Literal["epsilon_greedy", "softmax"] = "epsilon_greedy"
    """How to act when exploring: ε-greedy on Q with the DQN schedule (the paper's choice,
    inherited from DQN), or sampling softmax(Q/τ)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self, "tau", self.tau > 0.0, "> 0")
        require(self, "alpha", 0.0 <= self.alpha <= 1.0, "in [0, 1]")
        require(self, "l0", self.l0 < 0.0, "< 0")
        require(self, "exploration", self.exploration in ("epsilon_greedy", "softmax"), "'epsilon_greedy' or 'softmax'")


@dataclass
class DrQConfig(DQNConfig):
    """DrQ(ε) as Dopamine configures it for Atari 100k (``labs/atari_100k/configs/DrQ_eps.gin``:
    100,000 agent steps, Adam, double + dueling, Huber loss, batch 32, uniform replay of every
    sample, one update per agent step), scaled to this benchmark's budget of ≈ 2,100 samples
    (14 iterations × 5 episodes × 30 steps) and 30-step truncated episodes. Budget fractions
    are kept: a number of Atari steps x becomes x · 2,100 / 100,000.

    Kept from the benchmark rather than Atari: γ = 0.95 (``AgentConfig.gamma``: 30-step
    episodes; Atari's 0.99 would make 1/(1−γ) = 100 steps of values from 30-step episodes), the
    memory of every sample (Dopamine's 1 M is its proxy for "unbounded"), and a greedy
    evaluation (ε = 0) for every agent, where DrQ(ε) evaluates with ε_eval = 0.001.
    """

    double_dqn: bool = True
    """Double DQN (DrQ keeps Efficient DQN's, van Hasselt et al. 2019)."""
    optimizer: OptimizerKind = "adam"
    """Adam (DrQ, after data-efficient Rainbow), with ``adam_eps`` = 1.5e-4."""
    lr: float = 1e-4
    """Adam learning rate (DrQ, after data-efficient Rainbow: 0.0001)."""
    n_step: int = 2
    """DrQ: n = 10 at γ = 0.99, a bootstrap weight γ^n = 0.904. Scaled to keep that weight at
    this benchmark's γ = 0.95: 0.95² = 0.9025 (n = 10 would reach over a third of a 30-step
    episode with weight 0.60)."""
    learning_starts: int = 34
    """Transitions before the first update. DrQ: min_replay_history 1,600 of 100k steps = 1.6 %
    of the budget -> 34 of 2,100 (about one episode)."""
    epsilon_end: float = 0.01
    """ε_train of DrQ(ε) (the original DrQ: 0.1)."""
    exploration_steps: int = 139
    """Transitions over which ε decays linearly from 1 to ``epsilon_end``. DrQ(ε) holds ε = 1 for
    its 1,600 warm-up steps, then decays it over 5,000, so ε_train is reached at step 6,600 =
    6.6 % of 100k; here ε decays from the first transition (the DQN family's schedule) and
    reaches ε_train at the same fraction of the budget: 139 of 2,100."""
    target_update_interval: int = 1
    """DrQ: θ⁻ = θ after every gradient step (Dopamine's DQN default: 8,000). Not scaled: a
    period of one update does not depend on the budget. θ⁻ is then θ whenever a target is computed, so
    double DQN's a' and its value come from the same weights (one forward pass, see
    ``DQNAgent.online_argmax``)."""
    augment_pad: int = 4
    """DrQ's random shift: pad 4 pixels (edge repeated), random 84×84 crop."""
    augment_intensity: float = 0.05
    """Dopamine's DrQ augmentation (the code DrQ(ε) was evaluated with) also scales each image
    by 1 + 0.05·clip(N(0,1), ±2) after the shift (after SPR); 0 gives the shift alone."""


@dataclass
class AugDDPPConfig(DDPPConfig):
    """Duel DDPP's settings (DDPPConfig) with DrQ's augmentation of the replayed minibatches.
    Optimiser, n = 1 and the rest stay DDPP's, so that only the augmentation differs."""

    augment_pad: int = DrQConfig.augment_pad
    """As DrQ's (``DrQConfig.augment_pad``)."""
    augment_intensity: float = DrQConfig.augment_intensity
    """As DrQ's (``DrQConfig.augment_intensity``)."""


@dataclass
class EnsembleConfig(AgentConfig):
    """The ensemble's settings (none are the paper's: it has no ensemble)."""

    heads: int = 10
    """K, heads on the shared body (Osband et al. 2016: 10)."""
    prior_scale: float = 10.0
    """β, the weight of each head's frozen random prior (Osband et al. 2018); 0: no priors. A
    freshly initialised head's outputs spread by a few hundredths, so β ≈ 10 makes the priors
    differ by tenths: comparable with a step's reward, and with 1/η for DDPP's softmax."""
    mask_prob: float = 0.5
    """p of each head's Bernoulli bootstrap mask on a transition (Osband et al. 2016 use 0.5
    and report 1.0, every head on all data, about as good on Atari)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self, "heads", self.heads >= 1, ">= 1")
        require(self, "prior_scale", self.prior_scale >= 0.0, ">= 0")
        require(self, "mask_prob", 0.0 < self.mask_prob <= 1.0, "in (0, 1]")


@dataclass
class BootstrappedDDPPConfig(DDPPConfig, EnsembleConfig):
    """DDPP's settings and the ensemble's."""

    mask_prob: float = 1.0
    """p of the bootstrap masks: 1, every head on all data. DDPP's local memory holds only E
    iterations, and halving it per head starved the heads on the deep-exploration chain of
    tests/test_deep_exploration.py."""


@dataclass
class BootstrappedDQNConfig(DQNConfig, EnsembleConfig):
    """DQN's settings and the ensemble's; the sampled head acts greedily (Osband et al.)."""

    epsilon_start: float = 0.0
    """ε at the first transition: 0, the sampled head alone explores (> 0 adds ε-greedy)."""
    epsilon_end: float = 0.0
    """ε after ``exploration_steps`` transitions."""


@dataclass
class BootstrappedDDPPRNDConfig(BootstrappedDDPPConfig):
    """Bootstrapped DDPP with RND's bonus on."""

    rnd_weight: float = 0.1
    """Weight of RND's bonus (RMS 1) beside rewards of ≈ −0.3 to −0.6 per reaching step."""


@dataclass
class BootstrappedDQNRNDConfig(BootstrappedDQNConfig):
    """Bootstrapped DQN with RND's bonus on."""

    rnd_weight: float = 0.1
    """Weight of RND's bonus (RMS 1) beside rewards of ≈ −0.3 to −0.6 per reaching step."""


@dataclass(frozen=True)
class AgentEntry:
    """An algorithm as the project knows it: adding one is its module, its config dataclass (or
    an existing one) and its entry in REGISTRY (docs/agents.md, "Adding an agent")."""

    config: type[AgentConfig]
    """Its settings (the dueling variants share their base's; the agent class picks the head)."""
    agent: str
    """Its agent class: "module.Class" in this package, or "package.module:Class" anywhere."""
    group: str
    """The RunConfig field and CLI group of its settings (--<group>.*), one per config type."""
    label: str
    """Its name in the published tables."""


REGISTRY: dict[str, AgentEntry] = {
    "dqn": AgentEntry(DQNConfig, "dqn.DQNAgent", "dqn", "DQN"),
    "duel_dqn": AgentEntry(DQNConfig, "dqn.DuelDQNAgent", "dqn", "Duel DQN"),
    "ddpp": AgentEntry(DDPPConfig, "ddpp.DDPPAgent", "ddpp", "DDPP"),
    "duel_ddpp": AgentEntry(DDPPConfig, "ddpp.DuelDDPPAgent", "ddpp", "Duel DDPP"),
    "mdqn": AgentEntry(MDQNConfig, "mdqn.MDQNAgent", "mdqn", "M-DQN"),
    "drq": AgentEntry(DrQConfig, "drq.DrQAgent", "drq", "DrQ(ε)"),
    "duel_ddpp_aug": AgentEntry(AugDDPPConfig, "drq.DuelDDPPAugAgent", "ddpp_aug", "Duel DDPP + aug."),
    "bootstrapped_ddpp": AgentEntry(BootstrappedDDPPConfig, "bootstrapped.BootstrappedDDPPAgent", "boot_ddpp",
                                    "Bootstrapped DDPP"),
    "bootstrapped_dqn": AgentEntry(BootstrappedDQNConfig, "bootstrapped.BootstrappedDQNAgent", "boot_dqn",
                                   "Bootstrapped DQN"),
    "bootstrapped_ddpp_rnd": AgentEntry(BootstrappedDDPPRNDConfig, "bootstrapped.BootstrappedDDPPRNDAgent",
                                        "boot_ddpp_rnd", "Bootstrapped DDPP + RND"),
    "bootstrapped_dqn_rnd": AgentEntry(BootstrappedDQNRNDConfig, "bootstrapped.BootstrappedDQNRNDAgent",
                                       "boot_dqn_rnd", "Bootstrapped DQN + RND"),
}
# The algorithms the CLIs offer (tyro's choices): the registry's at import.
AlgoName = Literal[tuple(REGISTRY)]


def check_algo(name: str) -> str:
    """``name`` if the registry holds it (an entry added after import, by a plugin or a test,
    included), else a ValueError naming the valid ones."""
    if name not in REGISTRY:
        raise ValueError(f"unknown algo {name!r}; valid: {', '.join(REGISTRY)}")
    return name
