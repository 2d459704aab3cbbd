"""`TonicEnv`: the TorchRL env over a numpy `Workers` core.

TorchRL's GymEnv plus a transform stack costs about 1 ms a step on these CPUs
(0.09x raw gymnasium). This env keeps the TorchRL contract (`check_env_specs`
passes, `done = terminated | truncated`, the true final observation stays in
("next", "observation")) but builds a single TensorDict per step for all
workers, and resets finished workers inside the same numpy call.
"""

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv

from tonic_trl import seeding


_NOT_CARRIED = ("next", "action", "reward")
_ENV_ENTRIES = ("observation", "step_count", "done", "terminated", "truncated")
_NEXT_ENTRIES = ("observation", "reward", "terminated", "truncated", "done", "step_count")


def _set_next(tensordict, next_tensordict):
    """tensordict["next"] = next_tensordict; on a plain unlocked TensorDict without the
    checks of `set` (a tenth of its cost), the batch size being the env's by construction."""
    if type(tensordict) is TensorDict and not tensordict.is_locked:
        tensordict._set_str("next", next_tensordict, validated=True, inplace=False)
    else:
        tensordict.set("next", next_tensordict)


class TonicEnv(EnvBase):
    """A batch of W workers (batch size [W]), or one env with batch size [] if `batched=False`.

    Outputs "observation" (float32), "step_count" (the episode length so far, int64),
    "reward", "done", "terminated" and "truncated"."""

    def __init__(self, workers, name=None, batched=True, factory=None, options=None):
        count = len(workers)
        if not batched and count != 1:
            raise ValueError(f"an unbatched env has one worker, not {count}")
        super().__init__(batch_size=torch.Size([count] if batched else []))
        self.is_closed = False  # EnvBase starts out "closed", and close() would then skip the workers
        self.workers = workers
        self.name = name
        self.factory = factory  # builds one more raw env of this kind (used by `distribute`)
        self.options = options or {}
        self.max_episode_steps = workers.max_episode_steps
        self._count, self._batched = count, batched
        self._restored = False
        shape = self._shape = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded((*shape, workers.observation_size), dtype=torch.float32),
            step_count=Unbounded((*shape, 1), dtype=torch.int64),
            shape=shape,
        )
        if workers.scaled_actions:
            low, high = -np.ones(workers.action_size), np.ones(workers.action_size)
        else:
            low, high = workers.action_low, workers.action_high
        self.action_spec = Bounded(torch.as_tensor(low, dtype=torch.float32).expand(*shape, -1),
                                   torch.as_tensor(high, dtype=torch.float32).expand(*shape, -1),
                                   shape=(*shape, workers.action_size), dtype=torch.float32)
        self.reward_spec = Unbounded((*shape, 1), dtype=torch.float32)
        flag = Categorical(2, (*shape, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(),
                                   shape=shape)

    # Arrays come out of the core as [W, ...]; an unbatched env drops the W (in numpy: cheaper).
    def _tensor(self, array):
        return torch.from_numpy(array if self._batched else array[0])

    def _root_entries(self, observations, lengths):
        flags = np.zeros((3, self._count, 1), bool)
        return {
            "observation": self._tensor(observations), "step_count": self._tensor(lengths),
            "done": self._tensor(flags[0]), "terminated": self._tensor(flags[1]),
            "truncated": self._tensor(flags[2]),
        }

    def _root(self, observations, lengths):
        return TensorDict._new_unsafe(self._root_entries(observations, lengths), batch_size=self._shape)

    def _reset(self, tensordict=None, **kwargs):
        if self._restored:  # continue the episodes of a restored state instead of starting new ones
            self._restored = False
            return self._root(*self.workers.current())
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self._count).numpy()
        return self._root(*self.workers.reset(mask))

    def _next(self, tensordict, auto_reset):
        """Steps the workers; returns the entries of ("next", ...) and, with `auto_reset`,
        the core's observations and lengths to act on next, and whether a worker was reset."""
        actions = tensordict.get("action")
        try:
            actions = actions.numpy()
        except (RuntimeError, TypeError):  # requires grad, or lives on an accelerator
            actions = actions.detach().cpu().numpy()
        result = self.workers.step(actions, auto_reset=auto_reset)
        observations = result[0]
        if not np.isfinite(observations).all():
            raise FloatingPointError(f"env {self.name} returned a non-finite observation")
        # The core's order: observations, rewards, terminated, truncated, done, lengths.
        arrays = result[:6] if self._batched else [array[0] for array in result[:6]]
        entries = dict(zip(_NEXT_ENTRIES, map(torch.from_numpy, arrays)))
        return entries, result[6:], auto_reset and result[6] is not observations

    def _step(self, tensordict):
        return TensorDict._new_unsafe(self._next(tensordict, auto_reset=False)[0], batch_size=self._shape)

    def step(self, tensordict):
        if tensordict.get("_step", None) is not None:  # partial steps: TorchRL's general path
            return super().step(tensordict)
        _set_next(tensordict, self._step(tensordict))
        return tensordict

    def _step_and_maybe_reset(self, tensordict):
        entries, (observations, lengths), reset = self._next(tensordict, auto_reset=True)
        _set_next(tensordict, TensorDict._new_unsafe(entries, batch_size=self._shape))
        # What step_mdp + maybe_reset would give, built in one go: the root's other entries
        # (policy outputs, collector ids) carry over, the env's are replaced. Without a reset
        # the next step starts where this one ended (shared tensors, as step_mdp does).
        following = {key: value for key, value in tensordict.items() if key not in _NOT_CARRIED}
        if reset:
            following.update(self._root_entries(observations, lengths))
        else:
            for key in _ENV_ENTRIES:
                following[key] = entries[key]
        return tensordict, TensorDict._new_unsafe(following, batch_size=self._shape)

    def _set_seed(self, seed):
        if seed is not None:
            self.workers.seed(seeding.worker_seeds(seed, self._count))

    def get_state(self):
        """Everything needed to continue these episodes exactly (see `Workers.get_state`)."""
        return self.workers.get_state()

    def set_state(self, state, continue_episodes=True):
        """Restores a saved state. With `continue_episodes`, the next `reset()` continues the
        saved episodes instead of starting new ones."""
        self.workers.set_state(state)
        self._restored = continue_episodes

    def close(self, *, raise_if_closed=True):
        if not self.is_closed:
            self.workers.close()
        super().close(raise_if_closed=raise_if_closed)


class TonicTransformedEnv(TransformedEnv):
    """A `TransformedEnv` over a `TonicEnv` that passes `get_state`/`set_state` through.

    TransformedEnv forwards unknown attributes to its base env, but `EnvBase` defines a
    `set_state()` of its own (which raises), so a plain one could save a state but not restore it."""

    def get_state(self):
        return self.base_env.get_state()

    def set_state(self, state, **kwargs):
        self.base_env.set_state(state, **kwargs)
