"""The agent interface the training loop uses, and the pieces every agent shares.

Call order the training loop follows (every agent gets every call; each family ignores the
ones it does not use)::

    a = agent.act(obs, explore=True)               # per env step, a batch of B envs
    agent.observe(obs, a, r, next_obs, terminated, truncated)
    agent.on_step_end()                            # DQN family: one gradient step
    agent.on_episode_end(num_episodes)             # DDPP family: num_episodes·N sub-problems
    agent.on_iteration_end()                       # DDPP family: advance the local-memory window
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import math
from typing import Callable, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from .augment import augment
from .configs import AgentConfig, completed_config
from .memory import ReplayMemory, Transitions
from .policies import ActionHolds, entropy, greedy
from .rnd import RND


class DivergenceError(RuntimeError):
    """The loss, the network outputs or the parameters are no longer finite."""


def make_optimizer(params, config: AgentConfig) -> torch.optim.Optimizer:
    if config.optimizer == "adam":
        return torch.optim.Adam(params, lr=config.lr, eps=config.adam_eps)
    return torch.optim.RMSprop(params, lr=config.lr, alpha=config.rms_alpha, eps=config.rms_eps,
                               centered=config.rms_centered)


def regression_loss(pred: torch.Tensor, target: torch.Tensor, kind: str,
                    mask: torch.Tensor | None = None) -> torch.Tensor:
    """The mean loss; with an ensemble's bootstrap ``mask`` (B, K), the mean over the
    (sample, head) pairs the mask keeps."""
    if mask is None:
        return F.mse_loss(pred, target) if kind == "mse" else F.huber_loss(pred, target, delta=1.0)
    each = (F.mse_loss(pred, target, reduction="none") if kind == "mse"
            else F.huber_loss(pred, target, delta=1.0, reduction="none"))
    return (each * mask).sum() / mask.sum().clamp_min(1.0)


def action_values(out: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The output for the taken actions: (B, m) -> (B,), or an ensemble's (B, K, m) -> (B, K)."""
    index = actions.view(-1, *([1] * (out.dim() - 1))).expand(*out.shape[:-1], 1)
    return out.gather(-1, index).squeeze(-1)


def each_head(signal: Callable[..., torch.Tensor], out: torch.Tensor, next_out: torch.Tensor | None,
              batch: Transitions, *args) -> torch.Tensor:
    """A teaching signal written for one network's (B, m) outputs, applied to every head of an
    ensemble's (B, K, m) ones with the same transitions: (B, K), each head its own target."""
    if out.dim() == 2:
        return signal(out, next_out, batch, *args)
    B, K, m = out.shape
    repeated = Transitions(None, batch.actions.repeat_interleave(K), batch.rewards.repeat_interleave(K), None,
                           batch.discount.repeat_interleave(K))
    flat = None if next_out is None else next_out.reshape(B * K, m)
    return signal(out.reshape(B * K, m), flat, repeated, *args).view(B, K)


def draw_minibatch(memory: ReplayMemory, targets: Callable[[Transitions], torch.Tensor], config: AgentConfig,
                   generator: torch.Generator, cache_targets: bool = True) -> tuple[Transitions, torch.Tensor]:
    """A minibatch from ``memory`` and its teaching signals y.

    ``targets`` computes y from a batch of transitions (with θ⁻); with ``cache_targets`` the
    memory reuses each sample's y until the next target sync (valid whenever y depends on θ⁻
    and the transition only). With augmentation (``config.augments``, DrQ) s_j and s'_j are
    replaced by independent random augmentations aug(s_j), aug(s'_j) for both y and the
    prediction, so y changes with every draw and is never cached.
    """
    slots = memory.sample(config.batch_size, generator)
    batch = memory.gather(slots)
    if config.augments:
        batch = batch._replace(
            obs=augment(batch.obs, config.augment_pad, config.augment_intensity, generator),
            next_obs=augment(batch.next_obs, config.augment_pad, config.augment_intensity, generator))
    y = memory.targets(slots, targets) if cache_targets and not config.augments else targets(batch)
    return batch, y


