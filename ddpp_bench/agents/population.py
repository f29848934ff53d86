"""A population learner: K agents of one algorithm whose gradient steps run as one batch.

Each member stays a whole agent: its own memory, generator, optimiser, counters, checkpoint
and hooks, so that a member draws its minibatches, teaching signals and actions exactly as it
would alone. What the population shares is the gradient step: the members' parameters are
stacked (``torch.func.stack_module_state``) and one ``vmap`` of ``grad`` over them computes every
member's loss gradient on its own minibatch in one batched forward and backward; each member's
optimiser then steps on its gradient (RMSprop and Adam are elementwise, so this is the step it
would take alone). The batched kernels sum in another order than one network's, so a member's
numbers equal its solo run's to float rounding at the first step and drift from there, as runs
on another instruction set do (docs/benchmarks.md measures it).

DQN family: every member's due gradient steps (``gradient_steps_due``) are taken together.
DDPP family: each of the N sub-problems runs until every member's StoppingTest has ended it; a
member whose test has ended is masked (no step, no optimiser change, no draw) while the others
go on, and the steps it sat out are counted (its ``masked_steps``, a metrics column).
"""

from __future__ import annotations

import copy
import dataclasses

import torch
from torch.func import functional_call, grad_and_value, stack_module_state, vmap

from .base import Agent, action_values, draw_minibatch, regression_loss, sync_target
from .ddpp import StoppingTest

# Settings a member may hold on its own: numbers that enter its own optimiser, memory, teaching
# signal, stopping test, update schedule or exploration, never the shapes or the code of the
# batched step. (DDPP's eta also scales the Duel DDPP head's log-softmax, so there it must agree.)
PER_MEMBER = frozenset({
    "lr", "rms_alpha", "rms_eps", "adam_eps",  # its optimiser
    "gamma", "memory_capacity", "memory_iterations", "n_step", "mask_prob",  # its memory
    "eta", "tau", "alpha", "l0",  # its teaching signal
    "num_subproblems", "threshold", "ratio", "min_steps", "max_steps",  # DDPP's sub-problems
    "learning_starts", "replay_ratio", "target_update_interval",  # the DQN family's update schedule
    "epsilon_start", "epsilon_end", "exploration_steps", "hold_mu", "hold_max",  # its exploration
    "rnd_weight", "rnd_lr",  # its RND predictor
})


def members_agree_in(agent_class: type[Agent], field: str) -> bool:
    """Whether population members of ``agent_class`` must agree in setting ``field``."""
    return field not in PER_MEMBER or (field == "eta" and agent_class.dueling)


def check_population(agents: list[Agent]) -> None:
    """One line naming what members differ in that cannot be batched: the algorithm, the
    observation or action shapes, or a setting outside PER_MEMBER."""
    if not agents:
        raise ValueError("a population needs at least one agent")
    first = agents[0]
    for i, agent in enumerate(agents[1:], start=1):
        for what, mine, theirs in (("algorithm", type(first).__name__, type(agent).__name__),
                                   ("observation shape", first.obs_shape, agent.obs_shape),
                                   ("num_actions", first.num_actions, agent.num_actions),
                                   ("device", first.device, agent.device)):
            if mine != theirs:
                raise ValueError(f"population member {i} differs in its {what} ({theirs} against member 0's "
                                 f"{mine}): members are batched, so they must agree")
        ours, theirs = dataclasses.asdict(first.config), dataclasses.asdict(agent.config)
        for field, value in ours.items():
            if members_agree_in(type(first), field) and theirs[field] != value:
                raise ValueError(f"population member {i} differs in {field} ({theirs[field]!r} against member 0's "
                                 f"{value!r}), which shapes the batched step; members may differ only in "
                                 f"{', '.join(sorted(PER_MEMBER))}")


