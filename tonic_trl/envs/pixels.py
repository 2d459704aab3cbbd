"""Image observations: a base env that hands out uint8 frames, and the TorchRL image stack.

The numpy core (`Workers`) keeps an image observation (a uint8 Box of rank 3) as it is, and
`ImageEnv` declares it as a uint8 "observation" of shape [H, W, C]. The preprocessing is
TorchRL's own transforms (`image_transforms`): `ToTensorImage` (to [C, H, W], kept uint8),
`GrayScale`, a resize, `CatFrames`. Pixels stay uint8 up to the model, whose encoders scale
them to [0, 1] (`models.encoders`), so stored frames cost a byte per value.

TorchRL's `Resize` needs torchvision, which is not a dependency here (it pins its own torch):
`ImageResize` is the same bilinear, antialiased resize through `torch.nn.functional.interpolate`.
"""

import numpy as np
import torch
from torchrl.data import Bounded, Composite
from torchrl.envs import CatFrames, Compose, GrayScale, ObservationTransform, ToTensorImage, TransformedEnv

from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.workers import Workers
from tonic_trl.envs.wrap import wrap


class ImageEnv(TonicEnv):
    """A `TonicEnv` whose "observation" is the raw envs' uint8 image [H, W, C] (per worker)."""

    def __init__(self, workers, **kwargs):
        if getattr(workers, "observation_dtype", None) != np.uint8:
            raise ValueError("an ImageEnv needs image observations (a uint8 Box of shape H x W x C), "
                             f"not observations of shape {getattr(workers, 'observation_shape', None)}")
        super().__init__(workers, **kwargs)
        shape = self.batch_size
        self.observation_spec = Composite(
            observation=Bounded(0, 255, (*shape, *workers.observation_shape), dtype=torch.uint8), shape=shape)


class ImageResize(ObservationTransform):
    """Resizes [..., C, H, W] images to [..., C, height, width]: bilinear with antialiasing, what
    TorchRL's `Resize` does through torchvision, here through torch. uint8 stays uint8 (rounded)."""

    def __init__(self, height, width=None, in_keys=("observation",), out_keys=None):
        super().__init__(in_keys=list(in_keys), out_keys=list(out_keys or in_keys))
        self.size = (int(height), int(width if width is not None else height))

    def _apply_transform(self, image):
        if tuple(image.shape[-2:]) == self.size:
            return image
        leading = image.shape[:-3]
        flat = image.reshape(-1, *image.shape[-3:])
        resized = torch.nn.functional.interpolate(flat, size=self.size, mode="bilinear", antialias=True,
                                                  align_corners=False)
        return resized.reshape(*leading, *resized.shape[-3:])

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        for key in self.in_keys:
            spec = observation_spec[key]
            shape = (*spec.shape[:-2], *self.size)
            observation_spec[key] = Bounded(0, 255, shape, dtype=spec.dtype, device=spec.device) \
                if spec.dtype == torch.uint8 else spec.__class__(shape=shape, dtype=spec.dtype, device=spec.device)
        return observation_spec


class FrameStack(CatFrames):
    """TorchRL's `CatFrames` (the last `N` frames along `dim`; a reset repeats its first frame),
    whose stacks also continue across an exact resume: at a reset, only the episodes that start
    (a step count of 0, written by `Timeouts`, which goes before it) restart their stacks; the
    episodes that a restored env continues keep the stacks loaded with the env's state."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # Until the first frames, each stack buffer is empty (TorchRL's UninitializedBuffer can't be
        # read by state_dict: an env never reset could not be saved or checked against a state).
        for name in self._buffer_names():
            setattr(self, name, torch.empty(0, dtype=torch.uint8))

    def _buffer_names(self):
        return [f"_cat_buffers_{in_key}" for in_key in self.in_keys]

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # (nn.Module's extension point for loading) A stack buffer first takes the loaded one's
        # shape: an env not reset yet has none, and a state restores onto a new env.
        for name in self._buffer_names():
            loaded = state_dict.get(prefix + name)
            if loaded is not None and getattr(self, name).shape != loaded.shape:
                setattr(self, name, torch.empty_like(loaded))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _call(self, next_tensordict, _reset=None):
        for name in self._buffer_names():
            if getattr(self, name).numel() == 0:  # built from the first frames, as CatFrames does
                setattr(self, name, torch.nn.parameter.UninitializedBuffer())
        return super()._call(next_tensordict, _reset=_reset)

    def _reset(self, tensordict, tensordict_reset):
        counts = tensordict_reset.get("step_count", None)
        buffer = getattr(self, self._buffer_names()[0])
        if counts is None or buffer.numel() == 0:
            return super()._reset(tensordict, tensordict_reset)
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        starts = counts.reshape(tensordict_reset.batch_size) == 0
        if reset is not None:
            starts = starts & reset.reshape(tensordict_reset.batch_size)
        if bool(starts.all()):
            return self._call(tensordict_reset, _reset=starts)
        if not bool(starts.any()):  # every stack continues: the loaded ones
            for in_key, out_key in zip(self.in_keys, self.out_keys):
                tensordict_reset.set(out_key, getattr(self, f"_cat_buffers_{in_key}").clone())
            return tensordict_reset
        return self._call(tensordict_reset, _reset=starts)


def image_transforms(size=84, grayscale=True, key="observation"):
    """TorchRL's image preprocessing, uint8 throughout: [H, W, C] to [C, H, W] (`ToTensorImage`
    without scaling), luminance (`GrayScale`), a `size` x `size` resize (`ImageResize`)."""
    keys = [key]
    transforms = [ToTensorImage(from_int=False, dtype=torch.uint8, in_keys=keys)]
    if grayscale:
        transforms.append(GrayScale(in_keys=keys))
    if size is not None:
        transforms.append(ImageResize(size, in_keys=keys))
    return transforms


def build_images(factory, name, transforms, frames=4, max_episode_steps=None, terminal_timeouts=False,
                 default_limit=None):
    """One raw image env from `factory` in an `ImageEnv`, under `transforms` (TorchRL's, applied
    first), then Tonic's stack (`wrap`: `Timeouts`; discrete actions are not rescaled), then the
    last `frames` frames stacked along the channels (`FrameStack`). `default_limit(raw)` is the
    suite's episode length, which `max_episode_steps="default"` takes."""
    raw = factory()
    base = ImageEnv(Workers([raw]), name=name, batched=False, factory=factory,
                    default_max_episode_steps=None if default_limit is None else default_limit(raw))
    env = wrap(TransformedEnv(base, Compose(*transforms)), terminal_timeouts=terminal_timeouts,
               max_episode_steps=max_episode_steps)
    if frames > 1:
        env.append_transform(FrameStack(N=int(frames), dim=-3, in_keys=["observation"]))
    return env
