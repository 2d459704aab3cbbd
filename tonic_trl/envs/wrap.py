"""`wrap`: Tonic's transform stack on any TorchRL env, and the `TransformedEnv` that holds it.

The stack, in this order (TorchRL applies action transforms in reverse order):
1. adapters, only where the env needs them: `CatTensors` of dict observations into
   "observation" (or with `observation_keys`, `ObservationKeys`: those entries as a nested
   dict observation), `DoubleToFloat` for float64 observations or actions; an env with one
   uint8 image entry (e.g. `DMControlEnv(..., from_pixels=True)`'s "pixels" [H, W, C]) has it
   as its observation instead, uint8 [C, H, W] (`ToTensorImage` without scaling, as
   `envs.pixels`), its vector entries left out of it (with `observation_keys`, images and
   vectors together make a dict observation, its images uint8 [C, H, W]);
2. `Timeouts(max_episode_steps, terminal=terminal_timeouts)`;
3. `ActionRescale()` if `scaled_actions` and the actions are continuous (a discrete spec,
   TorchRL's `Categorical`, has nothing to rescale; a one-hot spec is refused);
4. `TimeFeature(max_episode_steps)` if `time_feature`.
A user's TorchRL transforms go before ours (on the env given to `wrap`: the result holds
copies of them over its base env, as TorchRL's own nesting of `TransformedEnv`s does) or
after them (`env.append_transform(...)`).
"""

import sys

import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, OneHot
from torchrl.envs import CatTensors, Compose, DoubleToFloat, ToTensorImage, TransformedEnv, UnsqueezeTransform
from torchrl.envs.batched_envs import BatchedEnvBase

from tonic_trl import fast
from tonic_trl.envs import state as env_states
from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.observations import layout
from tonic_trl.envs.transforms import ActionRescale, ObservationKeys, TimeFeature, Timeouts

class TonicTransformedEnv(TransformedEnv):
    """A `TransformedEnv` with the env state of the base plus the transforms'
    (`get_state`/`set_state`) for exact resumes.

    Over an env that can't give back its observations (not a `TonicEnv`, nor an env with
    its own get_state/set_state), the env's outputs of its last step or reset are kept (a
    reference) as the observations it acts on next: the state saves them, with the base
    env's simulator state (`envs.state`), since a GymEnv or DMControlEnv can't give them
    back; after `set_state`, the next full reset returns them."""

    _root = None  # the outputs of the last step or reset (the next root's entries), for get_state
    _restored_root = None  # the root that the next full reset returns, after set_state

    @property
    def timeouts(self):
        """The `Timeouts` transform of the stack, or None."""
        transforms = self.transform if isinstance(self.transform, Compose) else [self.transform]
        return next((t for t in transforms if isinstance(t, Timeouts)), None)

    @property
    def max_episode_steps(self):
        timeouts = self.timeouts
        return None if timeouts is None else timeouts.max_episode_steps

    @property
    def name(self):
        base = self.base_env
        return getattr(base, "name", None) or getattr(base, "env_name", None) or type(base).__name__

    def _step(self, tensordict):
        next_tensordict = super()._step(tensordict)
        self._root = next_tensordict
        return next_tensordict

    def _records_roots(self):
        """Whether this env keeps its next observations itself: over an env that can't give them
        back (not a TonicEnv, nor an env with its own get_state/set_state)."""
        return not env_states.own_state(self.base_env)

    def _reset(self, tensordict=None, **kwargs):
        if not self._records_roots():
            return super()._reset(tensordict, **kwargs)
        root, self._restored_root = self._restored_root, None
        full = tensordict is None or tensordict.get("_reset", None) is None
        if root is None or not full:
            root = super()._reset(tensordict, **kwargs)
        if full:
            self._root = root
        return root

    def reset(self, tensordict=None, **kwargs):
        root = super().reset(tensordict, **kwargs)
        if self._records_roots():  # (a partial reset's root: the finished envs' reset, the others' step)
            self._root = root
        return root

    def _root_keys(self):
        return [*self.observation_spec.keys(True, True), *self.full_done_spec.keys(True, True),
                *self.state_spec.keys(True, True)]

    def get_state(self):
        """The base env's state, the transforms' and the episode step counts; over an env that
        can't give back its observations, also the next observations (see the class docstring).
        Raises `envs.state.StateError` (one line) where the base env has no state."""
        base = self.base_env
        # (copies: a transform's buffers, e.g. FrameStack's stacks, change in place as the env steps on)
        transforms = {key: value.clone() if isinstance(value, torch.Tensor) else value
                      for key, value in self.transform.state_dict().items()}
        state = {"kind": env_states.kind(base), "transforms": transforms}
        if self._records_roots():
            state["base"] = env_states.simulator_state(base)
            root = self._root
            state["root"] = None if root is None else root.select(*self._root_keys(), strict=False).clone().to_dict()
        else:
            state["base"] = base.get_state()
        timeouts = self.timeouts
        state["step_count"] = None if timeouts is None else timeouts.get_state()
        return state

    def state_problem(self, state):
        """Why `state` can't be restored here (one line), or None."""
        saved, here = state.get("kind", "TonicEnv"), env_states.kind(self.base_env)  # (older states: TonicEnv's)
        if saved != here:
            return f"the checkpoint holds the state of a {saved}, and this env is a {here}"
        transforms = state.get("transforms")
        if transforms is not None and set(transforms) != set(self.transform.state_dict()):
            return "the env's transforms are not the ones the checkpoint's env had"
        return None

    def set_state(self, state, continue_episodes=True):
        """Restores `get_state()`; with `continue_episodes`, the next `reset()` continues the
        saved episodes (observations and step counts) instead of starting new ones."""
        problem = self.state_problem(state)
        if problem is not None:
            raise env_states.StateError(problem)
        if state.get("transforms") is not None:
            self.transform.load_state_dict(state["transforms"])
        timeouts = self.timeouts
        if self._records_roots():
            env_states.set_simulator_state(self.base_env, state["base"])
            root = state["root"] if continue_episodes else None  # (its "step_count" holds the counts)
            self._restored_root = None if root is None else TensorDict(
                root, batch_size=self.batch_size, device=self.device)
            return
        self.base_env.set_state(state["base"], continue_episodes=continue_episodes)
        if timeouts is not None:
            timeouts.set_state(state["step_count"] if continue_episodes else None)


