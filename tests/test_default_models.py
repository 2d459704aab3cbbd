"""The modules a `default_model()` returns work as TorchRL modules: called on a TensorDict of
batch [B] by its in_keys, each writes its out_keys; the stacked critics (`models.EnsembleValue`)
write every critic's output as [B, N, K], their module's [N, B, K] with the critics' dim moved.
The sampling actors write what TorchRL's ProbabilisticActor writes; the samplers the agents act
with write the action only."""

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
        for key in module.out_keys:
            assert output.get(key).shape[0] == B, (name, key)
        if isinstance(module, models.EnsembleValue):
            (key,) = module.out_keys
            expected = module.module(*(inputs.get(k) for k in module.in_keys))  # [N, B, K]
            assert torch.equal(output.get(key), expected.movedim(0, -2))
            assert output.get(key).shape[:2] == (B, expected.shape[0])


@pytest.mark.parametrize("name", ["SAC", "MPO", "A2C", "A2C discrete"])
def test_a_sampling_actor_writes_what_torchrls_probabilistic_actor_writes(name):
    """The same network under a stock ProbabilisticActor: the same keys and values, the
    log-prob when asked, the same draws from the same global seed."""
    from tensordict.nn import TensorDictModule
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.modules import ProbabilisticActor
    torch.manual_seed(0)
    actor = BUILDERS[name](OBS, ACT).actor
    asked = type(actor)(actor.network, *([] if isinstance(actor, models.CategoricalActor) else [actor.distribution_class]),
                        return_log_prob=True)
    keys = list(actor.parameter_keys)
    stock = ProbabilisticActor(TensorDictModule(actor.network, in_keys=["observation"], out_keys=keys), in_keys=keys,
                               out_keys=["action"], distribution_class=actor.distribution_class, return_log_prob=True)
    for exploration in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with set_exploration_type(exploration):
            torch.manual_seed(1)
            ours = asked(batch().select("observation"))
            torch.manual_seed(1)
            theirs = stock(batch().select("observation"))
        assert set(ours.keys()) == set(theirs.keys()) and {*keys, "action", stock.module[-1].log_prob_key} <= set(ours.keys())
        for key in theirs.keys():
            torch.testing.assert_close(ours.get(key), theirs.get(key), rtol=0, atol=0)
    assert stock.module[-1].log_prob_key not in actor(batch().select("observation")).keys()  # only when asked


@pytest.mark.parametrize("name", ["SAC", "A2C", "A2C discrete"])
def test_a_sampler_writes_its_action_only_drawn_from_its_own_generator(name):
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    torch.manual_seed(0)
    actor = BUILDERS[name](OBS, ACT).actor
    sampler = actor.acting(seed=3)
    assert not isinstance(sampler, models.SamplingActor) and sampler.out_keys == ["action"]
    parameters = actor.network(batch().get("observation"))
    generator = torch.Generator().manual_seed(3)
    if isinstance(actor, models.CategoricalActor):
        probabilities = torch.softmax(parameters, -1)
        expected = torch.multinomial(probabilities, 1, generator=generator)[:, 0]
        deterministic = parameters.argmax(-1)
    else:
        loc, scale = parameters
        expected = loc + scale * torch.randn(loc.shape, generator=generator)
        squash = torch.tanh if actor.distribution_class is models.TanhNormal else (lambda x: x)
        expected, deterministic = squash(expected), squash(loc)
    torch.manual_seed(123)  # the global generator plays no part
    with set_exploration_type(ExplorationType.RANDOM):
        output = sampler(batch().select("observation"))
    assert set(output.keys()) == {"observation", "action"}
    torch.testing.assert_close(output.get("action"), expected, rtol=0, atol=0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(sampler(batch().select("observation")).get("action"), deterministic, rtol=0, atol=0)
    state = sampler.state_dict()
    again = actor.acting(seed=0)
    again.load_state_dict(state)  # the generator is in its state
    with set_exploration_type(ExplorationType.RANDOM):
        first, second = sampler(batch().select("observation")), again(batch().select("observation"))
    torch.testing.assert_close(first.get("action"), second.get("action"), rtol=0, atol=0)
