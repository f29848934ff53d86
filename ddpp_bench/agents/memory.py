"""Replay memories: a global one for the DQN family, a local one (last E iterations) for DDPP.

Both are FIFO ring buffers over preallocated tensors (image observations stored as uint8; the
``torch.empty`` pages are only committed when written, so a generous capacity costs nothing
until it is used). Each slot also caches its teaching signal: every agent's target is a fixed
function of the transition and the target network θ⁻ until θ⁻ changes, so a slot's target is
computed the first time it is sampled after a target sync and reused afterwards. This is an
exact optimisation (same values as computing the target per minibatch) that keeps the
target-network forward passes off the per-step cost (not valid, and not used, when minibatches
are randomly augmented: see ``base.fit_minibatch``).

n-step returns (Sutton & Barto §7.1; Rainbow, DrQ): the memory receives one-step transitions
in each env's order and stores, for the transition at t,

    R = Σ_{i<k} γ^i · r_{t+i},   next_obs = s_{t+k},   discount = γ^k · (1 − terminated_{t+k−1})

with k = n, or fewer steps when the episode ends first (truncated or terminated) — so that a
target y = R + discount · V(next_obs) bootstraps with γ^k after a truncation and not at all
after a termination. n = 1 gives the one-step transition with discount γ·(1 − terminated).

Ensembles (``heads`` = K > 0, the bootstrapped agents): every stored sample also draws a
bootstrap mask, one Bernoulli(``mask_prob``) weight per head (Osband et al. 2016), from the
memory's own generator, and caches one teaching signal per head.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch

from ddpp_bench.observations import observation_dtype


class Transitions(NamedTuple):
    """A batch of transitions, batch dimension first."""

    obs: torch.Tensor  # (B, *obs_shape): uint8 images, or float32 state vectors
    actions: torch.Tensor  # int64 (B,)
    rewards: torch.Tensor  # float32 (B,)
    next_obs: torch.Tensor  # like obs: s_{t+k}
    discount: torch.Tensor  # float32 (B,): γ^k·(1 − terminated), the weight of V(next_obs) in a target
    mask: torch.Tensor | None = None  # float32 (B, K): an ensemble's bootstrap mask (None: no ensemble)


class ReplayMemory:
    """FIFO ring buffer of n-step transitions (see the module docstring), discount γ.

    ``add`` takes a batch of one-step transitions, one per env, each env's in order; a
    transition is stored once its n steps or its episode's end have been seen (until then it
    waits in that env's window, which is part of the state_dict). ``overwrite=True`` (global
    memory): when full, the oldest samples are overwritten, as in DQN. ``overwrite=False``:
    adding past the capacity raises, so that a memory whose content is part of the algorithm
    (the local memory) never silently loses samples.
    """

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], gamma: float, n_step: int = 1,
                 device: torch.device | str = "cpu", overwrite: bool = True, heads: int = 0,
                 mask_prob: float = 1.0, mask_seed: int = 0):
        if n_step < 1:
            raise ValueError(f"n_step={n_step}: must be >= 1")
        if heads < 0 or not 0.0 < mask_prob <= 1.0:
            raise ValueError(f"heads={heads}, mask_prob={mask_prob}: must be >= 0 and in (0, 1]")
        self.capacity, self.obs_shape, self.device, self.overwrite = capacity, tuple(obs_shape), device, overwrite
        self.gamma, self.n_step = gamma, n_step
        obs_dtype = observation_dtype(obs_shape)
        self.obs = torch.empty((capacity, *obs_shape), dtype=obs_dtype, device=device)
        self.next_obs = torch.empty((capacity, *obs_shape), dtype=obs_dtype, device=device)
        self.actions = torch.zeros(capacity, dtype=torch.int64, device=device)
        self.rewards = torch.zeros(capacity, dtype=torch.float32, device=device)
        self.discount = torch.zeros(capacity, dtype=torch.float32, device=device)
        self.target = torch.zeros((capacity, heads) if heads else capacity, dtype=torch.float32, device=device)
        self.target_valid = torch.zeros(capacity, dtype=torch.bool, device=device)
        self.fields = ("obs", "next_obs", "actions", "rewards", "discount", "target", "target_valid")
        self.heads, self.mask_prob = heads, mask_prob
        if heads:
            self.mask = torch.zeros(capacity, heads, dtype=torch.float32, device=device)
            self.mask_generator = torch.Generator().manual_seed(mask_seed)
            self.fields += ("mask",)
        self.head = 0  # slot of the oldest sample
        self.size = 0
        # per env, the (obs, action, reward) of the steps whose n-step transition is not complete yet
        self.windows: list[list[tuple[torch.Tensor, int, float]]] = []

    def __len__(self) -> int:
        return self.size

    def _slots(self, logical: torch.Tensor) -> torch.Tensor:
        return (self.head + logical) % self.capacity

    def add(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        """One-step transitions of B envs (row b = env b); stores those whose n-step
        transition is complete."""
        num_envs = obs.shape[0]
        if len(self.windows) != num_envs:
            if any(self.windows):
                raise RuntimeError(f"a batch of {num_envs} envs while {len(self.windows)} envs have "
                                   "n-step windows in progress; keep the number of envs fixed within episodes")
            self.windows = [[] for _ in range(num_envs)]
        actions, rewards = actions.reshape(num_envs).tolist(), rewards.reshape(num_envs).tolist()
        ended = (terminated | truncated).reshape(num_envs).tolist()
        terminated = terminated.reshape(num_envs).tolist()
        done: list[tuple] = []  # (obs, action, R, next_obs, discount)
        for b, window in enumerate(self.windows):
            window.append((obs[b].clone(), actions[b], rewards[b]))
            # complete: the oldest step once it has n rewards; every step at an episode end
            while window and (ended[b] or len(window) == self.n_step):
                k = len(window)
                ret = sum(self.gamma ** i * r for i, (_, _, r) in enumerate(window))
                discount = 0.0 if terminated[b] else self.gamma ** k
                first_obs, action, _ = window.pop(0)
                done.append((first_obs, action, ret, next_obs[b], discount))
        if done:
            o, a, r, o2, d = zip(*done)
            self.write(torch.stack(o), torch.tensor(a), torch.tensor(r), torch.stack(o2), torch.tensor(d))

    def add_episode(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        """One whole episode of one env, its T steps in order (the last one ending it), outside
        the envs' n-step windows, e.g. a demonstration."""
        if not bool(terminated[-1] or truncated[-1]):
            raise ValueError("add_episode needs a whole episode: its last step must be terminated or truncated")
        envs_windows, self.windows = self.windows, [[]]
        try:
            for t in range(obs.shape[0]):
                self.add(obs[t:t + 1], actions[t:t + 1], rewards[t:t + 1], next_obs[t:t + 1],
                         terminated[t:t + 1], truncated[t:t + 1])
        finally:
            self.windows = envs_windows

    def write(self, obs, actions, rewards, next_obs, discount) -> None:
        """Store complete transitions (rewards = R, discount = γ^k·(1 − terminated))."""
        n = obs.shape[0]
        if n > self.capacity or (self.size + n > self.capacity and not self.overwrite):
            raise RuntimeError(f"memory full: {self.size} + {n} samples > capacity {self.capacity}; "
                               "raise memory_capacity in the agent config")
        excess = max(0, self.size + n - self.capacity)
        self.drop_oldest(excess)
        slots = self._slots(torch.arange(self.size, self.size + n, device=self.device))
        self.obs[slots] = obs.to(self.device, self.obs.dtype)
        self.next_obs[slots] = next_obs.to(self.device, self.obs.dtype)
        self.actions[slots] = actions.to(self.device, torch.int64).reshape(n)
        self.rewards[slots] = rewards.to(self.device, torch.float32).reshape(n)
        self.discount[slots] = discount.to(self.device, torch.float32).reshape(n)
        self.target_valid[slots] = False
        if self.heads:
            draw = torch.rand(n, self.heads, generator=self.mask_generator) < self.mask_prob
            self.mask[slots] = draw.to(self.device, torch.float32)
        self.size += n

    def drop_oldest(self, n: int) -> None:
        if not 0 <= n <= self.size:
            raise ValueError(f"cannot drop {n} of {self.size} samples")
        self.head = (self.head + n) % self.capacity
        self.size -= n

    def sample(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        """Slots of min(batch_size, len) distinct samples, drawn uniformly without replacement."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty memory (with n-step returns a transition is "
                               "stored once its n steps or its episode end are observed: raise learning_starts)")
        logical = torch.randperm(self.size, generator=generator)[:batch_size]
        return self._slots(logical.to(self.device))

    def gather(self, slots: torch.Tensor) -> Transitions:
        return Transitions(self.obs[slots], self.actions[slots], self.rewards[slots],
                           self.next_obs[slots], self.discount[slots], self.mask[slots] if self.heads else None)

    def targets(self, slots: torch.Tensor, compute: Callable[[Transitions], torch.Tensor]) -> torch.Tensor:
        """Teaching signals of ``slots``, computing (with ``compute``) only those not cached."""
        missing = slots[~self.target_valid[slots]].unique()
        if missing.numel():
            self.target[missing] = compute(self.gather(missing)).float()
            self.target_valid[missing] = True
        return self.target[slots]

    def invalidate_targets(self) -> None:
        """Call whenever θ⁻ changes."""
        self.target_valid.zero_()

    def state_dict(self) -> dict:
        slots = self._slots(torch.arange(self.size, device=self.device))
        data = {k: getattr(self, k)[slots].cpu() for k in self.fields}
        windows = [[(o.cpu(), a, r) for o, a, r in window] for window in self.windows]
        masks = {"mask_generator": self.mask_generator.get_state()} if self.heads else {}
        return {"capacity": self.capacity, "head": self.head, "size": self.size, "windows": windows, **data, **masks}

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"memory capacity {state['capacity']} in the checkpoint != {self.capacity}")
        self.head, self.size = state["head"], state["size"]
        slots = self._slots(torch.arange(self.size, device=self.device))
        for k in self.fields:
            getattr(self, k)[slots] = state[k].to(self.device)
        if self.heads:
            self.mask_generator.set_state(state["mask_generator"])
        self.windows = [[(o.clone(), a, r) for o, a, r in window] for window in state["windows"]]


class LocalMemory(ReplayMemory):
    """DDPP's local memory D: exactly the samples of the current and the previous E−1 iterations.

    ``end_iteration()`` opens a new (empty) current iteration and, once more than E
    iterations are held, drops the oldest one (Algorithm 1, "if i > E−1 ...").
    """

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], gamma: float, iterations: int,
                 device: torch.device | str = "cpu", heads: int = 0, mask_prob: float = 1.0, mask_seed: int = 0):
        super().__init__(capacity, obs_shape, gamma, n_step=1, device=device, overwrite=False, heads=heads,
                         mask_prob=mask_prob, mask_seed=mask_seed)
        self.iterations = iterations
        self.segments = [0]  # samples per held iteration, oldest first; the last is the current one

    def write(self, obs, actions, rewards, next_obs, discount) -> None:
        super().write(obs, actions, rewards, next_obs, discount)
        self.segments[-1] += obs.shape[0]

    def end_iteration(self) -> None:
        self.segments.append(0)
        if len(self.segments) > self.iterations:
            self.drop_oldest(self.segments.pop(0))

    def state_dict(self) -> dict:
        return {**super().state_dict(), "segments": list(self.segments)}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.segments = list(state["segments"])
