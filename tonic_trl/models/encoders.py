"""Conv encoders for image observations, the encoder of Tonic's encoder -> torso -> head.

Images arrive as uint8 [..., C, H, W] (stacked frames along C, `envs.pixels`), with any leading
batch or time dims. They skip the mean-std normalizer: `ImageEncoder` scales them to [0, 1]
(`scale_pixels`), then runs its conv layers and flattens, so a `models.MLP` torso and a head
follow as for vectors (`models.Network`). In a dict observation that mixes images and vectors
(e.g. DMC pixels with proprioception), `DictImageEncoder` encodes the image keys with their conv
encoders and normalizes the others (a `normalizers.PerKey` of those keys only).

The conv bodies, each named after its paper:
- `nature_convs`: Mnih et al. 2015 (Nature DQN, Methods "Model architecture"): 32 8x8 filters
  stride 4, 64 4x4 stride 2, 64 3x3 stride 1, each with a ReLU; the 512-unit ReLU layer that
  follows in the paper is the torso here (`models.MLP(size, (512,), nn.ReLU)`).
- `drqv2_convs`: Yarats et al. 2021 (DrQ-v2, appendix "Architecture"): 4 layers of 32 3x3
  filters, stride 2 then 1, each with a ReLU; their images are scaled to [-0.5, 0.5]
  (`ImageEncoder(..., offset=-0.5)`).
Weights keep PyTorch's default init, as Tonic's layers do.
"""

import torch
from torch import nn
from torchrl.data import Composite

from tonic_trl.models.networks import _SharesNormalizer


def scale_pixels(image, offset=0.0):
    """uint8 pixels in [0, 255] -> float32 in [offset, 1 + offset]."""
    return image.to(torch.float32) / 255.0 + offset


def image_shape(spec):
    """(C, H, W) of an image observation spec (uint8, rank >= 3), else None."""
    if isinstance(spec, Composite) or spec.dtype != torch.uint8 or len(spec.shape) < 3:
        return None
    return tuple(spec.shape[-3:])


def nature_convs(channels):
    return nn.Sequential(nn.Conv2d(channels, 32, 8, stride=4), nn.ReLU(), nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
                         nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten())


def drqv2_convs(channels):
    layers = [nn.Conv2d(channels, 32, 3, stride=2), nn.ReLU()]
    for _ in range(3):
        layers += [nn.Conv2d(32, 32, 3, stride=1), nn.ReLU()]
    return nn.Sequential(*layers, nn.Flatten())


class ImageEncoder(nn.Module):
    """uint8 images [..., C, H, W] -> features [..., size]: `scale_pixels` (with `offset`), then
    `convs(C)` (a conv body ending in a Flatten, e.g. `nature_convs`); `size` is its output size
    for images of `shape` (C, H, W)."""

    def __init__(self, shape, convs=nature_convs, offset=0.0):
        super().__init__()
        self.shape, self.offset = tuple(shape), float(offset)
        if len(self.shape) != 3:
            raise ValueError(f"an ImageEncoder needs images of shape (C, H, W), not {self.shape}")
        self.convs = convs(self.shape[0])
        with torch.no_grad():
            self.size = int(self.convs(torch.zeros(1, *self.shape)).shape[-1])

    def forward(self, image):
        if tuple(image.shape[-3:]) != self.shape:
            raise ValueError(f"images of shape {tuple(image.shape[-3:])} for an encoder of {self.shape}")
        leading = image.shape[:-3]
        features = self.convs(scale_pixels(image.reshape(-1, *self.shape), self.offset))
        return features.reshape(*leading, self.size)


class DictImageEncoder(_SharesNormalizer):
    """A dict observation: its `images` keys ({key: ImageEncoder}) through their encoders, the
    other `keys` through `normalizer` (a `normalizers.PerKey` of those keys, shared by reference,
    or None), all concatenated in the order of `keys`; `size` is the total."""

    def __init__(self, images, sizes, normalizer=None):
        super().__init__(normalizer, [key for key in sizes if key not in images])
        self.images = nn.ModuleDict(images)
        self.order = tuple(sizes)
        self.size = sum(self.images[key].size if key in self.images else sizes[key] for key in self.order)

    def forward(self, observation):
        vectors = observation if self.normalizer is None else self.normalizer(observation)
        return torch.cat([self.images[key](observation.get(key)) if key in self.images else vectors[key]
                          for key in self.order], -1)


class WithAction(nn.Module):
    """`encoder`'s features with the raw action appended (a critic's input)."""

    def __init__(self, encoder):
        super().__init__()
        self.encoder = encoder
        self.size = encoder.size

    def forward(self, observation, action):
        return torch.cat([self.encoder(observation), action], -1)
