"""Conv encoders: output sizes from the conv arithmetic by hand, uint8 scaling, gradients."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from tonic_trl import models, normalizers
from tonic_trl.models.encoders import (DictImageEncoder, ImageEncoder, WithAction, drqv2_convs, image_shape,
                                       nature_convs, scale_pixels)


def out(size, kernel, stride):
    return (size - kernel) // stride + 1


def nature_size(side):
    return 64 * out(out(out(side, 8, 4), 4, 2), 3, 1) ** 2


def drqv2_size(side):
    side = out(side, 3, 2)
    for _ in range(3):
        side = out(side, 3, 1)
    return 32 * side ** 2


@pytest.mark.parametrize("side", [64, 84])
@pytest.mark.parametrize("convs, by_hand, offset", [(nature_convs, nature_size, 0.0), (drqv2_convs, drqv2_size, -0.5)])
def test_output_shapes_with_leading_dims(side, convs, by_hand, offset):
    encoder = ImageEncoder((4, side, side), convs, offset=offset)
    assert encoder.size == by_hand(side)  # 3136 / 1024 (Nature), 39200 / 20000 (DrQ-v2)
    images = torch.randint(0, 256, (2, 3, 4, side, side), dtype=torch.uint8)
    features = encoder(images)
    assert features.shape == (2, 3, by_hand(side)) and features.dtype == torch.float32
    one = encoder(images[1, 2])
    torch.testing.assert_close(one, features[1, 2])


def test_pixels_are_scaled_to_the_unit_interval_before_the_convs():
    images = torch.tensor([0, 51, 255], dtype=torch.uint8)
    torch.testing.assert_close(scale_pixels(images), torch.tensor([0.0, 0.2, 1.0]))
    torch.testing.assert_close(scale_pixels(images, -0.5), torch.tensor([-0.5, -0.3, 0.5]))
    seen = []
    encoder = ImageEncoder((1, 8, 8), lambda channels: nn.Sequential(nn.Identity(), nn.Flatten()))
    encoder.convs[0].register_forward_hook(lambda module, inputs, output: seen.append(inputs[0]))
    image = torch.full((1, 8, 8), 255, dtype=torch.uint8)
    image[0, 0, 0] = 0
    features = encoder(image)
    assert seen[0].min() == 0.0 and seen[0].max() == 1.0 and features.shape == (64,)


def test_gradients_reach_the_conv_layers_through_a_q_network():
    encoder = ImageEncoder((4, 84, 84))
    network = models.Network(encoder, models.MLP(encoder.size, (512,), nn.ReLU), models.QValueHead(512, (6,)))
    values = network(torch.randint(0, 256, (5, 4, 84, 84), dtype=torch.uint8))
    assert values.shape == (5, 6)
    values.square().mean().backward()
    for layer in (encoder.convs[0], encoder.convs[2], encoder.convs[4]):
        assert layer.weight.grad is not None and layer.weight.grad.abs().sum() > 0


def test_a_dict_observation_encodes_images_and_normalizes_only_the_vectors():
    sizes = {"pixels": (3, 64, 64), "position": 2}
    normalizer = normalizers.PerKey({"position": normalizers.MeanStd(shape=2)})
    normalizer.get_submodule("position").record(torch.tensor([[1.0, 2.0], [3.0, 6.0]]))
    normalizer.update()
    images = ImageEncoder(sizes["pixels"], drqv2_convs, offset=-0.5)
    encoder = DictImageEncoder({"pixels": images}, sizes, normalizer)
    observation = TensorDict({"pixels": torch.randint(0, 256, (2, 3, 64, 64), dtype=torch.uint8),
                              "position": torch.tensor([[2.0, 4.0], [0.0, 0.0]])}, [2])
    features = encoder(observation)
    mean, std = torch.tensor([2.0, 4.0]), torch.tensor([1.0, 2.0])
    by_hand = torch.cat([images(observation["pixels"]), (observation["position"] - mean) / std], -1)
    torch.testing.assert_close(features, by_hand)
    assert encoder.size == drqv2_size(64) + 2
    critic_input = WithAction(encoder)(observation, torch.ones(2, 3))
    assert critic_input.shape == (2, encoder.size + 3)
    normalizer.record(observation)  # a PerKey records only its own keys: the images are never recorded
    assert set(dict(normalizer.named_buffers())) == {f"position.{name}" for name in (
        "mean", "std", "mean_square", "count", "new_sum", "new_sum_square", "new_count")}


def test_image_shape_and_wrong_shapes():
    from torchrl.data import Bounded, Unbounded
    assert image_shape(Bounded(0, 255, (4, 84, 84), dtype=torch.uint8)) == (4, 84, 84)
    assert image_shape(Unbounded((4, 84, 84))) is None and image_shape(Unbounded((3,))) is None
    encoder = ImageEncoder((4, 84, 84))
    with pytest.raises(ValueError, match=r"images of shape \(4, 64, 64\) for an encoder of \(4, 84, 84\)"):
        encoder(torch.zeros(4, 64, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="needs images of shape"):
        ImageEncoder((84, 84))
