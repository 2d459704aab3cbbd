"""Tests of SAC and MPO: their losses on tiny batches against straightforward references
(fixed weights, fixed sampling noise), the MPO duals' directions, the agents' wiring, and
end-to-end runs (smoke, determinism, exact resume with alpha and the duals) through
`tonic_trl.train`.
"""

import copy
import math
import os

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torch.distributions import Normal, kl_divergence
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, ValueOperator

from tonic_trl import checkpoint, losses, models
from tonic_trl.agents import MPO, SAC
from tonic_trl.losses.mpo import weights_and_temperature_loss
from tonic_trl.train import main

from helpers import assert_same, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

pytestmark = pytest.mark.usefixtures("in_tmp_path")

OBSERVATION, ACTION, BATCH, SAMPLES = 3, 2, 5, 4


# ---------------------------------------------------------------------------
# Helpers


def actor(seed, loc_activation=torch.tanh):
    torch.manual_seed(seed)
    return models.Network(models.ObservationEncoder(), models.MLP(OBSERVATION, (8, 8), nn.ReLU),
                          models.GaussianPolicyHead(8, ACTION, loc_activation=loc_activation))


def critic(seed):
    torch.manual_seed(seed)
    return models.Network(models.ObservationActionEncoder(), models.MLP(OBSERVATION + ACTION, (8, 8), nn.ReLU),
                          models.ValueHead(8))


def tiny_batch(seed=0):
    generator = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=generator)  # noqa: E731
    discount = torch.tensor([[0.99], [0.0], [0.99 ** 3], [0.99], [0.5]])  # a termination, n-step
    return TensorDict({"observation": randn(BATCH, OBSERVATION), "action": randn(BATCH, ACTION).clamp(-1, 1),
                       "next": {"observation": randn(BATCH, OBSERVATION), "reward": randn(BATCH, 1),
                                "discount": discount}}, batch_size=[BATCH])


def mse(values, targets):
    return ((values - targets) ** 2).mean()


def squashed(loc, scale, noise):
    """Tonic's SquashedMultivariateNormalDiag.rsample_with_log_prob, written out."""
    u = loc + scale * noise
    actions = torch.tanh(u)
    log_prob = Normal(loc, scale).log_prob(u) - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)
    return actions, log_prob.sum(-1)


def specs(observation_size=OBSERVATION, action_size=ACTION):
    return (Composite(observation=Unbounded((1, observation_size)), shape=(1,)),
            Bounded(-1.0, 1.0, (1, action_size)))


# ---------------------------------------------------------------------------
# 1. SAC's loss against a hand computation


def value_operator(network):
    return ValueOperator(network, in_keys=["observation", "action"])


def set_targets(loss, targets):
    with torch.no_grad():
        for target, value in zip(loss.target_qvalue_network.parameters(),
                                 [parameter for network in targets for parameter in network.parameters()]):
            target.copy_(value)


def sac_problem(alpha=0.2):
    """The loss trains `online` and its actor; the references use copies of them."""
    policy = actor(0, loc_activation=nn.Identity())
    online, targets = [critic(1), critic(2)], [critic(3), critic(4)]
    loss = losses.SACLoss(models.GaussianActor(policy, models.TanhNormal), [value_operator(c) for c in online],
                          alpha=alpha)
    set_targets(loss, targets)
    return loss, policy, copy.deepcopy(online), targets


def test_sac_critic_loss_by_hand():
    loss, policy, online, targets = sac_problem()
    batch = tiny_batch()
    torch.manual_seed(5)
    metrics = loss.critic_loss(batch)
    value = metrics["loss_qvalue"]
    torch.manual_seed(5)
    noise = torch.randn(BATCH, ACTION)  # what the actor's distribution drew

    next_observations, observations, actions = batch["next", "observation"], batch["observation"], batch["action"]
    with torch.no_grad():
        next_actions, next_log_prob = squashed(*policy(next_observations), noise)  # the online actor
        next_values = torch.min(targets[0](next_observations, next_actions),
                                targets[1](next_observations, next_actions))
        y = batch["next", "reward"] + batch["next", "discount"] * (next_values - 0.2 * next_log_prob[:, None])
    expected = mse(online[0](observations, actions), y) + mse(online[1](observations, actions), y)
    torch.testing.assert_close(value, expected)
    torch.testing.assert_close(metrics["q1"], online[0](observations, actions).mean())
    torch.testing.assert_close(metrics["q2"], online[1](observations, actions).mean())
    value.backward()
    expected.backward()
    torch.testing.assert_close(loss.qvalue_network[1].module.torso[0].weight.grad, online[1].torso[0].weight.grad)
    assert all(parameter.grad is None for parameter in policy.parameters())