class Population:
    """K agents trained as one (see the module docstring); the training loop calls its
    on_step_end / on_episode_end in place of the members' own."""

    def __init__(self, agents: list[Agent]):
        check_population(agents)
        self.agents = list(agents)
        # the members' one architecture, without storage: functional_call runs it on each one's stacked θ
        self.shape = copy.deepcopy(agents[0].net).to("meta")
        self.trainable = [name for name, p in agents[0].net.named_parameters() if p.requires_grad]
        self.frozen = [name for name, p in agents[0].net.named_parameters() if not p.requires_grad]
        config = agents[0].config

        def loss(params, frozen, obs, actions, y):
            out = functional_call(self.shape, {**params, **frozen}, (obs,))
            return regression_loss(action_values(out, actions), y, config.loss)

        def masked_loss(params, frozen, obs, actions, y, mask):  # a bootstrapped ensemble's
            out = functional_call(self.shape, {**params, **frozen}, (obs,))
            return regression_loss(action_values(out, actions), y, config.loss, mask)

        self._step = vmap(grad_and_value(loss))
        self._masked_step = vmap(grad_and_value(masked_loss))

    def fit_minibatches(self, members: list[int], cache_targets: bool = True) -> list[float]:
        """One gradient step of each of ``members`` (indices), batched: each draws its minibatch
        and y as fit_minibatch would; their losses before the step, in order."""
        agents = [self.agents[i] for i in members]
        drawn = [draw_minibatch(a.memory, a.teaching_signal, a.config, a.generator, cache_targets) for a in agents]
        params, _ = stack_module_state([a.net for a in agents])
        trainable = {name: params[name] for name in self.trainable}
        frozen = {name: params[name].detach() for name in self.frozen}
        obs = torch.stack([batch.obs for batch, _ in drawn])
        actions = torch.stack([batch.actions for batch, _ in drawn])
        y = torch.stack([target for _, target in drawn])
        if drawn[0][0].mask is None:
            grads, losses = self._step(trainable, frozen, obs, actions, y)
        else:
            grads, losses = self._masked_step(trainable, frozen, obs, actions, y,
                                              torch.stack([batch.mask for batch, _ in drawn]))
        for k, agent in enumerate(agents):
            for name, p in agent.net.named_parameters():
                if p.requires_grad:
                    p.grad = grads[name][k]
            agent.optimizer.step()
            agent.optimizer.zero_grad(set_to_none=True)
        return losses.tolist()

    def on_step_end(self) -> None:
        """The DQN family's due gradient steps, each member's as many as it would take alone."""
        due = [agent.gradient_steps_due() for agent in self.agents]
        cache = self.agents[0].cache_targets
        for step in range(max(due, default=0)):
            members = [i for i, d in enumerate(due) if d > step]
            for i, loss in zip(members, self.fit_minibatches(members, cache)):
                self.agents[i].count_gradient_step(loss)
                self.agents[i].after_gradient_step()

    def on_episode_end(self, num_episodes: int = 1) -> None:
        """Every member's episode bookkeeping, then (DDPP family) its N sub-problems per episode,
        solved side by side: sub-problem n of every member runs until the last one's StoppingTest
        ends it, the finished ones masked."""
        for agent in self.agents:
            agent.end_episodes()
        subproblems = [agent.subproblems_due(num_episodes) for agent in self.agents]
        for n in range(max(subproblems, default=0)):
            members = [i for i, due in enumerate(subproblems) if due > n]
            tests = {i: StoppingTest(*(getattr(self.agents[i].config, f) for f in
                                       ("threshold", "ratio", "min_steps", "max_steps"))) for i in members}
            active = list(members)
            while active:
                losses = self.fit_minibatches(active)
                for i in members:
                    self.agents[i].masked_steps += i not in active
                active = [i for i, loss in zip(active, losses) if not tests[i].add(loss)]
            for i in members:
                agent = self.agents[i]
                sync_target(agent.net, agent.target_net, agent.memory)  # θ⁻ = θ after each sub-problem
                agent.count_subproblem(tests[i].result())
