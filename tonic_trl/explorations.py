"""Exploration modules (Tonic §1.8): what the collector runs around an agent's policy.

Each one is a TensorDict module built with its hyperparameters and bound later by the
agent with `initialize(policy, action_size, seed)`. While its step counter is at most
`start_steps` it writes uniform actions in [-1, 1] without running the policy; after
that it runs the policy (which writes "action") and changes its action, clipped to
[-1, 1]. The bounds are [-1, 1] (Tonic's stack rescales the env's actions to them) unless
an `action_spec` (TorchRL's Bounded spec) is given, or the policy has a Bounded `spec`
(TorchRL's `Actor(spec=...)`): then the warm-up is uniform in, and the clipping to, its bounds. Noise and
warm-up come from the module's own generator, saved in its state_dict with the counter.

The counter is Tonic's: env steps summed over workers before the current step. The
module advances it by the batch size at each call (one call per env step), and the agent
resets it to the trainer's count at every update, so the switch from uniform to policy
actions falls on the exact env step (only the collector's single probe call at start-up
counts as one extra step until the first update).

Under a deterministic exploration type (tests) every module returns the policy's action.
`start_steps=None` means no warm-up at all (MPO).
"""

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from tonic_trl import devices, seeding
from tonic_trl.losses.actions import action_bounds
from tonic_trl.models.policies import without_grad


class NoActionNoise(TensorDictModuleBase):
    """Uniform actions until `start_steps`, then the policy's actions clipped to [-1, 1] or the
    bounds of `action_spec` (for SAC: a sample of its stochastic policy)."""

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, start_steps=20000, action_spec=None):
        super().__init__()
        self.start_steps = start_steps
        self.action_spec = action_spec
        self.steps = 0
        self.generator = self.bounds = None

    def initialize(self, policy, action_size, seed=None):
        object.__setattr__(self, "policy", policy)  # by reference: its weights are the agent's
        self.action_size = action_size
        self.in_keys = list(dict.fromkeys([*self.in_keys, *policy.in_keys]))
        self.generator = seeding.generator(seed, devices.device_of(policy))  # on the policy's device
        bounds = action_bounds(self.action_spec, None, policy)
        self.bounds = None if bounds is None else tuple(
            torch.as_tensor(bound, dtype=torch.float32, device=self.generator.device) for bound in bounds)
        self.steps = 0
        return self

    def forward(self, tensordict):
        return self._act(tensordict, self.policy)

    @without_grad
    def _act(self, tensordict, policy):
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return policy(tensordict)
        steps, self.steps = self.steps, self.steps + tensordict.numel()
        if self.start_steps is not None and steps <= self.start_steps:
            tensordict.set("action", self.warmup_actions(tensordict))
            return tensordict
        tensordict = policy(tensordict)
        tensordict.set("action", self.explore(tensordict.get("action"), tensordict, steps))
        return tensordict

    def warmup_actions(self, tensordict):
        """Uniform actions in [-1, 1] (or the bounds) for every worker of `tensordict`."""
        shape = (*tensordict.batch_size, self.action_size)
        uniform = torch.rand(shape, generator=self.generator, device=self.generator.device)
        if self.bounds is None:
            return uniform * 2 - 1
        low, high = self.bounds
        return low + uniform * (high - low)

    def explore(self, actions, tensordict, steps):
        """The policy's `actions` with the module's noise, clipped to [-1, 1] (or the bounds)."""
        noisy = self.noisy(actions, tensordict)
        return noisy.clamp(-1, 1) if self.bounds is None else noisy.clamp(*self.bounds)

    def noisy(self, actions, tensordict):
        return actions

    def get_extra_state(self):
        return {"steps": self.steps, "generator": self.generator.get_state()}

    def set_extra_state(self, state):
        self.steps = state["steps"]
        seeding.set_generator_state(self.generator, state["generator"])


class NormalActionNoise(NoActionNoise):
    """clip(policy + scale * N(0, 1), low, high)."""

    def __init__(self, scale=0.1, start_steps=20000, action_spec=None):
        super().__init__(start_steps, action_spec)
        self.scale = scale

    def noisy(self, actions, tensordict):
        return actions + self.scale * torch.randn(actions.shape, generator=self.generator, device=actions.device)


class OrnsteinUhlenbeckActionNoise(NoActionNoise):
    """clip(policy + noise, low, high) with noise <- noise - theta * noise * dt +
    scale * sqrt(dt) * clip(N(0, 1), -clip, clip), restarted at 0 for each worker whose
    episode starts (step_count == 0)."""

    in_keys = ["observation", "step_count"]

    def __init__(self, scale=0.1, clip=2, theta=0.15, dt=0.01, start_steps=20000, action_spec=None):
        super().__init__(start_steps, action_spec)
        self.scale, self.clip, self.theta, self.dt = scale, clip, theta, dt
        self.noise = None

    def initialize(self, policy, action_size, seed=None):
        self.noise = None
        return super().initialize(policy, action_size, seed)

    def noisy(self, actions, tensordict):
        if self.noise is None or self.noise.shape != actions.shape:
            self.noise = torch.zeros_like(actions)
        step_count = tensordict.get("step_count", None)
        if step_count is not None:
            self.noise = torch.where(step_count == 0, 0.0, self.noise)
        draws = torch.randn(actions.shape, generator=self.generator, device=actions.device).clamp(-self.clip, self.clip)
        self.noise = self.noise - self.theta * self.noise * self.dt + self.scale * self.dt ** 0.5 * draws
        return actions + self.noise

    def get_extra_state(self):
        return {**super().get_extra_state(), "noise": self.noise}

    def set_extra_state(self, state):
        super().set_extra_state(state)
        self.noise = None if state["noise"] is None else state["noise"].to(self.generator.device)


class EpsilonGreedy(NoActionNoise):
    """For a greedy actor over action values (`models.GreedyActor`; DecQN's per dimension):
    the actor's `random` actions until `start_steps`, then per action (per dimension) a random
    one with probability epsilon, the greedy one otherwise. Epsilon anneals linearly from
    `epsilon_start` to `epsilon_end` over the first `annealing_steps` env steps (the same
    counter as `start_steps`), then stays."""

    def __init__(self, epsilon_start=1.0, epsilon_end=0.05, annealing_steps=10000, start_steps=1000):
        super().__init__(start_steps)
        self.epsilon_start, self.epsilon_end, self.annealing_steps = epsilon_start, epsilon_end, annealing_steps

    def epsilon(self, steps):
        progress = min(steps / self.annealing_steps, 1.0) if self.annealing_steps else 1.0
        return self.epsilon_start + (self.epsilon_end - self.epsilon_start) * progress

    def warmup_actions(self, tensordict):
        return self.policy.random(tensordict.batch_size, self.generator)

    def explore(self, greedy, tensordict, steps):
        randomized = torch.rand(greedy.shape, generator=self.generator, device=self.generator.device) < self.epsilon(steps)
        random = self.policy.random(tensordict.batch_size, self.generator)
        return torch.where(randomized.to(greedy.device), random.to(greedy.device), greedy)