@pytest.mark.parametrize("alpha", [0.2, "auto"])
def test_sac_actor_loss_by_hand(alpha):
    loss, policy, online, _ = sac_problem(alpha)
    reference = copy.deepcopy(policy)
    batch = tiny_batch(1)
    torch.manual_seed(6)
    metrics = loss.actor_loss(batch)
    value = metrics["loss_actor"] + metrics.get("loss_alpha", 0)
    torch.manual_seed(6)
    noise = torch.randn(BATCH, ACTION)

    observations = batch["observation"]
    actions, log_prob = squashed(*reference(observations), noise)
    coefficient = 0.2 if alpha == 0.2 else 1.0  # "auto" starts at 1
    values = torch.min(online[0](observations, actions), online[1](observations, actions))[:, 0]
    expected = (coefficient * log_prob - values).mean()
    torch.testing.assert_close(metrics["loss_actor"], expected)
    value.backward()
    expected.backward()
    for mine, theirs in zip(policy.parameters(), reference.parameters()):
        torch.testing.assert_close(mine.grad, theirs.grad)
    assert all(parameter.grad is None for parameter in loss.qvalue_network.parameters())  # critics frozen
    assert all(parameter.requires_grad for parameter in loss.qvalue_network.parameters())  # and restored
    if alpha == "auto":  # d/d(log alpha) of -mean(log alpha (log pi - |A|))
        torch.testing.assert_close(loss.log_alpha.grad, -(log_prob.detach() - ACTION).mean())
        torch.testing.assert_close(metrics["alpha"], torch.tensor(1.0))
    else:
        assert not loss.log_alpha.requires_grad


def test_sac_soft_update_covers_only_the_critics():
    loss, _, _, _ = sac_problem()
    assert "target_actor_network_params" not in dict(loss.named_children())  # Tonic's target actor is never read
    before = [parameter.clone() for parameter in loss.target_qvalue_network.parameters()]
    loss.update_targets()
    for old, new, online in zip(before, loss.target_qvalue_network.parameters(), loss.qvalue_network.parameters()):
        torch.testing.assert_close(new, 0.995 * old + 0.005 * online)


def test_sac_agent_defaults_and_policies():
    agent = SAC()
    agent.initialize(*specs(), seed=3)
    assert isinstance(agent.loss, losses.SACLoss) and float(agent.loss.alpha) == pytest.approx(0.2)
    assert agent.exploration.start_steps == 20000 and agent.replay.return_steps == 1
    for optimizer in (agent.actor_optimizer, agent.critic_optimizer):
        assert optimizer.param_groups[0]["lr"] == 3e-4
    assert SAC(lr=1e-3).actor_optimizer_fn([nn.Parameter(torch.zeros(1))]).param_groups[0]["lr"] == 1e-3
    assert agent.loss.actor_network is agent.model.actor and agent.loss.qvalue_network[0] is agent.model.critic
    assert isinstance(agent.model.actor, ProbabilisticActor)
    assert agent.loss.actor_network.network.head.loc_activation is None  # the pre-tanh loc is unbounded
    observations = TensorDict(observation=torch.randn(7, OBSERVATION) * 3, batch_size=[7])
    loc, scale = agent.loss.actor_network.network(observations["observation"])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(agent.test_policy(observations.clone())["action"], torch.tanh(loc))
    with set_exploration_type(ExplorationType.RANDOM):
        agent.policy.steps = 20001  # past the warm-up: squashed samples of the policy
        sampled = agent.policy(observations.clone())["action"]
    assert sampled.abs().max() < 1 and not torch.allclose(sampled, torch.tanh(loc))

    auto = SAC(alpha="auto")
    auto.initialize(*specs(), seed=3)
    assert any(parameter is auto.loss.log_alpha for parameter in auto.actor_optimizer.param_groups[0]["params"])
    assert "log_alpha" in auto.state_dict()["loss"]


# ---------------------------------------------------------------------------
# 2. MPO's losses against a straightforward reference


def mpo_problem(**kwargs):
    policy, value = actor(0), critic(1)
    loss = losses.MPOLoss(models.GaussianActor(policy), [value_operator(value)], action_size=ACTION,
                          num_samples=SAMPLES, **kwargs)  # sized duals, set by the tests before a batch
    target_policy = copy.deepcopy(policy)  # what the loss's target copies hold
    with torch.no_grad():  # the online actor moves away from its target
        for parameter in policy.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
    return loss, policy, target_policy, value


