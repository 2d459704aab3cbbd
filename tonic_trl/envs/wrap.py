"""`wrap`: Tonic's transform stack on any TorchRL env, and the `TransformedEnv` that holds it.

The stack, in this order (TorchRL applies action transforms in reverse order):
1. adapters, only where the env needs them: `CatTensors` of dict observations into
   "observation" (or with `observation_keys`, `ObservationKeys`: those entries as a nested
   dict observation), `DoubleToFloat` for float64 observations or actions;
2. `Timeouts(max_episode_steps, terminal=terminal_timeouts)`;
3. `ActionRescale()` if `scaled_actions` and the actions are continuous (a discrete spec,
   TorchRL's `Categorical`, has nothing to rescale; a one-hot spec is refused);
4. `TimeFeature(max_episode_steps)` if `time_feature`.
A user's TorchRL transforms go before ours (on the env given to `wrap`) or after
them (`env.append_transform(...)`).
"""

import sys

import numpy as np
import torch
from torchrl.data import Categorical, Composite, OneHot
from torchrl.envs import CatTensors, Compose, DoubleToFloat, Transform, TransformedEnv

from tonic_trl.envs.env import TonicEnv, entries, new_tensordict, set_entry, set_next
from tonic_trl.envs.observations import layout
from tonic_trl.envs.transforms import ActionRescale, ObservationKeys, TimeFeature, Timeouts

_NOT_CARRIED = ("next", "action", "reward")


def done_any(done):
    """done.any(), in numpy for a CPU tensor (a few us less; count_nonzero is numpy's cheapest test)."""
    return bool(np.count_nonzero(done.numpy())) if done.is_cpu else bool(done.any())


def _plain(tensordict):
    """A root without partial steps ("_step") or preset outputs ("next"): the lean path's case."""
    root = entries(tensordict)
    return "_step" not in root and "next" not in root


class TonicTransformedEnv(TransformedEnv):
    """A `TransformedEnv` with a lean step over a `TonicEnv`, and the env state of the base
    plus the transforms' (`get_state`/`set_state`) for exact resumes.

    Over a `TonicEnv` (which always writes all its entries), `step` and
    `step_and_maybe_reset` skip TorchRL's generic completion and checks, and build the
    next root in one go (what `step_mdp` gives); resets go through TorchRL's `maybe_reset`.
    Over any other env, every call is TorchRL's own."""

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

    def _lean(self):
        """(base env, the transforms' step calls to make, batch size, root keys, keys the inverse
        calls write, the inverse calls to make) over a TonicEnv, else None; read once
        (TransformedEnv's `transform`, `base_env` and `batch_size` are properties that cost
        several us each)."""
        lean = self.__dict__.get("_lean_parts", False)
        if lean is False:
            lean = None
            if isinstance(self.base_env, TonicEnv):  # the entries a root holds: observations and flags
                keys = tuple(self.observation_spec.keys()) + tuple(self.full_done_spec.keys())
                transform = self.transform
                transforms = tuple(transform) if isinstance(transform, Compose) else (transform,)
                written = tuple({key for t in transforms for key in t.in_keys_inv})
                # The inverse calls in TorchRL's (reverse) order and the step calls, without
                # those that do nothing (Transform's _inv_call without in_keys_inv, e.g.
                # Timeouts'; ActionRescale's _step).
                inverse = tuple(t for t in reversed(transforms)
                                if t.in_keys_inv or type(t)._inv_call is not Transform._inv_call)
                outward = tuple(t for t in transforms if type(t)._step is not ActionRescale._step)
                if all(isinstance(key, str) for key in written):
                    lean = (self.base_env, outward, self.batch_size, keys, written, inverse)
            self.__dict__["_lean_parts"] = lean
        return lean

    def empty_cache(self):
        self.__dict__.pop("_lean_parts", None)  # transforms were added or replaced
        super().empty_cache()

    def _lean_step(self, lean, tensordict):
        """What TransformedEnv._step does (Compose's inverse calls in reverse order, the base
        step, Compose's step calls), on the transforms read once. Instead of TransformedEnv's
        shallow copy of the root, the entries that the inverse calls write (their
        `in_keys_inv`) are put back afterwards."""
        base, transforms, _, _, written, inverse = lean
        root = entries(tensordict)
        saved = [(key, root.get(key)) for key in written]
        inputs = tensordict
        for transform in inverse:
            inputs = transform._inv_call(inputs)
        try:
            next_tensordict = base._step(inputs)
            for transform in transforms:
                next_tensordict = transform._step(inputs, next_tensordict)
        finally:
            for key, value in saved:
                if value is None:
                    inputs.pop(key, None)
                else:
                    set_entry(inputs, key, value)
        return next_tensordict

    def _step(self, tensordict):
        lean = self._lean()
        if lean is None or "_step" in entries(tensordict):
            return super()._step(tensordict)
        return self._lean_step(lean, tensordict)

    def step(self, tensordict):
        lean = self._lean()
        if lean is None or not _plain(tensordict):
            return super().step(tensordict)
        set_next(tensordict, self._lean_step(lean, tensordict))
        return tensordict

    def _step_and_maybe_reset(self, tensordict):
        lean = self._lean()
        if lean is None or not _plain(tensordict):
            return super()._step_and_maybe_reset(tensordict)
        next_tensordict = self._lean_step(lean, tensordict)
        set_next(tensordict, next_tensordict)
        following = {key: value for key, value in entries(tensordict).items() if key not in _NOT_CARRIED}
        outputs = entries(next_tensordict)
        for key in lean[3]:
            following[key] = outputs[key]
        following = new_tensordict(following, lean[2])
        if done_any(outputs["done"]):
            following = self.maybe_reset(following)
        return tensordict, following

    def get_state(self):
        """The base env's state and the episode step counts; raises if the base has none."""
        getter = getattr(self.base_env, "get_state", None)
        if getter is None:
            raise NotImplementedError(f"{type(self.base_env).__name__} has no get_state(): exact resume "
                                      "needs env state (tonic_trl's Gym, Bullet and ControlSuite have it)")
        timeouts = self.timeouts
        return {"base": getter(), "step_count": None if timeouts is None else timeouts.get_state()}

    def set_state(self, state, continue_episodes=True):
        """Restores `get_state()`; with `continue_episodes`, the next `reset()` continues the
        saved episodes (observations and step counts) instead of starting new ones."""
        self.base_env.set_state(state["base"], continue_episodes=continue_episodes)
        timeouts = self.timeouts
        if timeouts is not None:
            timeouts.set_state(state["step_count"] if continue_episodes else None)


