"""TimeFeature: Tonic's remaining-time observation entry, as a TorchRL transform."""

import torch
from torchrl.envs import Transform


class TimeFeature(Transform):
    """Appends `low + (high - low) * t / T` to the observation: -1 at reset, +1 at the last step.

    It reads the "step_count" entry that tonic_trl envs write (or TorchRL's
    `StepCounter` does), so it works under any batch size."""

    def __init__(self, max_episode_steps, low=-1.0, high=1.0, observation_key="observation"):
        super().__init__(in_keys=[observation_key], out_keys=[observation_key])
        self.max_episode_steps = int(max_episode_steps)
        self.low, self.high = float(low), float(high)

    def _feature(self, tensordict):
        steps = tensordict.get("step_count").to(torch.float32)
        return self.low + (self.high - self.low) * steps / self.max_episode_steps

    def _call(self, tensordict):
        for key in self.in_keys:
            observation = tensordict.get(key)
            tensordict.set(key, torch.cat([observation, self._feature(tensordict)], -1))
        return tensordict

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        for key in self.in_keys:
            spec = observation_spec[key]
            shape = (*spec.shape[:-1], spec.shape[-1] + 1)
            observation_spec[key] = type(spec)(shape=shape, dtype=spec.dtype, device=spec.device)
        return observation_spec