def reference_mpo(actions, values, loc, scale, target_loc, target_scale, duals, epsilon=0.1,
                  epsilon_penalty=1e-3, epsilon_mean=1e-3, epsilon_std=1e-6):
    """The MPO actor loss written out per state with torch.distributions ([N, B] values)."""
    temperature, alpha_mean, alpha_std, penalty_temperature = (
        torch.nn.functional.softplus(dual) + 1e-8 for dual in duals)
    samples, batch = values.shape
    out = {"weights": [], "penalty_weights": []}

    def e_step(q, eta, eps):
        weights = torch.stack([torch.exp(q[:, b] / eta) / torch.exp(q[:, b] / eta).sum() for b in range(batch)], 1)
        dual = eta * (eps + torch.stack([torch.log(torch.exp(q[:, b] / eta).sum()) for b in range(batch)]).mean()
                      - math.log(samples))
        return weights.detach(), dual

    out["weights"], temperature_loss = e_step(values, temperature, epsilon)
    costs = -torch.sqrt(((actions - actions.clamp(-1, 1)) ** 2).sum(-1))
    out["penalty_weights"], penalty_loss = e_step(costs, penalty_temperature, epsilon_penalty)
    weights = out["weights"] + out["penalty_weights"]
    fixed_std, fixed_mean = Normal(loc, target_scale), Normal(target_loc, scale)
    target = Normal(target_loc, target_scale)
    out["policy_mean_loss"] = -(weights * fixed_std.log_prob(actions).sum(-1)).sum(0).mean()
    out["policy_std_loss"] = -(weights * fixed_mean.log_prob(actions).sum(-1)).sum(0).mean()
    kl_mean, kl_std = kl_divergence(target, fixed_std).mean(0), kl_divergence(target, fixed_mean).mean(0)
    out["kl_mean"], out["kl_std"] = kl_mean, kl_std
    out["kl_mean_loss"] = (alpha_mean.detach() * kl_mean).sum()
    out["kl_std_loss"] = (alpha_std.detach() * kl_std).sum()
    out["alpha_mean_loss"] = (alpha_mean * (epsilon_mean - kl_mean.detach())).sum()
    out["alpha_std_loss"] = (alpha_std * (epsilon_std - kl_std.detach())).sum()
    out["temperature_loss"] = temperature_loss + penalty_loss
    out["total"] = sum(out[key] for key in ("policy_mean_loss", "policy_std_loss", "kl_mean_loss", "kl_std_loss",
                                            "alpha_mean_loss", "alpha_std_loss", "temperature_loss"))
    return out


def test_mpo_actor_loss_matches_the_reference():
    loss, policy, target_policy, value = mpo_problem()
    with torch.no_grad():  # duals away from their initial values, one below the clamp
        loss.log_temperature.fill_(0.3), loss.log_alpha_mean.copy_(torch.tensor([0.5, -1.0]))
        loss.log_alpha_std.copy_(torch.tensor([-30.0, 2.0])), loss.log_penalty_temperature.fill_(-0.5)
    batch = tiny_batch(2)
    torch.manual_seed(7)
    metrics = loss.actor_loss(batch)
    total = metrics["loss_actor"]
    torch.manual_seed(7)
    noise = torch.randn(SAMPLES, BATCH, ACTION)
    assert loss.log_alpha_std[0] == -18.0  # clamped before use

    observations = batch["observation"]
    reference_policy = copy.deepcopy(policy)
    with torch.no_grad():
        target_loc, target_scale = target_policy(observations)
        actions = target_loc + target_scale * noise
        assert (actions.abs() > 1).any()
        values = torch.stack([value(observations, actions[n])[:, 0] for n in range(SAMPLES)])
    duals = [dual.detach().clone().requires_grad_() for dual in loss.dual_parameters()]
    loc, scale = reference_policy(observations)
    expected = reference_mpo(actions, values, loc, scale, target_loc, target_scale, duals)

    temperature = torch.nn.functional.softplus(loss.log_temperature) + 1e-8
    weights, _ = weights_and_temperature_loss(values, 0.1, temperature)
    torch.testing.assert_close(weights, expected["weights"])
    torch.testing.assert_close(weights.sum(0), torch.ones(BATCH))
    for key in ("policy_mean_loss", "policy_std_loss", "kl_mean_loss", "kl_std_loss", "alpha_mean_loss",
                "alpha_std_loss", "temperature_loss"):
        torch.testing.assert_close(metrics[key], expected[key].detach(), msg=key)
    torch.testing.assert_close(total, expected["total"])
    assert expected["kl_mean"].shape == (ACTION,) and (expected["kl_mean"] > 0).all()
    total.backward()
    expected["total"].backward()
    for mine, theirs in zip(loss.dual_parameters(), duals):  # temperature: through both places
        torch.testing.assert_close(mine.grad, theirs.grad)
    for mine, theirs in zip(policy.parameters(), reference_policy.parameters()):
        torch.testing.assert_close(mine.grad, theirs.grad)
    assert all(parameter.grad is None for parameter in loss.qvalue_network.parameters())


