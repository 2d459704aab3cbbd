"""fast.calls: our networks' flattened calls give the module calls' values bit for bit (and a
broken flattening does not), and every module with hooks (or any module under global hooks,
or of an unknown library) is still called as a module; the acting calls of the actors,
explorations and the trainer's check built on them; a loss in the fast layer's update scope
(`fast.update`) against the loss outside it."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal

from tonic_trl import agents, models, normalizers
from tonic_trl.fast import calls as fast_calls, update as fast_update
from tonic_trl.trainer import _FiniteActions


def _normalizer(size):
    normalizer = normalizers.MeanStd(shape=size)
    normalizer.record(torch.randn(50, size) * 3 + 1)
    normalizer.update()  # statistics away from the identity
    return normalizer


def _networks():
    torch.manual_seed(0)
    normalizer = _normalizer(5)
    return {
        "gaussian": models.Network(models.ObservationEncoder(normalizer), models.MLP(5, (8, 8), nn.Tanh),
                                   models.DetachedScaleGaussianPolicyHead(8, 2)),
        "relu value, no normalizer": models.Network(models.ObservationEncoder(), models.MLP(5, (8, 8), nn.ReLU),
                                                    models.ValueHead(8)),
        "squashed gaussian": models.Network(models.ObservationEncoder(normalizer), models.MLP(5, (8,), nn.ReLU),
                                            models.GaussianPolicyHead(8, 2, loc_activation=None)),
        "clipped normalizer": models.Network(models.ObservationEncoder(normalizers.MeanStd(clip=0.5, shape=5)),
                                             models.MLP(5, (8,), nn.ELU), models.ValueHead(8)),
    }


def _equal(a, b):
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return a.dtype == b.dtype and torch.equal(a, b)


@pytest.mark.parametrize("name", list(_networks()))
@pytest.mark.parametrize("grad", [False, True])
def test_direct_call_equals_module_call(name, grad):
    network = _networks()[name]
    observations = torch.randn(7, 5) * 4
    with torch.set_grad_enabled(grad):
        assert _equal(fast_calls.flattened(network)(observations), network(observations))


def test_a_broken_flattening_is_caught(monkeypatch):
    """The mutation check: a flattened Tanh that is off by one ulp gives other values."""
    network = _networks()["gaussian"]
    observations = torch.randn(7, 5) * 4
    monkeypatch.setattr(fast_calls, "_LEAVES", {**fast_calls._LEAVES, nn.Tanh: lambda module: lambda x: torch.tanh(x).nextafter(
        torch.tensor(2.0))})
    assert not _equal(fast_calls.flattened(network)(observations), network(observations))


def test_a_module_of_another_library_keeps_its_call():
    class Counting(nn.Module):  # a container from outside tonic_trl and torch.nn
        def __init__(self):
            super().__init__()
            self.linear, self.calls = nn.Linear(3, 2), 0

        def forward(self, x):
            self.calls += 1  # state its forward keeps: a copy would lose it
            return self.linear(x)

    Counting.__module__ = "elsewhere"
    module = Counting()
    assert fast_calls.flattened(module) is module
    network = models.Network(models.ObservationEncoder(), module, models.ValueHead(2))
    fast_calls.flattened(network)(torch.randn(4, 3))
    assert module.calls == 1


def test_a_dict_observation_encoder_and_an_action_encoder_give_the_module_calls_values():
    torch.manual_seed(0)
    per_key = normalizers.mean_std({"a": 2, "b": 3})
    dict_network = models.Network(models.ObservationEncoder(per_key), models.MLP(5, (4,), nn.Tanh),
                                  models.ValueHead(4))
    observation = TensorDict({"a": torch.randn(6, 2), "b": torch.randn(6, 3)}, batch_size=[6])
    assert _equal(fast_calls.flattened(dict_network)(observation), dict_network(observation))
    critic = models.Network(models.ObservationActionEncoder(_normalizer(5)), models.MLP(7, (4,), nn.Tanh),
                            models.ValueHead(4))
    inputs = torch.randn(6, 5), torch.randn(6, 2)
    assert _equal(fast_calls.flattened(critic)(*inputs), critic(*inputs))


def _counting_hook(calls):
    def hook(module, inputs, output):
        calls.append(type(module).__name__)
    return hook


@pytest.mark.parametrize("where", ["linear", "tanh", "torso", "head", "head linear", "network", "normalizer"])
def test_a_module_with_a_hook_is_called_as_a_module(where):
    network = _networks()["gaussian"]
    module = {"linear": network.torso[0], "tanh": network.torso[1], "torso": network.torso,
              "head": network.head, "head linear": network.head.loc_layer, "network": network,
              "normalizer": network.encoder.normalizer}[where]
    calls = []
    handle = module.register_forward_hook(_counting_hook(calls))
    observations = torch.randn(3, 5)
    expected = network(observations)
    assert len(calls) == 1
    assert _equal(fast_calls.flattened(network)(observations), expected)
    assert len(calls) == 2  # the hook ran in the direct call too
    handle.remove()
    fast_calls.flattened(network)(observations)
    assert len(calls) == 2  # gone with the hook: that module is called directly again


def test_global_hooks_keep_every_module_call():
    network = _networks()["gaussian"]
    calls = []
    handle = nn.modules.module.register_module_forward_hook(_counting_hook(calls))
    try:
        fast_calls.flattened(network)(torch.randn(3, 5))
    finally:
        handle.remove()
    assert calls.count("Linear") == 3 and calls.count("Tanh") == 2 and "Network" in calls


def test_instance_forward_is_respected():
    network = _networks()["relu value, no normalizer"]
    calls = []
    network.torso[0].forward = lambda x: calls.append(x) or torch.zeros(x.shape[0], 8)
    observations = torch.randn(3, 5)
    assert _equal(fast_calls.flattened(network)(observations), network(observations))
    assert len(calls) == 2  # the instance's forward ran in both calls


def _td(batch=4, size=17):
    return TensorDict({"observation": torch.randn(batch, size) * 2}, batch_size=[batch])


@pytest.mark.parametrize("exploration", [ExplorationType.RANDOM, ExplorationType.DETERMINISTIC])
@pytest.mark.parametrize("agent_class", [agents.PPO, agents.SAC])
def test_actor_rollout_call_equals_the_actor(agent_class, exploration):
    observation_spec = Composite(observation=Unbounded((17,)))
    action_spec = Bounded(-1.0, 1.0, (6,))
    one, two = agent_class(), agent_class()
    one.initialize(observation_spec, action_spec, seed=3)
    two.initialize(observation_spec, action_spec, seed=3)
    actor = two.test_policy  # the actor's sampler (SAC acts through an exploration module around one)
    assert isinstance(actor, models.Sampler)
    rollout_call = fast_calls.acting_call(actor)
    assert rollout_call is not actor
    with set_exploration_type(exploration), torch.inference_mode():
        for _ in range(3):
            inputs = _td()
            expected = one.test_policy(inputs.clone())["action"]
            assert torch.equal(rollout_call(inputs.clone())["action"], expected)
    assert torch.equal(one.test_policy.generator.get_state(), actor.generator.get_state())
    # With gradient, it runs without, as the actor does.
    assert not rollout_call(_td())["action"].requires_grad


def test_actor_with_a_hook_is_its_own_rollout_call():
    agent = agents.PPO()
    agent.initialize(Composite(observation=Unbounded((17,))), Bounded(-1.0, 1.0, (6,)), seed=0)
    agent.policy.register_forward_hook(lambda module, inputs, output: None)
    assert fast_calls.acting_call(agent.policy) is agent.policy


def test_finite_actions_rollout_call_checks_and_falls_back():
    agent = agents.PPO()
    agent.initialize(Composite(observation=Unbounded((17,))), Bounded(-1.0, 1.0, (6,)), seed=0)
    checked = _FiniteActions(agent.policy, "action")
    rollout_call = checked.rollout_call()
    assert rollout_call is not checked
    with torch.inference_mode():
        assert torch.isfinite(rollout_call(_td())["action"]).all()
        with pytest.raises(FloatingPointError, match="non-finite value in 'action'"):
            rollout_call(_td().apply(lambda x: x * float("nan")))
    # A stock TorchRL actor has no rollout_call: the wrapper is called as a module.
    stock = ProbabilisticActor(TensorDictModule(nn.Sequential(nn.Linear(17, 12), NormalParamExtractor()),
                                                in_keys=["observation"], out_keys=["loc", "scale"]),
                               in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal)
    wrapper = _FiniteActions(stock, "action")
    assert wrapper.rollout_call() is wrapper


def _off_policy_networks(number):
    from tonic_trl.agents import ddpg
    torch.manual_seed(0)
    normalizer = _normalizer(5)
    return ddpg.actor(5, 2, normalizer).module, ddpg.critics(5, 2, normalizer, number=number).module


def _gradients(module, output):
    module.zero_grad(set_to_none=True)
    output.square().sum().backward()
    return [parameter.grad.clone() for parameter in module.parameters()]


@pytest.mark.parametrize("number", [1, 2])
def test_off_policy_networks_called_directly_give_the_same_values_and_gradients(number):
    actor, critic = _off_policy_networks(number)
    observations, actions = torch.randn(7, 5) * 4, torch.rand(7, 2) * 2 - 1
    assert _equal(fast_calls.flattened(actor)(observations), actor(observations))
    for a, b in zip(_gradients(actor, fast_calls.flattened(actor)(observations)), _gradients(actor, actor(observations))):
        assert torch.equal(a, b)
    expected = critic(observations, actions)
    assert expected.shape == (number, 7, 1)
    assert _equal(fast_calls.flattened(critic)(observations, actions), expected)
    for a, b in zip(_gradients(critic, fast_calls.flattened(critic)(observations, actions)),
                    _gradients(critic, critic(observations, actions))):
        assert torch.equal(a, b)
    # Member 0 alone, its weights as constants (an actor loss): the same values, no weight gradients.
    actions.requires_grad_(True)
    with critic.member(0):
        value, expected = fast_calls.flattened(critic)(observations, actions), critic(observations, actions)
    assert _equal(value, expected) and value.shape == (1, 7, 1)
    gradients = torch.autograd.grad(value.sum(), [actions, *critic.parameters()], allow_unused=True)
    assert torch.equal(gradients[0], torch.autograd.grad(expected.sum(), actions)[0])
    assert all(gradient is None for gradient in gradients[1:])


def test_a_hook_inside_an_ensemble_is_called():
    _, critic = _off_policy_networks(2)
    calls = []
    critic.network.torso[0].register_forward_hook(_counting_hook(calls))
    observations, actions = torch.randn(3, 5), torch.randn(3, 2)
    assert _equal(fast_calls.flattened(critic)(observations, actions), critic(observations, actions))
    assert calls == ["StackedLinear", "StackedLinear"]


@pytest.mark.parametrize("agent_class", [agents.DDPG, agents.TD3])
def test_a_loss_in_its_direct_scope_equals_the_loss_outside(agent_class):
    from tonic_trl import losses
    agent = agent_class()
    agent.initialize(Composite(observation=Unbounded((5,))), Bounded(-1.0, 1.0, (2,)), seed=0)
    loss = agent.loss
    torch.manual_seed(1)
    batch = TensorDict({"observation": torch.randn(8, 5), "action": torch.rand(8, 2) * 2 - 1,
                        "next": {"observation": torch.randn(8, 5), "reward": torch.randn(8, 1),
                                 "discount": torch.full((8, 1), 0.99)}}, batch_size=[8])

    def evaluate():
        torch.manual_seed(2)  # TD3's target action noise
        values = {**loss.critic_loss(batch.clone()), **loss.actor_loss(batch.clone())}
        total = values["loss_qvalue"] + values["loss_actor"]
        gradients = torch.autograd.grad(total, [p for p in loss.parameters() if p.requires_grad], allow_unused=True)
        return values, gradients

    outside, outside_gradients = evaluate()
    with fast_update.scope(agent):
        assert "evaluate" in vars(loss)  # the fast layer's evaluation
        inside, inside_gradients = evaluate()
    assert "evaluate" not in vars(loss)  # the loss's own method again after it
    assert outside.keys() == inside.keys() and all(torch.equal(outside[key], inside[key]) for key in outside)
    assert all((a is None and b is None) or torch.equal(a, b) for a, b in zip(outside_gradients, inside_gradients))


@pytest.mark.parametrize("agent_class", [agents.DDPG, agents.TD3])
def test_exploration_rollout_call_equals_the_exploration_module(agent_class):
    from tonic_trl import explorations
    observation_spec, action_spec = Composite(observation=Unbounded((17,))), Bounded(-1.0, 1.0, (6,))
    one, two = (agent_class(exploration=explorations.NormalActionNoise(start_steps=4)) for _ in range(2))
    one.initialize(observation_spec, action_spec, seed=3)
    two.initialize(observation_spec, action_spec, seed=3)
    rollout_call = fast_calls.acting_call(two.policy)
    assert rollout_call is not two.policy
    with set_exploration_type(ExplorationType.RANDOM), torch.inference_mode():
        for _ in range(4):  # uniform actions, then the actor's with noise
            inputs = _td()
            assert torch.equal(rollout_call(inputs.clone())["action"], one.policy(inputs.clone())["action"])
    assert one.policy.steps == two.policy.steps == 16
    assert torch.equal(one.policy.generator.get_state(), two.policy.generator.get_state())


def test_an_actor_or_exploration_with_its_own_forward_is_its_own_rollout_call():
    from tonic_trl import explorations
    greedy = models.GreedyActor(nn.Linear(3, 4))
    assert fast_calls.acting_call(greedy) is greedy  # GreedyActor's forward is not DeterministicActor's

    class Shifted(explorations.NormalActionNoise):
        def forward(self, tensordict):
            return super().forward(tensordict)

    agent = agents.DDPG(exploration=Shifted())
    agent.initialize(Composite(observation=Unbounded((17,))), Bounded(-1.0, 1.0, (6,)), seed=0)
    assert fast_calls.acting_call(agent.policy) is agent.policy
    assert fast_calls.acting_call(agent.model.actor) is not agent.model.actor
    agent.model.actor.register_forward_hook(lambda module, inputs, output: None)
    assert fast_calls.acting_call(agent.model.actor) is agent.model.actor


def test_the_update_scope_is_nothing_when_off_compiled_or_without_a_loss():
    from tonic_trl import fast
    agent = agents.DDPG()
    agent.initialize(Composite(observation=Unbounded((5,))), Bounded(-1.0, 1.0, (2,)), seed=0)
    with fast.enabled(False), fast_update.scope(agent):
        assert "evaluate" not in vars(agent.loss)
    agent.compile = True  # (a compiled agent's update: no module calls to skip)
    with fast_update.scope(agent):
        assert "evaluate" not in vars(agent.loss)
    with fast_update.scope(agents.Constant()):  # an agent without a loss
        pass
