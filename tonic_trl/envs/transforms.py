"""Tonic's environment rules as TorchRL transforms, each rule in one place.

- `ActionRescale`: the agent acts in [-1, 1]; actions are clipped, then mapped onto the env's bounds.
- `Timeouts`: counts episode steps; reaching the limit is a truncation (or a termination).
- `TimeFeature`: appends the remaining time to the observation.
- `ObservationKeys`: gathers a TorchRL env's root observation entries into one dict observation.

They work on any TorchRL env, batched or not, with partial resets ("_reset").
On CPU tensors Timeouts' arithmetic runs in numpy on the tensors' memory, because a torch
call on a tensor of a few numbers costs several times a numpy one, a cost paid at every
env step (benchmark/results/env_speed.md); ActionRescale's clamp is the exception (torch's
costs less than numpy's clip). Elsewhere (an accelerator, a tensor that requires grad) the
same formulas run in torch.
"""

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import StepCounter, Transform

from tonic_trl.envs.env import get_entry, numpy_view, set_entry


class ActionRescale(Transform):
    """The agent's action in [-1, 1] is clipped to [-1, 1], then mapped affinely onto the
    bounds of the env's action spec: -1 to `low`, +1 to `high`. The action spec seen by the
    agent is [-1, 1]; the root "action" keeps the agent's own (unclipped) value."""

    invertible = True

    def __init__(self, action_key="action"):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])

    def _affine(self):
        """(scale, offset, unit) from the bounds beneath this transform, read once."""
        affine = self.__dict__.get("_affine_cache")
        if affine is None:
            self._record(self.parent.full_action_spec[self.in_keys_inv[0]])
            affine = self.__dict__["_affine_cache"]
        return affine

    def _record(self, spec):
        if not isinstance(spec, Bounded):
            raise ValueError(f"ActionRescale needs a bounded action spec, not {type(spec).__name__} "
                             "(use scaled_actions=False)")
        low, high = spec.space.low.to(spec.dtype), spec.space.high.to(spec.dtype)
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError("ActionRescale needs finite action bounds (use scaled_actions=False)")
        unit = bool((low == -1).all() and (high == 1).all())
        scale, offset = (high - low) / 2, (high + low) / 2
        self.__dict__["_affine_cache"] = (scale, offset, unit)

    def _inv_apply_transform(self, action):
        # In torch also on the CPU: torch's clamp costs less than numpy's clip (unlike Timeouts' ops).
        scale, offset, unit = self._affine()
        clipped = action.clamp(-1.0, 1.0)
        if unit:
            return clipped
        if scale.device != action.device:
            scale, offset = scale.to(action.device), offset.to(action.device)
        return clipped * scale + offset

    def _inv_call(self, tensordict):
        key = self.__dict__.get("_key") or self.__dict__.setdefault("_key", self.in_keys_inv[0])
        return set_entry(tensordict, key, self._inv_apply_transform(get_entry(tensordict, key)))

    def _step(self, tensordict, next_tensordict):
        return next_tensordict  # nothing to do on the way out (Transform's default loops over no keys)

    def transform_input_spec(self, input_spec):
        input_spec = input_spec.clone()
        key = ("full_action_spec", self.in_keys_inv[0])
        spec = input_spec[key]
        self._record(spec)
        input_spec[key] = Bounded(-1.0, 1.0, shape=spec.shape, dtype=spec.dtype, device=spec.device)
        return input_spec

    def clone(self):
        copy = super().clone()
        copy.__dict__.pop("_affine_cache", None)  # the bounds are read again from its own parent
        return copy