def test_mpo_without_per_dim_constraining_sums_the_kl_over_dims():
    loss, policy, target_policy, _ = mpo_problem(per_dim_constraining=False)
    assert loss.log_alpha_mean.shape == (1,)
    batch = tiny_batch(5)
    metrics = loss.actor_loss(batch)
    with torch.no_grad():
        loc, scale = policy(batch["observation"])
        target_loc, target_scale = target_policy(batch["observation"])
        kl = kl_divergence(Normal(target_loc, target_scale), Normal(loc, target_scale)).sum(-1).mean()
        alpha = torch.nn.functional.softplus(loss.log_alpha_mean) + 1e-8
    torch.testing.assert_close(metrics["kl_mean_loss"], (alpha * kl).sum())


def test_mpo_penalty_weights_favour_actions_inside_the_bounds():
    actions = torch.tensor([[[0.5]], [[1.5]], [[3.0]]])  # [N=3, B=1, A=1]
    costs = -torch.linalg.vector_norm(actions - actions.clamp(-1, 1), dim=-1)
    weights, _ = weights_and_temperature_loss(costs, 1e-3, torch.tensor(0.5))
    expected = torch.softmax(torch.tensor([0.0, -1.0, -4.0]), 0)
    torch.testing.assert_close(weights[:, 0], expected)


def test_expected_sarsa_critic_loss():
    loss, policy, target_policy, value = mpo_problem()
    batch = tiny_batch(3)
    torch.manual_seed(8)
    metrics = loss.critic_loss(batch)
    result = metrics["loss_qvalue"]
    torch.manual_seed(8)
    noise = torch.randn(SAMPLES, BATCH, ACTION)
    next_observations = batch["next", "observation"]
    with torch.no_grad():
        loc, scale = target_policy(next_observations)  # the target actor, not the online one
        next_values = torch.stack([value(next_observations, loc + scale * noise[n]) for n in range(SAMPLES)]).mean(0)
        y = batch["next", "reward"] + batch["next", "discount"] * next_values
    torch.testing.assert_close(result, mse(value(batch["observation"], batch["action"]), y))
    assert set(metrics) == {"loss_qvalue", "q"}


def dual_step(loss, batch, dual):
    optimizer = torch.optim.Adam(loss.dual_parameters(), lr=1e-2)
    before = loss.dual(dual).detach().clone()
    total = loss.actor_loss(batch)["loss_actor"]
    optimizer.zero_grad()
    total.backward()
    optimizer.step()
    return loss.dual(dual).detach() - before  # per element


def test_mpo_duals_move_in_the_right_direction(monkeypatch):
    batch = tiny_batch(4)
    loss, _, _, _ = mpo_problem()  # the online actor is far from its target: KL >> epsilon_mean
    assert (dual_step(loss, batch, loss.log_alpha_mean) > 0).all()
    assert (dual_step(loss, batch, loss.log_alpha_std) > 0).all()
    loss, _, _, _ = mpo_problem(epsilon_mean=1e3, epsilon_std=1e3)  # constraints loose: alphas shrink
    assert (dual_step(loss, batch, loss.log_alpha_mean) < 0).all()
    assert (dual_step(loss, batch, loss.log_alpha_std) < 0).all()
    # Temperature: peaked weights (KL(w || uniform) > epsilon) call for a higher temperature...
    loss, _, _, _ = mpo_problem(action_penalization=False)
    with torch.no_grad():
        loss.log_temperature.fill_(-3.0)
        loss.target_qvalue_network[0].module.head.linear.weight.mul_(100)  # widely spread Q values
    assert dual_step(loss, batch, loss.log_temperature) > 0
    # ...and equal Q values (uniform weights, KL = 0 < epsilon) for a lower one.
    loss, _, _, _ = mpo_problem()
    with torch.no_grad():
        loss.target_qvalue_network[0].module.head.linear.weight.zero_()
    assert dual_step(loss, batch, loss.log_temperature) < 0
    # The penalty temperature: in-bounds samples only (costs all 0) lower it.
    loss, _, _, _ = mpo_problem()
    # every sample at its (tanh) mean
    monkeypatch.setattr(torch, "randn", lambda shape, **options: torch.zeros(shape, **options))
    assert dual_step(loss, batch, loss.log_penalty_temperature) < 0


