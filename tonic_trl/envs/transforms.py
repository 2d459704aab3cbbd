"""Tonic's environment rules as TorchRL transforms, each rule in one place.

- `ActionRescale`: the agent acts in [-1, 1]; actions are clipped, then mapped onto the env's bounds.
- `Timeouts`: counts episode steps; reaching the limit is a truncation (or a termination).
- `TimeFeature`: appends the remaining time to the observation.
- `ObservationKeys`: gathers a TorchRL env's root observation entries into one dict observation.

They work on any TorchRL env, batched or not, with partial resets ("_reset").
"""

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ActionScaling, ClipTransform, Compose, StepCounter, Transform


class ActionRescale(Compose):
    """The agent's action in [-1, 1] is clipped to [-1, 1], then mapped affinely onto the
    bounds of the env's action spec: -1 to `low`, +1 to `high`. The action spec seen by the
    agent is [-1, 1]; the root "action" keeps the agent's own (unclipped) value.

    It is TorchRL's `ClipTransform` to [-1, 1] then `ActionScaling` (a `Compose` of them:
    TorchRL runs the inverse calls in reverse order), with tonic_trl's one-line refusal of
    action specs that have no finite bounds."""

    def __init__(self, action_key="action"):
        self.action_key = action_key
        scaling = ActionScaling(in_keys_inv=[action_key], in_keys=[])
        clip = ClipTransform(in_keys_inv=[action_key], low=-1.0, high=1.0)
        for part, name in ((scaling, "loc"), (scaling, "scale"), (clip, "low"), (clip, "high")):
            part.register_buffer(name, getattr(part, name), persistent=False)  # constants: no state to save
        super().__init__(scaling, clip)

    def transform_input_spec(self, input_spec):
        check_bounded(input_spec["full_action_spec", self.action_key])
        return super().transform_input_spec(input_spec)

    def clone(self):
        return type(self)(self.action_key)  # the bounds are read again from its own parent


def check_bounded(spec):
    """Refuses, in one line, an action spec that ActionRescale can't map onto."""
    if not isinstance(spec, Bounded):
        raise ValueError(f"ActionRescale needs a bounded action spec, not {type(spec).__name__} "
                         "(use scaled_actions=False)")
    if not (torch.isfinite(spec.space.low).all() and torch.isfinite(spec.space.high).all()):
        raise ValueError("ActionRescale needs finite action bounds (use scaled_actions=False)")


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
        self._restored = None  # counts to continue at the next full reset

    @property
    def max_episode_steps(self):
        return self.max_steps

    def _step(self, tensordict, next_tensordict):
        count = tensordict.get("step_count") + 1
        next_tensordict.set("step_count", count)
        self._last = count
        if self.max_steps is not None:
            timeout = count >= self.max_steps
            terminated = next_tensordict.get("terminated")
            if self.terminal:
                terminated = terminated | timeout
            truncated = next_tensordict.get("truncated", None)
            if truncated is None:  # a base env without the flag (e.g. TorchRL's PendulumEnv)
                truncated = torch.zeros_like(terminated)
            truncated = (truncated | timeout) & ~terminated  # never both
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
        self._restored = None
        if self.max_steps is not None and tensordict_reset.get("truncated", None) is None:
            # a base env without the flag (e.g. TorchRL's PendulumEnv): no reset is truncated
            tensordict_reset.set("truncated", torch.zeros_like(tensordict_reset.get("done")))
        tensordict_reset.set("step_count", counts)
        self._last = counts
        return tensordict_reset

    def get_state(self):
        return None if self._last is None else self._last.tolist()

    def set_state(self, counts):
        self._restored = None if counts is None else torch.as_tensor(counts, dtype=torch.int64)

    def clone(self):
        copy = super().clone()
        copy._last = copy._restored = None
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