def fit_minibatch(net: nn.Module, optimizer: torch.optim.Optimizer, memory: ReplayMemory,
                  targets: Callable[[Transitions], torch.Tensor], config: AgentConfig,
                  generator: torch.Generator, cache_targets: bool = True) -> float:
    """One gradient step on loss(y_j, f(s_j, a_j; θ)) over a minibatch (draw_minibatch). Returns
    the loss before the step."""
    batch, y = draw_minibatch(memory, targets, config, generator, cache_targets)
    pred = action_values(net(batch.obs), batch.actions)
    value = regression_loss(pred, y, config.loss, batch.mask)  # DDPP: Eq. 13, (y_j − P(s_j,a_j;θ))²; DQN: Huber TD error
    optimizer.zero_grad(set_to_none=True)
    value.backward()
    optimizer.step()
    return value.item()


def sync_target(net: nn.Module, target_net: nn.Module, memory: ReplayMemory) -> None:
    """θ⁻ = θ; the memory's cached teaching signals are stale from here on."""
    target_net.load_state_dict(net.state_dict())
    memory.invalidate_targets()


class Agent(abc.ABC):
    """Base of every agent: networks θ and θ⁻, the optimiser, a memory, counters and an own RNG.

    Subclasses set ``config_cls`` (and ``dueling``) and implement the network, the memory, the
    teaching signal and ``act``; the per-step / per-episode / per-iteration hooks are no-ops
    unless overridden.
    """

    config_cls: ClassVar[type[AgentConfig]] = AgentConfig
    dueling: ClassVar[bool] = False
    counters: ClassVar[tuple[str, ...]] = ("env_steps", "gradient_steps", "target_syncs", "last_loss", "demo_transitions")

    def __init__(self, obs_shape: tuple[int, int, int], num_actions: int, config: AgentConfig | None = None,
                 device: torch.device | str = "cpu", seed: int = 0):
        config = self.config_cls() if config is None else config
        if type(config) is not self.config_cls:
            raise TypeError(f"{type(self).__name__} needs a {self.config_cls.__name__}, got {type(config).__name__}")
        self.config = config
        self.obs_shape, self.num_actions = tuple(obs_shape), num_actions
        self.device = torch.device(device)
        self.generator = torch.Generator().manual_seed(seed)  # all action / minibatch randomness
        with torch.random.fork_rng(devices=[]):  # init from `seed` without touching the global RNG
            torch.manual_seed(seed)
            net = self.build_network()
        self.net = net.to(self.device)
        self.target_net = copy.deepcopy(self.net).requires_grad_(False)
        # frozen parameters (an ensemble's prior functions) are not the optimiser's
        self.optimizer = make_optimizer([p for p in self.net.parameters() if p.requires_grad], config)
        self.memory = self.build_memory()
        for name in self.counters:  # env_steps counts transitions observed
            setattr(self, name, 0)
        self.last_loss = math.nan
        self._last_output: torch.Tensor | None = None  # network output of the last act()
        self.holds = ActionHolds(config.hold_mu, config.hold_max) if config.exploration_hold == "zeta" else None
        self.rnd = None
        if config.rnd_weight > 0:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed + 1)  # its own random nets, the agent's unchanged
                self.rnd = RND(self.obs_shape, config.rnd_lr, self.device)

    # --- what each algorithm defines ----------------------------------------------------
    @abc.abstractmethod
    def build_network(self) -> nn.Module: ...

    @abc.abstractmethod
    def build_memory(self) -> ReplayMemory: ...

    @abc.abstractmethod
    def teaching_signal(self, batch: Transitions) -> torch.Tensor:
        """y for each transition of ``batch`` (B,), computed with θ⁻."""

    @abc.abstractmethod
    def explore(self, values: torch.Tensor) -> torch.Tensor:
        """Exploring actions int64 (B,) on the CPU from the network output (B, m)."""

    @abc.abstractmethod
    def state_value(self, values: torch.Tensor) -> torch.Tensor:
        """The agent's estimate of V(s) (B,) from its network output (B, m)."""

    @abc.abstractmethod
    def behaviour_probs(self, values: torch.Tensor) -> torch.Tensor:
        """π(·|s) (B, m) that ``act(obs, explore=True)`` samples from, given the network output."""

    def greedy_values(self, values: torch.Tensor) -> torch.Tensor:
        """(B, m) values the greedy action maximises (an ensemble: its mean over heads)."""
        return values

    def exploring_values(self, values: torch.Tensor, env_ids) -> torch.Tensor:
        """(B, m) values ``explore`` acts on (an ensemble: each env's head of the episode)."""
        return values

    def act(self, obs: torch.Tensor, explore: bool, env_ids=None) -> torch.Tensor:
        """uint8 (B, C, H, W) -> int64 (B,) actions on the CPU: greedy, or ``explore(values)``
        with the exploration holds of the envs ``env_ids`` (default: rows 0..B−1) applied."""
        values = self.values(obs)
        if not explore:
            return greedy(self.greedy_values(values))
        env_ids = range(values.shape[0]) if env_ids is None else env_ids
        actions = self.explore(self.exploring_values(values, env_ids))
        if self.holds is not None:
            actions = self.holds.apply(actions, greedy(self.greedy_values(values)), env_ids, self.generator)
        return actions

    # --- hooks --------------------------------------------------------------------------
    def add_demonstrations(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        """Store one episode of transitions that are not the agent's own samples (e.g. a
        planner's), in order: they go to the memory like observed ones, but count as no env
        steps, so they move no schedule (ε decay, gradient steps per sample)."""
        self.memory.add_episode(obs, torch.as_tensor(actions), self._stored_rewards(rewards, next_obs), next_obs,
                                torch.as_tensor(terminated), torch.as_tensor(truncated))
        self.demo_transitions += obs.shape[0]

    def observe(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        """Give the memory a batch of B one-step transitions (one per env). It stores each as an
        n-step transition with the bootstrap discount γ^k·(1 − terminated): a time-limit end
        (``truncated``) only closes the n-step window and bootstraps; ``terminated`` drops the
        γ^k·(next value) term."""
        self.memory.add(obs, torch.as_tensor(actions), self._stored_rewards(rewards, next_obs), next_obs,
                        torch.as_tensor(terminated), torch.as_tensor(truncated))
        self.env_steps += obs.shape[0]

    def _stored_rewards(self, rewards, next_obs) -> torch.Tensor:
        """The task's rewards, plus RND's weighted bonus where it is on."""
        rewards = torch.as_tensor(rewards)
        if self.rnd is None:
            return rewards
        return rewards.float() + self.config.rnd_weight * self.rnd.bonus(next_obs).view(rewards.shape)

    def on_step_end(self) -> None:
        """After each observed transition batch (DQN family: one gradient step per transition)."""

    # What on_step_end and on_episode_end update, for a population that takes the steps itself
    # (population.Population): none here.
    cache_targets: ClassVar[bool] = True

    def gradient_steps_due(self) -> int:
        """Gradient steps due after the transitions observed so far (DQN family)."""
        return 0

    def after_gradient_step(self) -> None:
        """What follows each of them (DQN family: the target sync when due)."""

    def subproblems_due(self, num_episodes: int) -> int:
        """Sub-problems due after ``num_episodes`` finished episodes (DDPP family)."""
        return 0

    def on_episode_end(self, num_episodes: int = 1) -> None:
        """After ``num_episodes`` episodes finished together: end_episodes (DDPP family: then its updates)."""
        self.end_episodes()

    def end_episodes(self) -> None:
        """What finished episodes end, apart from updates: the exploration holds."""
        if self.holds is not None:
            self.holds.reset()

    def on_iteration_end(self) -> None:
        """After each iteration of M episodes (DDPP family)."""

    # --- shared machinery ---------------------------------------------------------------
    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """Network output (Q or P) for a batch of observations, without gradient."""
        with torch.no_grad():
            out = self.net(obs.to(self.device))
        self._last_output = out
        return out

    def fit_minibatch(self, cache_targets: bool = True) -> float:
        loss = fit_minibatch(self.net, self.optimizer, self.memory, self.teaching_signal, self.config,
                             self.generator, cache_targets)
        self.count_gradient_step(loss)
        return loss

    def count_gradient_step(self, loss: float) -> None:
        """A gradient step taken (alone, or in a population's batched step)."""
        self.gradient_steps += 1
        self.last_loss = loss

    def sync_target(self) -> None:
        sync_target(self.net, self.target_net, self.memory)
        self.target_syncs += 1

    def diagnose(self, obs: torch.Tensor) -> dict[str, float]:
        """What the agent believes of the states ``obs`` (e.g. the episodes' start states), as
        means over the batch: its value estimate and its behaviour policy's entropy (nats)."""
        values = self.values(obs)
        return {"value": self.state_value(values).mean().item(),
                "policy_entropy": entropy(self.behaviour_probs(values).cpu()).mean().item()}

    def stats(self) -> dict[str, float]:
        return {"env_steps": float(self.env_steps), "gradient_steps": float(self.gradient_steps),
                "target_syncs": float(self.target_syncs), "last_loss": float(self.last_loss),
                "subproblem_cap_hits": 0.0, "memory_size": float(len(self.memory))}

    def check_finite(self) -> None:
        if self.gradient_steps and not math.isfinite(self.last_loss):
            raise DivergenceError(f"loss is {self.last_loss} after {self.gradient_steps} gradient steps")
        if self._last_output is not None and not torch.isfinite(self._last_output).all():
            raise DivergenceError("network outputs are not finite")
        for name, module in (("net", self.net), ("target_net", self.target_net)):
            for pname, p in module.named_parameters():
                if not torch.isfinite(p).all():
                    raise DivergenceError(f"{name}.{pname} has non-finite values")

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue bit-identically (tensors may alias the
        agent's own: ``torch.save`` it or deep-copy it before training on). θ⁻ is stored only
        where it differs from θ (DDPP syncs it after every sub-problem): None means θ⁻ = θ."""
        net, target = self.net.state_dict(), self.target_net.state_dict()
        same = all(torch.equal(target[name], value) for name, value in net.items())
        return {
            "config": dataclasses.asdict(self.config),
            "net": net,
            "target_net": None if same else target,
            "optimizer": self.optimizer.state_dict(),
            "memory": self.memory.state_dict(),
            "counters": {name: getattr(self, name) for name in self.counters},
            "generator": self.generator.get_state(),
            "holds": dict(self.holds.held) if self.holds is not None else None,
            "rnd": self.rnd.state_dict() if self.rnd is not None else None,
        }

    def load_state_dict(self, state: dict) -> None:
        if completed_config(self.config_cls, state["config"]) != dataclasses.asdict(self.config):
            raise ValueError(f"checkpoint config {state['config']} != agent config {dataclasses.asdict(self.config)}")
        self.net.load_state_dict(state["net"])
        self.target_net.load_state_dict(state["net"] if state["target_net"] is None else state["target_net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.memory.load_state_dict(state["memory"])
        for name, value in state["counters"].items():
            setattr(self, name, value)
        self.generator.set_state(state["generator"])
        if self.holds is not None:
            self.holds.held = dict(state["holds"])
        if self.rnd is not None:
            self.rnd.load_state_dict(state["rnd"])
