"""The modules a `default_model()` returns work as TorchRL modules: called on a TensorDict of
batch [B] by its in_keys, each writes its out_keys; the stacked critics (`models.EnsembleValue`)
write every critic's output as [B, N, K], their module's [N, B, K] with the critics' dim moved.
(The sampling actors, `GaussianActor` and `CategoricalActor`, write only their action.)"""

import pytest
import torch
from tensordict import TensorDict

from tonic_trl import models
from tonic_trl.agents import a2c, d4pg, ddpg, decqn, dqn, mpo, sac, td3, td4

OBS, ACT, B = 5, 2, 7
BUILDERS = {"DDPG": ddpg.default_model, "TD3": td3.default_model, "D4PG": d4pg.default_model,
            "TD4": td4.default_model, "SAC": sac.default_model, "MPO": mpo.default_model,
            "A2C": a2c.default_model, "A2C discrete": lambda o, a: a2c.default_model(o, 3, discrete=True),
            "DQN": lambda o, a: dqn.default_model(o, 3), "DecQN": decqn.default_model}


def batch():
    generator = torch.Generator().manual_seed(0)
    return TensorDict({"observation": torch.randn(B, OBS, generator=generator),
                       "action": torch.rand(B, ACT, generator=generator) * 2 - 1}, batch_size=[B])


@pytest.mark.parametrize("name", list(BUILDERS))
def test_a_default_models_modules_are_called_on_a_tensordict(name):
    torch.manual_seed(0)
    model = BUILDERS[name](OBS, ACT)
    for module in (model.actor, model.critic):
        if module is None:
            continue
        inputs = batch().select(*module.in_keys)
        output = module(inputs.clone())
        for key in ["action"] if isinstance(module, models.SamplingActor) else module.out_keys:
            assert output.get(key).shape[0] == B, (name, key)
        if isinstance(module, models.EnsembleValue):
            (key,) = module.out_keys
            expected = module.module(*(inputs.get(k) for k in module.in_keys))  # [N, B, K]
            assert torch.equal(output.get(key), expected.movedim(0, -2))
            assert output.get(key).shape[:2] == (B, expected.shape[0])
