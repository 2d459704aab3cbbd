"""Tests of the on-policy agents (A2C, PPO, TRPO) and their parts: Segment returns against
Tonic's recursion, the observation normalizer in use, the PPO KL early stop, the TRPO
step, and end-to-end runs (smoke, determinism, exact resume) through `tonic_trl.train`.
"""

import os

import numpy as np
import pytest
from torchrl.modules import ProbabilisticActor, ValueOperator
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

import tonic_trl
from tonic_trl import checkpoint, losses, optimizers
from tonic_trl.agents import A2C, PPO, TRPO
from tonic_trl.envs import Gym, distribute
from tonic_trl.replays import Segment
from tonic_trl.train import main

from helpers import HostReads, assert_same, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

pytestmark = pytest.mark.usefixtures("in_tmp_path")

DISCOUNT, TRACE_DECAY = 0.99, 0.97
PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"


# ---------------------------------------------------------------------------
# Helpers


def tonic_lambda_returns(values, next_values, rewards, resets, terminations):
    """Tonic's recursion, written out per worker and step in float64 ([W, T] arrays)."""
    workers, steps = rewards.shape
    returns = np.zeros((workers, steps))
    for worker in range(workers):
        following = next_values[worker, -1]
        for t in reversed(range(steps)):
            bootstrap = (1 - TRACE_DECAY) * next_values[worker, t] + TRACE_DECAY * following
            if resets[worker, t]:
                bootstrap = next_values[worker, t]
            if terminations[worker, t]:
                bootstrap = 0.0
            returns[worker, t] = following = rewards[worker, t] + DISCOUNT * bootstrap
    return returns


def crafted_segment(workers=2, steps=9, seed=0):
    """Rewards, flags and values of a segment in which worker 0 times out at t=3 and worker 1
    terminates at t=5 (and times out at t=7); inside episodes V(s'_t) = V(s_{t+1}), as a
    critic gives, while at a reset V(s'_t) is the value of the true final observation."""
    generator = torch.Generator().manual_seed(seed)
    rewards = torch.randn(workers, steps, 1, generator=generator)
    values = torch.randn(workers, steps + 1, 1, generator=generator)
    truncated = torch.zeros(workers, steps, 1, dtype=torch.bool)
    terminated = torch.zeros_like(truncated)
    truncated[0, 3], terminated[1, 5], truncated[1, 7] = True, True, True
    done = truncated | terminated
    next_values = values[:, 1:].clone()
    next_values[done] = torch.randn(int(done.sum()), generator=generator) + 5
    batch = TensorDict({"next": {"reward": rewards, "done": done, "terminated": terminated,
                                 "truncated": truncated}}, batch_size=[workers, steps])
    return batch, values[:, :-1].clone(), next_values


def specs(observation_size=3, action_size=2, workers=2):
    observation = Composite(observation=Unbounded((workers, observation_size)), shape=(workers,))
    return observation, Bounded(-1.0, 1.0, (workers, action_size))