def suite_limit(env):
    """The episode length that `env` itself enforces (None: none, or unknown), read without
    changing `env`: a GymEnv's gymnasium `TimeLimit`, a DMControlEnv's step limit, a tonic_trl
    env's (its `Timeouts`', else its suite's), a batched env's workers' (the same for all)."""
    if isinstance(env, TonicTransformedEnv) and env.max_episode_steps is not None:
        return env.max_episode_steps
    if isinstance(env, TransformedEnv):
        return suite_limit(env.base_env)
    if isinstance(env, TonicEnv):
        return env.default_max_episode_steps
    if isinstance(env, BatchedEnvBase):
        limits = set(map(suite_limit, _worker_samples(env)))
        if len(limits) > 1:
            raise ValueError(f"the {type(env).__name__}'s workers have different episode limits "
                             f"({', '.join(map(str, limits))}): pass max_episode_steps")
        return limits.pop()
    environment = env_states.dm_control_env(env)
    if environment is not None:
        if environment._step_limit == float("inf"):
            return None
        repeat = int(getattr(env, "wrapper_frame_skip", 1) or 1)  # agent steps, each repeating its action
        return -(-int(environment._step_limit) // repeat)
    raw = env_states.gym_env(env)
    limits = [wrapper._max_episode_steps for wrapper in env_states.time_limits(raw)] if raw is not None else []
    limits = [limit for limit in limits if limit is not None and 0 <= limit < sys.maxsize]
    return min(limits) if limits else None


def _worker_samples(env):
    """A batched env's worker envs: a started SerialEnv's own, else one built (and closed) per
    distinct constructor, read here (a ParallelEnv's workers live in other processes)."""
    started = vars(env).get("_envs")
    if started:
        return started
    samples, seen = [], set()
    for make, kwargs in zip(env.create_env_fn, env.create_env_kwargs):
        key = (id(make), repr(sorted(kwargs.items())))
        if key not in seen:
            seen.add(key)
            sample = make(**kwargs)
            samples.append(sample)
            sample.close()
    return samples


def lift_time_limit(env):
    """Removes the episode limit that `env`'s suite enforces (a GymEnv's `TimeLimit`, a
    DMControlEnv's step limit), on `env` itself. A batched env's workers can't be changed here."""
    if isinstance(env, TonicEnv):
        return  # its raw envs enforce no limit (the suite's is only its default_max_episode_steps)
    if isinstance(env, TransformedEnv):
        return lift_time_limit(env.base_env)
    environment = env_states.dm_control_env(env)
    if environment is not None:
        environment._step_limit = float("inf")
        return
    raw = env_states.gym_env(env)
    if raw is None:
        raise ValueError(f"wrap can't lift the episode limit of a {type(env).__name__}: build its envs "
                         "with the longer limit")
    for wrapper in env_states.time_limits(raw):
        wrapper._max_episode_steps = sys.maxsize


def discrete_actions(env):
    """Whether `env`'s actions are indices (a `Categorical` spec); a one-hot spec is refused
    (one encoding for every agent)."""
    spec = env.action_spec
    if isinstance(spec, OneHot):
        raise ValueError("one-hot action specs are not supported: build the env with categorical "
                         "actions (e.g. GymEnv(..., categorical_action_encoding=True))")
    return isinstance(spec, Categorical)


def adapters(env, observation_keys=None):
    """The TorchRL transforms that give `env` a float32 "observation" (with `observation_keys`,
    a dict observation of those root entries) and float32 actions."""
    transforms = []
    observation_spec = env.observation_spec
    given = observation_spec.get("observation", None)
    images = _image_keys(env)
    if isinstance(given, Composite):  # already a dict observation (a TonicEnv with observation_keys)
        if observation_keys is not None and list(observation_keys) != list(given.keys()):
            raise ValueError(f"observation_keys {list(observation_keys)}: the env's dict observation "
                             f"already has {list(given.keys())}")
        doubles = [("observation", key) for key, spec in given.items() if spec.dtype == torch.float64]
    elif observation_keys is not None:
        floats = {key: spec for key, spec in observation_spec.items()
                  if not isinstance(spec, Composite) and spec.dtype.is_floating_point}
        images = [key for key in images if isinstance(key, str)]  # uint8 [C, H, W] entries of the dict
        chosen = layout({key: observation_spec[key].shape[-1] for key in [*floats, *images]}, observation_keys,
                        type(env).__name__)
        images = [key for key in images if key in chosen]
        if images:
            transforms.append(ToTensorImage(from_int=False, dtype=torch.uint8, in_keys=images))
        transforms.append(ObservationKeys(list(chosen)))
        doubles = [("observation", key) for key in chosen if key in floats and floats[key].dtype == torch.float64]
    elif given is None and images:
        if len(images) > 1:
            raise ValueError(f"the env has several image entries ({', '.join(map(str, images))}): "
                             "tonic_trl takes one as the observation")
        transforms.append(ToTensorImage(from_int=False, dtype=torch.uint8, in_keys=images, out_keys=["observation"]))
        doubles = []
    else:
        if given is None:
            keys = [key for key, spec in observation_spec.items(True, True)
                    if not isinstance(spec, Composite) and spec.dtype.is_floating_point]
            # Entries without a feature dimension (a scalar per env, e.g. PendulumEnv's "th") are
            # concatenated from copies with one; the entries themselves stay, as a stateless env
            # reads them back at its next step.
            scalars = [key for key in keys if observation_spec[key].shape == env.batch_size]
            features = {key: "_feature_" + "_".join((key,) if isinstance(key, str) else key) for key in scalars}
            if scalars:
                transforms.append(UnsqueezeTransform(-1, in_keys=scalars, out_keys=list(features.values())))
            keys = [features.get(key, key) for key in keys]
            state = set(env.state_spec.keys(True, True))
            transforms.append(CatTensors(in_keys=keys, out_key="observation", del_keys=not state.intersection(keys)))
        double = any(spec.dtype == torch.float64 for spec in observation_spec.values(True, True))
        doubles = ["observation"] if double else []
    action_double = env.action_spec.dtype == torch.float64
    if doubles or action_double:
        transforms.append(DoubleToFloat(in_keys=doubles, in_keys_inv=["action"] if action_double else []))
    return transforms


def _image_keys(env):
    """The root observation entries that are images: uint8 [*batch, H, W, C]."""
    rank = len(env.batch_size) + 3
    return [key for key, spec in env.observation_spec.items(True, True)
            if not isinstance(spec, Composite) and spec.dtype == torch.uint8 and len(spec.shape) == rank]


def unwrap(env):
    """(the base env, copies of the transforms over it) of a (nested) TransformedEnv, else (env, [])."""
    if not isinstance(env, TransformedEnv):
        return env, []
    base, transforms = unwrap(env.base_env)
    own = env.transform
    return base, transforms + [transform.clone() for transform in (own if isinstance(own, Compose) else [own])]


def wrap(env, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
         scaled_actions=True, observation_keys=None):
    """Tonic's stack on any TorchRL env (see the module docstring for the order).

    `max_episode_steps="default"` takes the env's own limit (`suite_limit`: a GymEnv's
    gymnasium `TimeLimit`, a DMControlEnv's step limit, a batched env's workers') as the
    `Timeouts` limit; an int sets it; None keeps only the env's own episode ends (then
    `Timeouts` only counts). `observation_keys` (root observation entries, e.g. a GymEnv's
    dict space keys) keeps them as a nested dict observation in that order instead of one
    concatenated vector. Returns a `TonicTransformedEnv` over `env`'s base env.

    `env` itself is left as it is (the result steps its base env and holds copies of its
    transforms), except that an int `max_episode_steps` longer than the env's own limit
    lifts that limit on `env`'s suite, which `env` then no longer enforces either."""
    base, given = unwrap(env)
    if any(isinstance(transform, Timeouts) for transform in given):
        raise ValueError("the env already has tonic_trl's stack (a Timeouts transform): wrap its base env, "
                         "or append transforms to it")
    own_limit = suite_limit(env)
    limit = own_limit if max_episode_steps == "default" else max_episode_steps
    if time_feature and limit is None:
        raise ValueError(f"time_feature needs an episode length: {type(base).__name__} has no known "
                         "limit, pass max_episode_steps")
    if limit is not None and own_limit is not None and limit > own_limit:
        lift_time_limit(env)
    transforms = adapters(env, observation_keys)
    transforms.append(Timeouts(limit, terminal=terminal_timeouts))
    if scaled_actions and not discrete_actions(env):
        transforms.append(ActionRescale())
    if time_feature:
        transforms.append(TimeFeature(limit))
    return fast.lean(TonicTransformedEnv)(base, Compose(*given, *transforms))


def _transforms(env):
    transform = env.transform if isinstance(env, TransformedEnv) else []
    return list(transform) if isinstance(transform, Compose) else [transform]


def for_agents(env):
    """`env` as tonic_trl's agents need it: a float32 "observation" and actions in [-1, 1].

    A tonic_trl env with `ActionRescale` is returned as is. Any other TorchRL env gets only
    the adapters and `ActionRescale`, so that its own episode ends stay; its action spec
    must be bounded. The result is a `TonicTransformedEnv` (over `env`'s base env, with
    copies of its transforms), whose state holds its next observations (exact resumes)."""
    if isinstance(env, TonicTransformedEnv) and any(isinstance(t, ActionRescale) for t in _transforms(env)):
        return env
    needed = adapters(env)
    spec = env.action_spec
    unit = discrete_actions(env) or getattr(spec, "space", None) is not None and hasattr(spec.space, "low") and bool(
        (spec.space.low == -1).all() and (spec.space.high == 1).all())
    if not unit and not any(isinstance(t, ActionRescale) for t in _transforms(env)):
        needed.append(ActionRescale())
    if not needed and isinstance(env, TonicTransformedEnv):
        return env
    base, given = unwrap(env)
    adapted = fast.lean(TonicTransformedEnv)(base, Compose(*given, *needed))
    adapted.action_spec  # noqa: B018  (raises now, with ActionRescale's message, if unbounded)
    return adapted
