"""The agent protocol: what the Trainer drives, TensorDict in, TensorDict out."""

import contextlib

import torch
from torchrl.envs.utils import ExplorationType

from tonic_trl import devices


class ActionSpecError(ValueError):
    """An agent given an action spec it cannot act on (one line, printed by `train`)."""


def continuous_action_size(agent, action_spec):
    """The action size of a continuous (Bounded) spec; refuses a discrete one."""
    from torchrl.data import Bounded
    if not isinstance(action_spec, Bounded):
        raise ActionSpecError(f"{agent.name} needs continuous actions, not a {type(action_spec).__name__} "
                              "action spec (for discrete actions use PPO, A2C, TRPO or DQN)")
    return action_spec.shape[-1]


class Agent:
    """Base class of every agent.

    - `initialize(observation_spec, action_spec, seed)` builds the modules.
    - `policy` is the exploration policy (a TensorDictModule writing "action")
      that the collector runs; `test_policy` is run on the test env under
      `set_exploration_type(test_exploration)`.
    - `steps_between_updates`: env steps per worker collected with fixed weights
      between two calls of `update`, which is how Tonic's schedules are kept
      (50 off-policy, the segment length on-policy).
    - `update(batch, steps)` gets each collected batch ([W, T] or [T]) and the
      total env steps so far, batch included; it returns metrics to log.
    - `state_dict()` / `load_state_dict()` hold everything needed to continue
      exactly: modules, optimizers, normalizers, replay, generators.

    Options every agent takes (keywords its `__init__` passes on to `Agent.__init__`):
    `device` ('cpu', 'cuda', 'cuda:1', 'auto'; None is the CPU) is where everything the
    agent builds lives, resolved by `initialize`; `compile` (False, True or a torch.compile
    mode) compiles its loss evaluations, forward and backward (`devices.compiled`).
    The shared steps of `initialize`: `building(seed)` around the construction of the
    modules, `place(*modules)` after it, and `compile_calls(loss, *methods)`.
    """

    device = None  # the defaults, also for an agent class that does not call Agent.__init__
    compile = False

    steps_between_updates = 50
    test_exploration = ExplorationType.DETERMINISTIC
    policy = None
    test_policy = None

    def __init__(self, device=None, compile=False):
        self.device, self.compile = device, compile

    def initialize(self, observation_spec, action_spec, seed=None):
        raise NotImplementedError

    @contextlib.contextmanager
    def building(self, seed):
        """Resolves the device, then builds modules on the CPU from `seed` (the same initial
        weights on every device, whatever the default device), the global streams untouched."""
        self.device = devices.resolve(self.device)
        with torch.random.fork_rng(devices=[]), torch.device("cpu"):
            torch.manual_seed(seed)
            yield

    def place(self, *modules):
        """Moves built modules (models, losses) to the agent's device."""
        for module in modules:
            module.to(self.device)

    def compile_calls(self, owner, *names):
        """With the `compile` option, replaces the methods `names` of `owner` (a loss: its
        "critic_loss" and "actor_loss") by compiled ones."""
        if self.compile:
            for name in names:
                setattr(owner, name, devices.compiled(getattr(owner, name), self.compile))

    def update(self, batch, steps):
        return {}

    def stateful(self):
        """Name -> object with state_dict()/load_state_dict() (modules, optimizers, the
        normalizer, the replay, ...): what the default checkpoint methods save and restore."""
        return {}

    def state_dict(self):
        return {name: part.state_dict() for name, part in self.stateful().items()}

    def load_state_dict(self, state):
        parts = self.stateful()
        missing = sorted(set(parts) - set(state))
        if missing:
            raise KeyError(f"the checkpoint has no state for {', '.join(missing)}")
        for name, part in parts.items():
            part.load_state_dict(state[name])

    @property
    def name(self):
        return type(self).__name__