def test_mpo_agent_defaults():
    agent = MPO(actor_optimizer=lambda parameters: torch.optim.Adam(parameters, lr=1e-3))
    agent.initialize(*specs(), seed=0)
    assert agent.actor_optimizer.param_groups[0]["lr"] == 1e-3
    assert agent.dual_optimizer.param_groups[0]["lr"] == 1e-2  # Tonic's bug would give 1e-3
    assert agent.critic_optimizer.param_groups[0]["lr"] == 3e-4
    assert agent.replay.return_steps == 5 and agent.loss.num_samples == 20
    assert agent.loss.log_alpha_mean.shape == (ACTION,)
    with torch.no_grad():
        assert agent.loss.dual(agent.loss.log_alpha_std).tolist() == pytest.approx([10.0000454] * ACTION)
        assert float(agent.loss.dual(agent.loss.log_temperature)) == pytest.approx(math.log1p(math.e))
        assert agent.loss.dual(agent.loss.log_alpha_mean).tolist() == pytest.approx([math.log1p(math.e)] * ACTION)
    observations = TensorDict(observation=torch.randn(6, OBSERVATION), batch_size=[6])
    loc, _ = agent.loss.actor_network.network(observations["observation"])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(agent.test_policy(observations.clone())["action"], loc)
    with set_exploration_type(ExplorationType.RANDOM):  # samples from step 0, unclipped
        assert not torch.allclose(agent.policy(observations.clone())["action"], loc)
    state = agent.state_dict()
    assert {"log_temperature", "log_alpha_mean", "log_alpha_std", "log_penalty_temperature"} <= set(state["loss"])
    assert "dual_optimizer" in state


# ---------------------------------------------------------------------------
# 3. End to end through `python -m tonic_trl.train`

# 5 batches per phase: the duals move, and the claims (same log, exact resume) hold at any count.
SAC_AUTO = ("tonic_trl.agents.SAC(alpha='auto', replay=tonic_trl.replays.Buffer(steps_before_batches=200, "
            "batch_size=32, batch_iterations=5), exploration=tonic_trl.explorations.NoActionNoise(start_steps=200))")
SMALL_MPO = ("tonic_trl.agents.MPO(replay=tonic_trl.replays.Buffer(return_steps=5, steps_before_batches=200, "
             "batch_size=32, batch_iterations=5))")


def run_argv(agent, name, steps=600, seed=0):
    return ["--agent", agent, "--environment", "tonic_trl.envs.Gym('Pendulum-v1')", "--seed", str(seed),
            "--name", name, "--trainer", f"tonic_trl.Trainer(steps={steps}, epoch_steps=300, save_steps=300, "
            "test_episodes=1, show_progress=False)"]


@pytest.mark.parametrize("agent,duals", [(SAC_AUTO, {"log_alpha"}),
                                         (SMALL_MPO, {"log_temperature", "log_alpha_mean", "log_alpha_std",
                                                      "log_penalty_temperature"})])
def test_smoke_same_seed_same_log_and_exact_resume(agent, duals):
    assert main(run_argv(agent, "full")) == 0
    assert main(run_argv(agent, "part", steps=300)) == 0  # a second run with the same seed, to step 300
    part = os.path.join("Pendulum-v1", "part", "0")
    trainer = "tonic_trl.Trainer(steps=600, epoch_steps=300, save_steps=300, test_episodes=1, show_progress=False)"
    assert main(["--path", part, "--trainer", trainer]) == 0

    full = without_time(read_log(os.path.join("Pendulum-v1", "full", "0")))
    assert [float(row["train/steps"]) for row in full] == [300, 600]
    assert all(math.isfinite(float(value)) for row in full for value in row.values() if value)
    assert ("actor/alpha" if "SAC" in agent else "actor/temperature") in full[-1]
    assert without_time(read_log(part)) == full  # the same log up to 300, and an exact resume after it
    final = [checkpoint.load(checkpoint.path_for(os.path.join("Pendulum-v1", name, "0"), 600))["agent"]
             for name in ("full", "part")]
    assert_same(final[0], final[1], "agent")
    start = checkpoint.load(checkpoint.path_for(part, 300))["agent"]["loss"]
    assert duals <= set(start) and any(not torch.equal(start[key], final[1]["loss"][key]) for key in duals)