class Timeouts(StepCounter):
    """TorchRL's `StepCounter` with Tonic's flags: "step_count" counts the steps of the
    episode; at `max_episode_steps` the step is `truncated` (with `terminal=True`:
    `terminated`), and `done` is set. A real termination is never also a truncation.
    The final observation stays in ("next", "observation"). `max_episode_steps=None`
    only counts.

    `get_state`/`set_state` carry the counts of the episodes in progress, so that a
    restored env (see `TonicTransformedEnv.set_state`) continues them exactly."""

    def __init__(self, max_episode_steps, terminal=False):
        limit = None if max_episode_steps is None else int(max_episode_steps)
        super().__init__(max_steps=limit, truncated_key="truncated", step_count_key="step_count")
        self.terminal = bool(terminal)
        self._last = None  # the counts the env's current root holds
        self._last_array = None  # their numpy view, where they have one
        self._restored = None  # counts to continue at the next full reset

    @property
    def max_episode_steps(self):
        return self.max_steps

    def _step(self, tensordict, next_tensordict):
        count = get_entry(tensordict, "step_count")
        state = self.__dict__  # (nn.Module's attribute lookups and __setattr__ cost more than the step)
        # The counts this transform wrote last come with their numpy view (one torch call less).
        array = state["_last_array"] if count is state["_last"] else numpy_view(count)
        if array is not None:
            array = array + 1
            count = torch.from_numpy(array)
        else:
            count = count + 1
        set_entry(next_tensordict, "step_count", count)
        state["_last"], state["_last_array"] = count, array
        if self.max_steps is None:
            return next_tensordict
        truncated = get_entry(next_tensordict, "truncated")
        if truncated is None:  # a base env without the flag (e.g. TorchRL's PendulumEnv)
            truncated = torch.zeros_like(get_entry(next_tensordict, "done"))
            set_entry(next_tensordict, "truncated", truncated)
        truncated_array = numpy_view(truncated) if array is not None else None
        if truncated_array is not None:
            if array.size == 1:  # one env: Python scalars (a numpy reduction costs more)
                usual = array.item() < self.max_steps and not truncated_array.item()
            else:
                # (count_nonzero is numpy's cheapest test on a few values; .max() and .any() cost more)
                usual = not (np.count_nonzero(array >= self.max_steps) or np.count_nonzero(truncated_array))
            if usual:
                return next_tensordict  # the usual step: no flag to change
        elif not ((count >= self.max_steps) | truncated).any():
            return next_tensordict
        timeout = count >= self.max_steps
        terminated = next_tensordict.get("terminated")
        if self.terminal:
            terminated = terminated | timeout
        truncated = (truncated | timeout) & ~terminated
        next_tensordict.set("terminated", terminated)
        next_tensordict.set("truncated", truncated)
        next_tensordict.set("done", terminated | truncated)
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        shape = tensordict_reset.get("done").shape
        if reset is None and self._restored is not None:
            counts = self._restored.reshape(shape).clone()
        else:
            previous = tensordict.get("step_count", None) if tensordict is not None else None
            if previous is None:
                previous = self._last
            if reset is None or previous is None or previous.shape != shape:
                counts = torch.zeros(shape, dtype=torch.int64, device=tensordict_reset.device)
            else:
                counts = torch.where(reset.reshape(shape), 0, previous)  # only the finished restart
        self.__dict__["_restored"] = None
        if self.max_steps is not None and tensordict_reset.get("truncated", None) is None:
            # a base env without the flag (e.g. TorchRL's PendulumEnv): no reset is truncated
            tensordict_reset.set("truncated", torch.zeros_like(tensordict_reset.get("done")))
        tensordict_reset.set("step_count", counts)
        self.__dict__["_last"], self.__dict__["_last_array"] = counts, numpy_view(counts)
        return tensordict_reset

    def get_state(self):
        return None if self._last is None else self._last.tolist()

    def set_state(self, counts):
        self._restored = None if counts is None else torch.as_tensor(counts, dtype=torch.int64)

    def clone(self):
        copy = super().clone()
        copy._last = copy._last_array = copy._restored = None
        return copy


class TimeFeature(Transform):
    """Appends `low + (high - low) * t / T` to the observation: -1 at reset, +1 at the last step.

    It reads the "step_count" entry that `Timeouts` (or TorchRL's `StepCounter`) writes,
    so it goes after it, and works under any batch size. A dict observation (a nested
    TensorDict) gets the feature as its own last entry, `feature_key` ("time_feature"), so
    that the encoders concatenate it last, as the flat observation has it, with its own
    normalizer statistics."""

    def __init__(self, max_episode_steps, low=-1.0, high=1.0, observation_key="observation",
                 feature_key="time_feature"):
        super().__init__(in_keys=[observation_key], out_keys=[observation_key])
        self.max_episode_steps = int(max_episode_steps)
        self.low, self.high = float(low), float(high)
        self.feature_key = feature_key

    def _feature(self, tensordict):
        steps = tensordict.get("step_count").to(torch.float32)
        return self.low + (self.high - self.low) * steps / self.max_episode_steps

    def _call(self, tensordict):
        for key in self.in_keys:
            observation = tensordict.get(key)
            if isinstance(observation, torch.Tensor):
                tensordict.set(key, torch.cat([observation, self._feature(tensordict)], -1))
            else:  # a dict observation, built afresh at each step
                observation.set(self.feature_key, self._feature(tensordict))
        return tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        for key in self.in_keys:
            spec = observation_spec[key]
            if isinstance(spec, Composite):
                spec[self.feature_key] = Unbounded(shape=(*spec.shape, 1), dtype=torch.float32, device=spec.device)
                continue
            shape = (*spec.shape[:-1], spec.shape[-1] + 1)
            observation_spec[key] = Unbounded(shape=shape, dtype=spec.dtype, device=spec.device)
        return observation_spec


class ObservationKeys(Transform):
    """Gathers the root observation entries `keys` (e.g. a GymEnv's "observation",
    "achieved_goal", "desired_goal") into one dict observation: a nested TensorDict under
    `out_key` ("observation") holding them in the order of `keys`. A root entry of that
    name that is not among the keys is dropped, since the dict takes its place."""

    def __init__(self, keys, out_key="observation"):
        super().__init__(in_keys=list(keys), out_keys=[(out_key, key) for key in keys])
        self.out_key = out_key

    def _call(self, tensordict):
        parts = {key: tensordict.pop(key) for key in self.in_keys}
        tensordict.pop(self.out_key, None)
        tensordict.set(self.out_key, TensorDict(parts, batch_size=tensordict.batch_size, device=tensordict.device))
        return tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        parts = {key: observation_spec[key] for key in self.in_keys}
        for key in {*self.in_keys, self.out_key} & set(observation_spec.keys()):
            del observation_spec[key]
        observation_spec[self.out_key] = Composite(parts, shape=observation_spec.shape,
                                                   device=observation_spec.device)
        return observation_spec