def collected_batch(agent, workers=2, steps=64, observation_size=3, seed=0):
    """A batch shaped like the collector's, with actions and log-probs from agent.policy."""
    generator = torch.Generator().manual_seed(seed)
    observations = 3 * torch.randn(workers, steps + 1, observation_size, generator=generator) + 2
    batch = TensorDict(observation=observations[:, :-1].clone(), batch_size=[workers, steps])
    with set_exploration_type(ExplorationType.RANDOM):
        agent.policy(batch)
    truncated = torch.zeros(workers, steps, 1, dtype=torch.bool)
    terminated = torch.zeros_like(truncated)
    truncated[0, steps // 3], terminated[-1, steps // 2] = True, True
    batch.set("next", TensorDict(
        observation=observations[:, 1:], reward=torch.randn(workers, steps, 1, generator=generator),
        done=truncated | terminated, terminated=terminated, truncated=truncated, batch_size=[workers, steps]))
    return batch


def initialized(agent, observation_size=3, action_size=2, workers=2, seed=0):
    agent.initialize(*specs(observation_size, action_size, workers), seed=seed)
    return agent


def run_argv(agent, steps=2000, save_steps=1000, seed=0, name=None, size=500, epoch_steps=1000, **flags):
    arguments = ["--agent", f"tonic_trl.agents.{agent}(replay=tonic_trl.replays.Segment(size={size}))",
                 "--environment", PENDULUM, "--seed", str(seed), "--trainer",
                 f"tonic_trl.Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps={save_steps}, "
                 "test_episodes=1, show_progress=False)"]
    if name:
        arguments += ["--name", name]
    for flag, value in flags.items():
        arguments += [f"--{flag}", str(value)]
    return arguments


# ---------------------------------------------------------------------------
# 1. Segment: lambda-returns and advantages


def test_segment_returns_match_tonic_recursion():
    batch, values, next_values = crafted_segment()
    segment = Segment(size=9)
    segment.initialize(0)
    segment.store(batch)
    segment.compute_returns(values, next_values)

    expected = tonic_lambda_returns(
        values[..., 0].double().numpy(), next_values[..., 0].double().numpy(),
        batch.get(("next", "reward"))[..., 0].double().numpy(),
        batch.get(("next", "done"))[..., 0].numpy(), batch.get(("next", "terminated"))[..., 0].numpy())
    returns = batch.get("value_target")[..., 0].double().numpy()
    np.testing.assert_allclose(returns, expected, rtol=1e-5, atol=1e-5)
    raw = expected - values[..., 0].double().numpy()
    standardized = (raw - raw.mean()) / raw.std()  # over the whole segment, numpy's std (ddof 0)
    np.testing.assert_allclose(batch.get("advantage")[..., 0].double().numpy(), standardized, atol=1e-5)
    assert torch.equal(batch.get("state_value"), values)


def test_segment_bootstraps_timeouts_but_not_terminations():
    batch, values, next_values = crafted_segment()

    def returns(next_values):
        segment = Segment(size=9)
        segment.store(batch.clone())
        segment.compute_returns(values, next_values)
        return segment.batch.get("value_target")[..., 0]

    base = returns(next_values)
    changed = next_values.clone()
    changed[0, 3] += 10  # the timeout's final observation: its value flows back through the episode
    delta = returns(changed) - base
    assert torch.allclose(delta[0, 3], torch.tensor(10 * DISCOUNT))
    assert torch.allclose(delta[0, 2], torch.tensor(10 * DISCOUNT ** 2 * TRACE_DECAY))
    assert torch.all(delta[0, 4:] == 0) and torch.all(delta[1] == 0)  # nothing crosses the reset
    changed = next_values.clone()
    changed[1, 5] += 10  # the termination's: ignored
    assert torch.equal(returns(changed), base)


def test_segment_unbatched_and_zero_std():
    batch, values, next_values = crafted_segment()
    batch, values, next_values = batch[1:], values[1:], next_values[1:]  # the worker that terminates
    segment = Segment(size=9)
    segment.store(batch[0])  # an unbatched env's [T] segment
    segment.compute_returns(values[0], next_values[0])
    expected = tonic_lambda_returns(
        values[..., 0].double().numpy(), next_values[..., 0].double().numpy(),
        batch.get(("next", "reward"))[..., 0].double().numpy(),
        batch.get(("next", "done"))[..., 0].numpy(), batch.get(("next", "terminated"))[..., 0].numpy())
    np.testing.assert_allclose(segment.batch.get("value_target")[:, 0].numpy(), expected[0], atol=1e-5)

    # Equal advantages have std 0: left as they are (Tonic skips the standardization).
    flat = TensorDict({"next": {"reward": torch.ones(4, 1), "done": torch.ones(4, 1, dtype=torch.bool),
                                "terminated": torch.ones(4, 1, dtype=torch.bool)}}, batch_size=[4])
    segment.store(flat)
    segment.compute_returns(torch.zeros(4, 1), torch.zeros(4, 1))
    assert torch.equal(segment.batch.get("advantage"), torch.ones(4, 1))


def test_segment_batches():
    batch = TensorDict(x=torch.arange(12.0).reshape(2, 6, 1), batch_size=[2, 6])
    full = Segment(size=6, batch_iterations=3)
    full.store(batch)
    batches = list(full.get("x"))
    assert len(batches) == 3 and all(b.batch_size == (12,) for b in batches)
    minibatches = Segment(size=6, batch_iterations=2, batch_size=5)
    minibatches.initialize(0)
    minibatches.store(batch)
    sizes = [b.numel() for b in minibatches.get("x")]
    assert sizes == [5, 5, 2, 5, 5, 2]
    epoch = torch.cat([b.get("x") for b in list(minibatches.get("x"))[:3]])
    assert sorted(epoch[:, 0].tolist()) == list(range(12))  # every sample once per epoch
    state = minibatches.state_dict()
    first = [b.get("x") for b in minibatches.get("x")]
    minibatches.load_state_dict(state)
    assert all(torch.equal(a, b.get("x")) for a, b in zip(first, minibatches.get("x")))


# ---------------------------------------------------------------------------
# 2. The agents' update on crafted batches


def test_default_model_and_policy():
    agent = initialized(A2C())
    model = agent.model
    actor, critic = model.actor.network, model.critic.module
    assert isinstance(model.actor, ProbabilisticActor) and isinstance(model.critic, ValueOperator)
    assert actor.encoder.normalizer is critic.encoder.normalizer is model.observation_normalizer
    assert [type(layer) for layer in actor.torso] == [torch.nn.Linear, torch.nn.Tanh] * 2
    assert actor.torso[0].out_features == actor.torso[2].out_features == 64
    observations = torch.randn(5, 3)
    loc, scale = actor(observations)
    assert torch.allclose(scale, torch.full((5, 2), 0.6931472))  # softplus(0)
    batch = TensorDict(observation=observations, batch_size=[5])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(agent.policy(batch.clone()).get("action"), loc.detach())
    with set_exploration_type(ExplorationType.RANDOM):
        sampled = agent.policy(batch.clone())
        again = agent.policy(batch.clone())
    assert set(sampled.keys()) == {"observation", "action"}
    assert not torch.equal(sampled.get("action"), again.get("action"))
    noise = (sampled.get("action") - loc) / scale
    assert noise.abs().max() < 5 and 0.5 < noise.std() < 1.5
    # Same seed, same weights and noise; the policy's generator is saved with it.
    other = initialized(A2C())
    assert torch.equal(other.model.actor.network.torso[0].weight, actor.torso[0].weight)
    state = agent.policy.state_dict()
    with set_exploration_type(ExplorationType.RANDOM):
        first = agent.policy(batch.clone()).get("action")
        agent.policy.load_state_dict(state)
        assert torch.equal(agent.policy(batch.clone()).get("action"), first)
    assert agent.test_exploration == ExplorationType.RANDOM
    assert agent.steps_between_updates == 4096 and agent.replay.batch_iterations == 80


@pytest.mark.parametrize("agent_class", [A2C, PPO, TRPO])
def test_update_uses_pre_update_critic_and_normalizer(agent_class):
    agent = initialized(agent_class(replay=Segment(size=64)))
    batch = collected_batch(agent)
    normalizer = agent.model.observation_normalizer
    assert torch.equal(normalizer.std, torch.ones(3))  # the first segment: identity
    with torch.no_grad():
        expected = agent.model.critic.module(batch.get("observation"))
        loc, scale = agent.model.actor.network(batch.get("observation"))
        log_prob = torch.distributions.Normal(loc, scale).log_prob(batch.get("action")).sum(-1)
    weights = agent.model.critic.module.torso[0].weight.detach().clone()
    metrics = agent.update(batch, 128)
    # Values and acting-time log-probs (and TRPO's loc / scale) come from the networks before any step.
    assert torch.equal(batch.get("state_value"), expected)
    assert torch.equal(batch.get("action_log_prob"), log_prob) and batch.get("action_log_prob").shape == (2, 64)
    if agent_class is TRPO:
        assert torch.equal(batch.get("loc"), loc) and torch.equal(batch.get("scale"), scale)
    else:  # only the entries its loss reads
        assert "loc" not in batch.keys()
    assert not torch.equal(weights, agent.model.critic.module.torso[0].weight)
    observations = batch.get("observation").reshape(-1, 3).double()
    assert torch.allclose(normalizer.mean.double(), observations.mean(0), atol=1e-5)  # updated at the end
    assert metrics["critic/iterations"] == 80 and metrics["critic/loss"].shape == (80,)
    assert all(torch.isfinite(torch.as_tensor(value)).all() for value in metrics.values())
    expected = {"A2C": {"actor/loss", "actor/kl", "actor/entropy", "actor/std"},
                "PPO": {"actor/loss", "actor/kl", "actor/entropy", "actor/std", "actor/clip_fraction",
                        "actor/stop", "actor/iterations"},
                "TRPO": {"actor/loss", "actor/kl", "actor/backtrack_steps"}}[agent_class.__name__]
    assert set(metrics) == expected | {"critic/loss", "critic/v", "critic/iterations"}


def test_normalizer_statistics_frozen_between_updates_and_saved_with_counts(tmp_path):
    """Through the real collector: the normalizer holds numpy's mean/std of exactly the
    acted-on observations, only changes at the end of update(), and resumes with its counts."""
    env = distribute(lambda: Gym("Pendulum-v1"), 1, 2)
    env.set_seed(0)
    agent = PPO(replay=Segment(size=150))
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    normalizer = agent.model.observation_normalizer
    trainer = tonic_trl.Trainer(steps=900, epoch_steps=10 ** 9, save_steps=10 ** 9, test_episodes=0)
    trainer.initialize(agent, env, None, None, path=str(tmp_path / "run"))
    observations, during, after = [], [], []

    def after_collect(trainer, batch):
        observations.append(batch.get("observation").reshape(-1, 3).double().numpy())
        during.append((normalizer.mean.clone(), normalizer.std.clone()))

    def after_update(trainer, metrics):
        after.append((normalizer.mean.clone(), normalizer.std.clone()))

    trainer.register_hook("after_collect", after_collect)
    trainer.register_hook("after_update", after_update)
    trainer.run()
    env.close()
    assert len(observations) == 3 and observations[0].shape == (300, 3)
    assert torch.equal(during[0][0], torch.zeros(3)) and torch.equal(during[0][1], torch.ones(3))
    for index in (1, 2):  # collection ran with the statistics of the previous update, unchanged
        assert all(torch.equal(a, b) for a, b in zip(during[index], after[index - 1]))
    every = np.concatenate(observations)
    np.testing.assert_allclose(normalizer.mean.numpy(), every.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(normalizer.std.numpy(), np.maximum(every.std(0), 1e-2), rtol=1e-5)
    assert normalizer.count.item() == 900

    # Saved and loaded with the agent (counts included): both continue identically.
    state = torch.load(checkpoint.path_for(str(tmp_path / "run"), 900), weights_only=True)["agent"]
    other = PPO(replay=Segment(size=150))
    other.initialize(env.observation_spec, env.action_spec, seed=5)
    other.load_state_dict(state)
    loaded = other.model.observation_normalizer
    for name in ("mean", "std", "count", "mean_square"):
        assert torch.equal(getattr(loaded, name), getattr(normalizer, name)), name
    assert loaded is other.model.actor.network.encoder.normalizer is other.model.critic.module.encoder.normalizer
    new = torch.randn(40, 3, dtype=torch.float64) * 4
    for each in (normalizer, loaded):
        each.record(new)
        each.update()
    every = np.concatenate([every, new.numpy()])
    assert torch.equal(loaded.mean, normalizer.mean) and loaded.count.item() == 940
    np.testing.assert_allclose(loaded.mean.numpy(), every.mean(0), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("shape", [(5, 3), "expanded"])
def test_normal_log_prob_and_entropy_are_torchs(shape):
    """models.Normal's log_prob and entropy give torch's Normal's values and gradients bit for
    bit, whichever is called first; its deterministic sample is the mean."""
    generator = torch.Generator().manual_seed(0)
    loc_values, actions = torch.randn(5, 3, generator=generator), torch.randn(5, 3, generator=generator)
    scale_values = torch.rand(5, 3, generator=generator) + 0.1
    torchs = lambda loc, scale: torch.distributions.Normal(loc, scale, validate_args=False)  # noqa: E731

    def results(distribution_class, order):
        loc = loc_values.clone().requires_grad_()
        raw = (scale_values[0].clone() if shape == "expanded" else scale_values.clone()).requires_grad_()
        policy = distribution_class(loc, raw.expand(5, 3) if shape == "expanded" else raw)
        outputs = {}
        for name in order:
            if name == "metric":
                with torch.no_grad():
                    outputs[name] = policy.entropy()
            else:
                outputs[name] = getattr(policy, name)(*([actions] if name == "log_prob" else []))
        total = sum(value.sum() for name, value in outputs.items() if name != "metric")
        total.backward()
        return [outputs[name] for name in order] + [loc.grad, raw.grad]

    for order in (("log_prob", "entropy"), ("entropy", "log_prob"), ("log_prob", "metric")):
        for mine, theirs in zip(results(tonic_trl.models.Normal, order), results(torchs, order)):
            assert torch.equal(mine, theirs)
    assert torch.equal(tonic_trl.models.Normal(loc_values, scale_values).deterministic_sample, loc_values)


def test_a_rollouts_call_computes_the_heads_scale_once_and_the_next_call_sees_new_weights():
    """The fast layer's acting call of PPO's policy computes the state-independent scale once
    per rollout: it equals the module's call, and the call built after an optimizer step (or a
    load_state_dict) sees the new log_scale; the readable head computes it at every call."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from tonic_trl.fast import calls as fast_calls
    agent = initialized(tonic_trl.agents.PPO())
    policy, head = agent.test_policy, agent.model.actor.network.head
    observations = TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5])

    def acted(call):
        with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
            policy.reseed(0)
            return call(observations.clone()).get("action")

    for change in (lambda: None, lambda: head.log_scale.data.fill_(-3.0),
                   lambda: head.load_state_dict({**head.state_dict(), "log_scale": torch.tensor([0.5, -1.0])})):
        change()
        call = fast_calls.acting_call(policy)
        assert call is not policy
        assert torch.equal(acted(call), acted(policy))
    head.log_scale.data.fill_(0.25)  # within a rollout the call keeps the scale it was built with
    assert not torch.equal(acted(call), acted(policy))
    scale = head(torch.randn(2, 64))[1]
    assert torch.equal(scale, (torch.nn.functional.softplus(torch.tensor(0.25)) + 1e-8).clamp(1e-4, 1.0).expand(2, 2))


@pytest.mark.parametrize("agent", ["A2C", "PPO-80", "TRPO"])
def test_update_identical_without_the_reuses(agent, monkeypatch):
    """Two updates on the same batch (so a reuse kept past the first update's normalizer
    update would show) give the same parameters and metrics as without the update's reuses
    (torch's Normal methods)."""
    def make():
        if agent == "PPO-80":
            return PPO(replay=Segment(size=64), loss=lambda actor, critic: losses.ClippedRatioLoss(
                actor, critic, kl_threshold=float("inf")))
        return {"A2C": A2C, "TRPO": TRPO}[agent](replay=Segment(size=64))

    def run():
        model = initialized(make())
        batch = collected_batch(model)
        metrics = [model.update(batch, 128), model.update(batch, 256)]
        return model.model.state_dict(), metrics

    ours = run()
    monkeypatch.setattr(tonic_trl.models.Normal, "log_prob", torch.distributions.Normal.log_prob)
    monkeypatch.setattr(tonic_trl.models.Normal, "entropy", torch.distributions.Normal.entropy)
    reference = run()
    assert ours[0].keys() == reference[0].keys()
    for key, value in ours[0].items():
        if torch.is_tensor(value):
            assert torch.equal(value, reference[0][key]), key
    for mine, theirs in zip(ours[1], reference[1]):
        assert mine.keys() == theirs.keys()
        for key in mine:
            assert torch.equal(torch.as_tensor(mine[key]), torch.as_tensor(theirs[key])), key


# ---------------------------------------------------------------------------
# 3. PPO's KL early stop and the TRPO step


def test_ppo_kl_early_stop_after_the_step():
    agent = initialized(PPO(replay=Segment(size=64), actor_optimizer=lambda p: torch.optim.Adam(p, lr=1e-4)))
    metrics = agent.update(collected_batch(agent), 128)
    iterations = metrics["actor/iterations"]
    kl, stop = metrics["actor/kl"], metrics["actor/stop"]
    assert 5 <= iterations < 80 and kl.shape == stop.shape == (iterations,)  # 8 on this batch
    assert kl[-1] > 0.015 and torch.all(kl[:-1] <= 0.015)
    assert torch.equal(stop, (kl > 0.015).float()) and stop[-1] == 1
    assert metrics["critic/iterations"] == 80  # the critic went on
    # The step whose KL crossed the threshold was taken: one Adam step per actor iteration.
    steps = {int(state["step"]) for state in agent.actor_optimizer.state.values()}
    assert steps == {iterations}
    assert (kl[0].abs() < 1e-5) and metrics["actor/clip_fraction"][0] == 0  # the first ratios are 1


def test_ppo_without_early_stop_runs_80_actor_iterations():
    loss = lambda actor, critic: losses.ClippedRatioLoss(actor, critic, kl_threshold=float("inf"))  # noqa: E731
    agent = initialized(PPO(replay=Segment(size=32), loss=loss))
    metrics = agent.update(collected_batch(agent, steps=32), 64)
    assert metrics["actor/iterations"] == 80 and not metrics["actor/stop"].any()


def test_ppo_stop_on_device_equals_the_host_read_stop_without_reading_it():
    """PPO(stop_on_device=True) over two segments whose actor stops early: the same metrics,
    weights, Adam state and generators as the host-read stop, and no host read while the
    iterations run (the host-read stop takes one per actor iteration)."""

    def run(stop_on_device):
        agent = initialized(PPO(replay=Segment(size=64), actor_optimizer=optimizers.adam(1e-4),
                                stop_on_device=stop_on_device))
        update, counts, metrics = agent._update_actor_critic, [], []

        def counted():
            with HostReads() as reads:
                output = update()
            counts.append(len(reads.reads))
            return output

        agent._update_actor_critic = counted
        for seed in (0, 1):
            metrics.append(agent.update(collected_batch(agent, seed=seed), 128 * (seed + 1)))
        return agent, metrics, counts

    (host, host_metrics, host_reads), (device, device_metrics, device_reads) = run(False), run(True)
    iterations = [metrics["actor/iterations"] for metrics in host_metrics]
    assert all(1 < count < 80 for count in iterations), iterations  # the stop took effect
    assert host_reads == iterations and device_reads == [0, 0]
    assert_same(device_metrics, host_metrics, "metrics")
    assert_same(device.state_dict(), host.state_dict(), "agent")
    with pytest.raises(TypeError, match="fused optimizer"):
        initialized(PPO(replay=Segment(size=64), actor_optimizer=lambda p: torch.optim.Adam(p, lr=1e-4),
                        stop_on_device=True)).update(collected_batch(initialized(PPO())), 128)


def test_ppo_stop_on_device_gives_the_same_log():
    argv = ["--environment", PENDULUM, "--seed", "1", "--trainer",
            "tonic_trl.Trainer(steps=2000, epoch_steps=1000, save_steps=2000, test_episodes=1, show_progress=False)"]
    logs = []
    for option in ("False", "True"):
        agent = f"tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(size=1000), stop_on_device={option})"
        assert main(["--agent", agent, "--name", option, *argv]) == 0
        logs.append(read_log(os.path.join("Pendulum-v1", option, "1")))
    assert float(logs[0][0]["actor/iterations"]) < 80  # the first segment stops early
    assert without_time(logs[1]) == without_time(logs[0])


def trpo_problem(action_size=2, kl_reduction="mean", seed=0):
    agent = initialized(TRPO(replay=Segment(size=64)), action_size=action_size, seed=seed)
    batch = collected_batch(agent, seed=seed)
    agent.replay.store(batch)
    with torch.no_grad():  # what TRPO.update prepares
        loc, scale = agent.model.actor.network(batch.get("observation"))
        log_prob = torch.distributions.Normal(loc, scale).log_prob(batch.get("action")).sum(-1)
        batch.update({"loc": loc, "scale": scale, "action_log_prob": log_prob})
        agent.replay.compute_returns(agent.model.critic.module(batch.get("observation")),
                                     agent.model.critic.module(batch.get(("next", "observation"))))
    loss = losses.TRPOLoss(agent.model.actor, agent.model.critic, kl_reduction=kl_reduction)
    return agent, loss, agent.replay.get_full(*loss.in_keys)


@pytest.mark.parametrize("kl_reduction", ["mean", "sum"])
def test_trpo_step_respects_the_trust_region(kl_reduction):
    agent, loss, batch = trpo_problem(kl_reduction=kl_reduction)
    optimizer = losses.ConjugateGradient(agent.model.actor.parameters())
    start = torch.cat([p.detach().reshape(-1).clone() for p in agent.model.actor.parameters()])
    with torch.no_grad():
        start_loss = loss.actor_loss(batch)["loss_objective"]
        assert loss.kl(batch) < 1e-6  # the stored loc/scale are the current policy's
    result = optimizer.step(loss, batch)
    after = torch.cat([p.detach().reshape(-1) for p in agent.model.actor.parameters()])
    with torch.no_grad():
        kl, new_loss = loss.kl(batch), loss.actor_loss(batch)["loss_objective"]
    steps = int(result.get("backtrack_steps"))
    assert 1 <= steps <= 11
    if steps <= 10:  # a candidate was accepted
        assert kl <= 0.01 and new_loss <= start_loss and not torch.equal(after, start)
        assert kl > 1e-4 and new_loss < start_loss  # and it moved
    else:
        assert torch.equal(after, start)
    assert torch.allclose(result.get("kl"), kl) and torch.allclose(result.get("loss"), new_loss)


def test_trpo_kl_sum_is_action_dims_times_mean():
    agent, loss, batch = trpo_problem(action_size=2)
    summed = losses.TRPOLoss(agent.model.actor, agent.model.critic, kl_reduction="sum")
    with torch.no_grad():
        for parameter in agent.model.actor.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
        mean, total = loss.kl(batch), summed.kl(batch)
    loc, scale = agent.model.actor.network(batch.get("observation"))
    by_hand = (torch.log(batch.get("scale") / scale) + (scale ** 2 + (loc - batch.get("loc")) ** 2)
               / (2 * batch.get("scale") ** 2) - 0.5)
    assert torch.allclose(mean, by_hand.mean()) and torch.allclose(total, by_hand.sum(-1).mean())
    assert torch.allclose(total, 2 * mean)
    with pytest.raises(ValueError, match="kl_reduction"):
        losses.TRPOLoss(agent.model.actor, agent.model.critic, kl_reduction="max")


def test_trpo_restores_the_parameters_when_no_candidate_is_accepted():
    class NeverInside(losses.TRPOLoss):
        def kl(self, tensordict):  # the same curvature, but every candidate is outside the region
            return super().kl(tensordict) + 1.0

    agent, _, batch = trpo_problem()
    loss = NeverInside(agent.model.actor, agent.model.critic)
    start = [p.detach().clone() for p in agent.model.actor.parameters()]
    result = losses.ConjugateGradient(agent.model.actor.parameters()).step(loss, batch)
    assert int(result.get("backtrack_steps")) == 11
    assert all(torch.equal(a, b) for a, b in zip(start, agent.model.actor.parameters()))


def test_trpo_no_step_without_gradient():
    agent, loss, batch = trpo_problem()
    batch.set("advantage", torch.zeros_like(batch.get("advantage")))
    start = [p.detach().clone() for p in agent.model.actor.parameters()]
    result = losses.ConjugateGradient(agent.model.actor.parameters()).step(loss, batch)
    assert all(float(result.get(key)) == 0 for key in ("loss", "kl", "backtrack_steps"))
    assert all(torch.equal(a, b) for a, b in zip(start, agent.model.actor.parameters()))


# ---------------------------------------------------------------------------
# 4. End to end through `python -m tonic_trl.train`


@pytest.mark.parametrize("agent", ["A2C", "PPO", "TRPO"])
def test_smoke_and_same_seed_same_log(agent, tmp_path, monkeypatch):
    def short(**options):  # 1,000 steps, 4 updates on segments of 250
        return run_argv(agent, steps=1000, save_steps=1000, size=250, epoch_steps=500, **options)
    assert main(short()) == 0
    path = os.path.join("Pendulum-v1", agent, "0")
    rows = read_log(path)
    assert [float(row["train/steps"]) for row in rows] == [500, 1000]
    assert float(rows[-1]["critic/iterations"]) == 80
    assert all(np.isfinite(float(value)) for row in rows for value in row.values() if value)
    (tmp_path / "again").mkdir()
    monkeypatch.chdir(tmp_path / "again")
    assert main(short()) == 0
    assert without_time(read_log(path)) == without_time(rows)
    # Another seed learns something else.
    assert main(short(seed=1)) == 0
    other = read_log(os.path.join("Pendulum-v1", agent, "1"))
    assert other[-1]["critic/loss"] != rows[-1]["critic/loss"]


def test_two_workers(capsys):
    assert main(run_argv("PPO", steps=1200, save_steps=1200, size=300, sequential=2)) == 0
    rows = read_log(os.path.join("Pendulum-v1", "PPO-1x2", "0"))
    assert float(rows[0]["train/steps"]) == 1200 and float(rows[0]["critic/iterations"]) == 80


def test_ppo_exact_resume():
    assert main(run_argv("PPO", steps=2000, name="full")) == 0
    assert main(run_argv("PPO", steps=1000, name="part")) == 0
    part = os.path.join("Pendulum-v1", "part", "0")
    trainer = ("tonic_trl.Trainer(steps=2000, epoch_steps=1000, save_steps=1000, test_episodes=1, "
               "show_progress=False)")
    assert main(["--path", part, "--trainer", trainer]) == 0
    full = os.path.join("Pendulum-v1", "full", "0")
    assert without_time(read_log(part)) == without_time(read_log(full))
    final = [checkpoint.load(checkpoint.path_for(path, 2000)) for path in (full, part)]
    assert_same(final[0]["agent"], final[1]["agent"], "agent")
    assert set(final[0]["agent"]) == {"model", "actor_optimizer", "critic_optimizer", "policy",
                                      "test_policy", "replay"}
    assert final[0]["agent"]["model"]["observation_normalizer.count"] == 2000
