"""The benchmarks' SAC with its twin critics as a plain list (speed_offpolicy.list_critics)
has the stacked Ensemble's weights, so its speed is that of the same model unstacked."""

import torch
from torch import nn
from torchrl.modules import ValueOperator

from benchmark.speed_offpolicy import sac_list_model
from tonic_trl.agents import sac
from tonic_trl.models.ensemble import Ensemble, StackedLinear


def test_list_critics_equal_the_stacked_ones():
    torch.manual_seed(0)
    stacked = sac.default_model(5, 2)
    state = torch.get_rng_state()
    torch.manual_seed(0)
    listed = sac_list_model(5, 2)
    assert torch.equal(torch.get_rng_state(), state)  # unstacking draws nothing: later samples as stacked
    assert isinstance(stacked.critic.module, Ensemble)
    assert isinstance(listed.critic, nn.ModuleList) and len(listed.critic) == 2
    for critic in listed.critic:
        assert isinstance(critic, ValueOperator)
        assert not any(isinstance(module, (Ensemble, StackedLinear)) for module in critic.modules())
        assert critic.module.encoder.normalizer is listed.observation_normalizer  # shared, not copied
    observation, action = torch.randn(7, 5), torch.rand(7, 2) * 2 - 1
    expected = stacked.critic.module(observation, action)  # [2, 7, 1]
    values = torch.stack([critic.module(observation, action) for critic in listed.critic])
    torch.testing.assert_close(values, expected)
    assert not torch.allclose(values[0], values[1])  # two members, each with its own weights
    assert sum(p.numel() for p in listed.parameters()) == sum(p.numel() for p in stacked.parameters())
