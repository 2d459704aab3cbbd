"""The lean paths of the off-policy update, each against the general path it stands for:
how a loss reads its networks in the fast layer's update scope (`fast.update`: plain
TensorDict modules' flattened modules, a user's TensorDictSequential through a TensorDict)
against `evaluate`, TD errors written only for a replay that reads them, and an Ensemble of
one evaluated as its member without slicing."""

import types

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.modules import MLP, ValueOperator

from tonic_trl import agents, losses, models, normalizers, replays
from tonic_trl.agents import ddpg
from tonic_trl.fast import update as fast_update
from tonic_trl.losses.reading import evaluate, stacked

OBS, ACT, B = 5, 2, 8


def batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": torch.randn(B, OBS, generator=g), "action": torch.rand(B, ACT, generator=g) * 2 - 1,
        "next": {"observation": torch.randn(B, OBS, generator=g), "reward": torch.randn(B, 1, generator=g),
                 "discount": torch.full((B, 1), 0.99)}}, batch_size=[B])


def ours(critics=2):
    torch.manual_seed(0)
    normalizer = normalizers.mean_std(OBS)
    normalizer.record(torch.randn(50, OBS) * 3 + 1)
    normalizer.update()
    return (ddpg.actor(OBS, ACT, normalizer, sizes=(16, 16)),
            ddpg.critics(OBS, ACT, normalizer, critics, sizes=(16, 16)))


def stock(critics=2):
    torch.manual_seed(0)
    actor = TensorDictSequential(
        TensorDictModule(MLP(in_features=OBS, out_features=ACT, num_cells=[16]), ["observation"], ["hidden"]),
        TensorDictModule(nn.Tanh(), ["hidden"], ["action"]))
    return actor, [ValueOperator(MLP(in_features=OBS + ACT, out_features=1, num_cells=[16]),
                                 in_keys=["observation", "action"]) for _ in range(critics)]


def general_critic_outputs(loss, td, action=None, target=False):
    """What critic_outputs computes, by `evaluate` on each critic (the general path)."""
    critics = loss.target_qvalue_network if target else loss.qvalue_network
    outputs = [evaluate(critic, td, "state_action_value", None if action is None else "action", action)
               for critic in critics]
    return torch.cat([output if stacked(critic) else output[None] for critic, output in zip(critics, outputs)])


def in_scope(loss):
    """The fast layer's update scope for an agent with this loss."""
    return fast_update.scope(types.SimpleNamespace(loss=loss, compile=False))


@pytest.mark.parametrize("modules", ["ours", "stock"])
def test_a_loss_reads_its_networks_in_the_fast_scope_as_evaluate_does(modules):
    """Our plain TensorDictModules and a user's ValueOperators are called on their flattened
    module, a user's TensorDictSequential through a TensorDict (the fallback); all equal `evaluate`."""
    actor, critics = ours() if modules == "ours" else stock()
    loss = losses.TD3Loss(actor, critics)
    td = batch()
    with in_scope(loss):
        evaluation = vars(loss)["evaluate"]
        for target in (False, True):
            network = loss.target_actor_network if target else loss.actor_network
            assert torch.equal(loss.action(td, target=target), evaluate(network, td, "action"))
            action = loss.action(td, target=target)
            assert torch.equal(loss.critic_outputs(td, target=target), general_critic_outputs(loss, td, target=target))
            assert torch.equal(loss.critic_outputs(td, action, target=target),
                               general_critic_outputs(loss, td, action, target=target))
        first = loss.critic_outputs(td, loss.action(td), first=True)
        assert torch.equal(first, general_critic_outputs(loss, td, loss.action(td))[:1])
        flattened = {id(network) for network, _, call in evaluation.calls.values() if call is not None}
        assert (id(loss.actor_network) in flattened) == (modules == "ours")
        assert all(id(critic) in flattened for critic in loss.qvalue_network)  # ValueOperators
    assert "evaluate" not in vars(loss)  # the method again after the scope


def test_a_network_put_in_place_of_another_is_read_as_itself():
    actor, critics = ours()
    loss = losses.TD3Loss(actor, critics)
    td = batch()
    with in_scope(loss):
        before = loss.critic_outputs(td, target=True)
        replacement = ddpg.critics(OBS, ACT, None, 2, sizes=(16, 16))
        loss.__dict__["target_qvalue_network"] = nn.ModuleList([replacement])
        after = loss.critic_outputs(td, target=True)
    assert not torch.equal(before, after)
    assert torch.equal(after, replacement.module(td["observation"], td["action"]))


def test_a_missing_entry_is_named_in_the_fast_scope_too():
    actor, critics = ours()
    loss = losses.TD3Loss(actor, critics)
    td = batch().exclude("action")
    with pytest.raises(KeyError, match="reads 'action'"):
        loss.critic_outputs(td)
    with in_scope(loss), pytest.raises(KeyError, match="reads 'action'"):
        loss.critic_outputs(td)


@pytest.mark.parametrize("prioritized", [False, True])
def test_td_errors_are_written_only_for_a_replay_that_reads_them(prioritized):
    sampler = replays.PrioritizedSampler(1000, alpha=0.6, beta=0.4) if prioritized else None
    agent = agents.TD3(replay=replays.Buffer(sampler=sampler))
    agent.initialize(Composite(observation=Unbounded(shape=(OBS,))), Bounded(-1, 1, shape=(ACT,)), seed=0)
    assert agent.replay.prioritized == prioritized and agent.loss.writes_priority == prioritized
    td, results = batch(), {}
    for writes in (False, True):
        agent.loss.writes_priority = writes
        torch.manual_seed(1)
        results[writes] = (copied := td.clone()), agent.loss.critic_loss(copied)["loss_qvalue"]
    (without, plain), (with_priority, written) = results[False], results[True]
    assert "td_error" not in without.keys() and "td_error" in with_priority.keys()
    assert torch.equal(written, plain)
    # |Q - y|, the larger of the twin critics', recomputed from the networks with the same noise.
    torch.manual_seed(1)
    targets = agent.loss.target_values(td)
    errors = (agent.loss.values(agent.loss.critic_outputs(td)) - targets).abs().max(0).values
    assert torch.equal(with_priority["td_error"], errors.detach())


def test_an_ensemble_of_one_evaluates_its_member_as_itself():
    network = models.Network(models.ObservationActionEncoder(None), models.MLP(OBS + ACT, (8,)), models.ValueHead(8))
    ensemble = models.Ensemble([network])
    td = batch()
    whole = ensemble(td["observation"], td["action"])
    action = td["action"].clone().requires_grad_(True)
    with ensemble.member(0):
        member = ensemble(td["observation"], action)
    assert torch.equal(member, whole)
    member.sum().backward()
    assert action.grad is not None and all(parameter.grad is None for parameter in ensemble.parameters())