def lift_time_limit(env):
    """Removes the episode limit that `env`'s suite enforces; returns that limit (None if unknown).

    tonic_trl envs enforce none (their raw envs are built without one). For a GymEnv the
    gymnasium TimeLimit wrapper is given an unreachable limit, for a DMControlEnv the
    suite's step limit is lifted."""
    if isinstance(env, TransformedEnv):
        return lift_time_limit(env.base_env)
    if isinstance(env, TonicEnv):
        return env.default_max_episode_steps
    raw = vars(env).get("_env")  # GymWrapper's and DMControlWrapper's suite env (no __getattr__ forwarding)
    limit = None
    if raw is not None and hasattr(raw, "_step_limit"):  # dm_control's control.Environment
        if raw._step_limit != float("inf"):
            limit = int(raw._step_limit)
        raw._step_limit = float("inf")
        return limit
    import gymnasium
    wrapper = raw
    while isinstance(wrapper, gymnasium.Wrapper):
        if isinstance(wrapper, gymnasium.wrappers.TimeLimit):
            if wrapper._max_episode_steps < sys.maxsize:
                limit = int(wrapper._max_episode_steps)
            wrapper._max_episode_steps = sys.maxsize
        wrapper = wrapper.env
    return limit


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
    if isinstance(given, Composite):  # already a dict observation (a TonicEnv with observation_keys)
        if observation_keys is not None and list(observation_keys) != list(given.keys()):
            raise ValueError(f"observation_keys {list(observation_keys)}: the env's dict observation "
                             f"already has {list(given.keys())}")
        doubles = [("observation", key) for key, spec in given.items() if spec.dtype == torch.float64]
    elif observation_keys is not None:
        floats = {key: spec for key, spec in observation_spec.items()
                  if not isinstance(spec, Composite) and spec.dtype.is_floating_point}
        chosen = layout({key: spec.shape[-1] for key, spec in floats.items()}, observation_keys, type(env).__name__)
        transforms.append(ObservationKeys(list(chosen)))
        doubles = [("observation", key) for key in chosen if floats[key].dtype == torch.float64]
    else:
        if given is None:
            keys = [key for key, spec in observation_spec.items(True, True)
                    if not isinstance(spec, Composite) and spec.dtype.is_floating_point]
            transforms.append(CatTensors(in_keys=keys, out_key="observation", del_keys=True))
        double = any(spec.dtype == torch.float64 for spec in observation_spec.values(True, True))
        doubles = ["observation"] if double else []
    action_double = env.action_spec.dtype == torch.float64
    if doubles or action_double:
        transforms.append(DoubleToFloat(in_keys=doubles, in_keys_inv=["action"] if action_double else []))
    return transforms


def wrap(env, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
         scaled_actions=True, observation_keys=None):
    """Tonic's stack on any TorchRL env (see the module docstring for the order).

    `max_episode_steps="default"` takes the suite's own limit, which is then lifted so
    that only `Timeouts` ends episodes on time; an int overrides it; None keeps the env's
    own episode ends (then `Timeouts` only counts). `observation_keys` (root observation
    entries, e.g. a GymEnv's dict space keys) keeps them as a nested dict observation in
    that order instead of one concatenated vector. Returns a `TonicTransformedEnv`."""
    suite_limit = lift_time_limit(env)
    limit = suite_limit if max_episode_steps == "default" else max_episode_steps
    if time_feature and limit is None:
        raise ValueError(f"time_feature needs an episode length: {type(env).__name__} has no known "
                         "limit, pass max_episode_steps")
    transforms = adapters(env, observation_keys)
    transforms.append(Timeouts(limit, terminal=terminal_timeouts))
    if scaled_actions and not discrete_actions(env):
        transforms.append(ActionRescale())
    if time_feature:
        transforms.append(TimeFeature(limit))
    return TonicTransformedEnv(env, Compose(*transforms))


def for_agents(env):
    """`env` as tonic_trl's agents need it: a float32 "observation" and actions in [-1, 1].

    A tonic_trl env (one with `ActionRescale`) is returned as is. Any other TorchRL env
    gets only the adapters and `ActionRescale`, so that its own episode ends stay; its
    action spec must be bounded."""
    transforms = env.transform if isinstance(env, TransformedEnv) else []
    if any(isinstance(t, ActionRescale) for t in (transforms if isinstance(transforms, Compose)
                                                   else [transforms])):
        return env
    needed = adapters(env)
    spec = env.action_spec
    unit = discrete_actions(env) or getattr(spec, "space", None) is not None and hasattr(spec.space, "low") and bool(
        (spec.space.low == -1).all() and (spec.space.high == 1).all())
    if not unit:
        needed.append(ActionRescale())
    if not needed:
        return env
    adapted = TonicTransformedEnv(env, Compose(*needed))
    adapted.action_spec  # noqa: B018  (raises now, with ActionRescale's message, if unbounded)
    return adapted
