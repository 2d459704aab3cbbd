"""`TonicEnv`: the TorchRL env over a numpy `Workers` core.

It steps and resets the raw suites, batched over workers, and owns no rule:
actions arrive in the env's own bounds, and its flags are the suite's (time
limits lifted). Tonic's rules are TorchRL transforms on top (`envs.wrap`).
It keeps the TorchRL contract (`check_env_specs` passes, `done = terminated |
truncated`) but builds a single TensorDict per step for all workers.
"""

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from tonic_trl import seeding


_NEXT_ENTRIES = ("observation", "reward", "terminated", "truncated", "done")


class TonicEnv(EnvBase):
    """A batch of W workers (batch size [W]), or one env with batch size [] if `batched=False`.

    Outputs "observation" (float32), "reward", "done", "terminated" and "truncated". A
    gymnasium Discrete action space becomes TorchRL's `Categorical` spec: one int64 index per
    env ("action" of shape [W]), the encoding of `GymEnv(..., categorical_action_encoding=True)`.
    `default_max_episode_steps` is the suite's own episode length, which the raw envs
    no longer enforce; `factory` builds one more raw env of this kind (for `distribute`).
    With an `observation_layout` ({key: size}, the raw envs' `observation_keys`),
    "observation" is a nested TensorDict with one entry per key, views of the flat vector."""

    def __init__(self, workers, name=None, batched=True, factory=None, default_max_episode_steps=None,
                 observation_layout=None):
        count = len(workers)
        if not batched and count != 1:
            raise ValueError(f"an unbatched env has one worker, not {count}")
        super().__init__(batch_size=torch.Size([count] if batched else []))
        self.is_closed = False  # EnvBase starts out "closed", and close() would then skip the workers
        self.workers = workers
        self.name = name
        self.factory = factory
        self.default_max_episode_steps = default_max_episode_steps
        self.observation_layout = observation_layout
        self._count, self._batched = count, batched
        self._restored = False
        shape = self._shape = self.batch_size
        observation = Unbounded((*shape, workers.observation_size), dtype=torch.float32)
        self._slices = None
        if observation_layout is not None:
            if sum(observation_layout.values()) != workers.observation_size:
                raise ValueError(f"an observation layout of {sum(observation_layout.values())} values for "
                                 f"observations of {workers.observation_size}")
            ends = np.cumsum(list(observation_layout.values())).tolist()
            self._slices = [(key, slice(end - size, end)) for (key, size), end in zip(observation_layout.items(), ends)]
            observation = Composite({key: Unbounded((*shape, size), dtype=torch.float32)
                                     for key, size in observation_layout.items()}, shape=shape)
        self.observation_spec = Composite(observation=observation, shape=shape)
        if workers.action_count is not None:  # Discrete: one index per env (TorchRL's categorical encoding)
            self.action_spec = Categorical(workers.action_count, shape=shape, dtype=torch.int64)
        else:
            low, high = (torch.as_tensor(bound, dtype=torch.float32).expand(*shape, -1)
                         for bound in (workers.action_low, workers.action_high))
            self.action_spec = Bounded(low, high, shape=(*shape, workers.action_size), dtype=torch.float32)
        self.reward_spec = Unbounded((*shape, 1), dtype=torch.float32)
        flag = Categorical(2, (*shape, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(),
                                   shape=shape)

    # Arrays come out of the core as [W, ...]; an unbatched env drops the W (in numpy: cheaper).
    def _tensor(self, array):
        return torch.from_numpy(array if self._batched else array[0])

    def _tensordict(self, entries):
        """The TensorDict of this env's batch size over `entries` (tensors of that batch)."""
        return TensorDict(entries, batch_size=self._shape)

    def _split(self, observations):
        """A dict observation: the layout's keys as views of the flat observations."""
        return self._tensordict({key: observations[..., part] for key, part in self._slices})

    def _root(self, observations):
        flags = np.zeros((3, self._count, 1), bool)
        observations = self._tensor(observations)
        return self._tensordict({
            "observation": observations if self._slices is None else self._split(observations),
            "done": self._tensor(flags[0]),
            "terminated": self._tensor(flags[1]), "truncated": self._tensor(flags[2]),
        })

    def _reset(self, tensordict=None, **kwargs):
        if self._restored:  # continue the episodes of a restored state instead of starting new ones
            self._restored = False
            return self._root(self.workers.current())
        mask = None
        if tensordict is not None:
            reset = tensordict.get("_reset", None)
            if reset is not None:
                mask = reset.reshape(self._count).numpy()
        return self._root(self.workers.reset(mask))

    def _step(self, tensordict):
        return self._outputs(self.workers.step(tensordict.get("action").numpy(force=True)))

    def _outputs(self, result):
        """The step's TensorDict from the core's arrays."""
        if np.count_nonzero(np.isfinite(result[0])) != result[0].size:  # (numpy's cheapest form of this test)
            raise FloatingPointError(f"env {self.name} returned a non-finite observation")
        arrays = result if self._batched else [array[0] for array in result]
        outputs = dict(zip(_NEXT_ENTRIES, map(torch.from_numpy, arrays)))
        if self._slices is not None:
            outputs["observation"] = self._split(outputs["observation"])
        return self._tensordict(outputs)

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
