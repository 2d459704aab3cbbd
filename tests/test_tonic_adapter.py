"""The old-gym stand-in that runs the original Tonic (benchmark/peers/tonic_v03.py) on gymnasium 1.x.

Tonic itself is not a dependency: these tests check the API it relies on, and the last one runs
Tonic's own builder when its source is given in TONIC_SOURCE (skipped otherwise).
"""

import os
import sys

import gymnasium
import numpy as np
import pytest
import torch
import torch.distributions.normal as torch_normal
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

import tonic_trl  # before any test installs Tonic's stand-in gym, which torchrl's import would trip on
from benchmark.peers import raw_actor, tonic_v03
from tonic_trl.agents import a2c
from tonic_trl.models import policies


def test_make_gives_an_old_gym_time_limit_around_an_env_without_gymnasiums_limit():
    env = tonic_v03.make("Pendulum-v1")
    assert type(env) is tonic_v03.TimeLimit and env._max_episode_steps == 200
    inner = env.env
    assert "TimeLimit" not in str(inner.env)  # gymnasium's own limit is not applied
    env.seed(3)
    first = env.reset()
    assert isinstance(first, np.ndarray) and first.shape == (3,)
    for step in range(200):
        observation, reward, done, info = env.step(np.zeros(1, np.float32))
        assert isinstance(info, dict) and np.isscalar(reward)
        assert done == (step == 199)  # only the wrapper's limit ends a Pendulum episode
    assert info["TimeLimit.truncated"]
    for _ in range(300):  # without the wrapper (what Tonic's builder keeps) nothing ends
        assert not inner.step(np.zeros(1, np.float32))[2]


def test_seed_seeds_the_next_reset_only():
    env = tonic_v03.make("Pendulum-v1")
    env.seed(7)
    a = [env.reset() for _ in range(3)]
    env.seed(7)
    b = [env.reset() for _ in range(3)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert not np.array_equal(a[0], a[1])  # later resets continue the seeded generator


def test_wrappers_forward_and_override_spaces():
    env = tonic_v03.make("Pendulum-v1")

    class Halve(tonic_v03.ActionWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.action_space = "overridden"

        def action(self, action):
            return action / 2

    env.name = "Pendulum-v1"
    wrapped = Halve(env)
    assert wrapped.action_space == "overridden"
    assert wrapped.observation_space is env.observation_space
    assert wrapped.unwrapped is env.env.env.unwrapped  # the gymnasium env itself
    assert wrapped.name == "Pendulum-v1"  # public names are forwarded
    wrapped.reset()
    assert len(wrapped.step(np.ones(1, np.float32))) == 4


def test_install_provides_the_modules_tonic_imports():
    added = [name for name in ("gym", "gym.wrappers", "gym.core", "gym.spaces") if name not in sys.modules]
    had_int = "int" in np.__dict__
    try:
        tonic_v03.install()
        import gym
        import gym.wrappers
        assert gym.wrappers.TimeLimit is tonic_v03.TimeLimit and gym.core.Env is tonic_v03.Env
        assert gym.spaces.Box is __import__("gymnasium").spaces.Box
        assert np.int is int
    finally:
        for name in added:
            sys.modules.pop(name, None)
        if not had_int:
            del np.int


@pytest.mark.skipif(not os.environ.get("TONIC_SOURCE"), reason="set TONIC_SOURCE to Tonic v0.3's source folder")
def test_tonics_own_builder_strips_the_time_limit_and_rescales():
    tonic = tonic_v03.load(os.environ["TONIC_SOURCE"])
    env = tonic.environments.Gym("Pendulum-v1")
    assert env.max_episode_steps == 200 and type(env).__name__ == "ActionRescaler"
    assert list(env.action_space.high) == [1.0]
    env.seed(0)
    env.reset()
    observation, reward, done, info = env.step(np.array([1.0], np.float32))
    assert observation.shape == (3,) and not done


def test_the_sweep_passes_the_epoch_length_and_refuses_a_budget_tonic_would_not_log():
    from benchmark.peers import tonic_sweep

    arguments = tonic_sweep.command("SRC", "cartpole-swingup", "D4PG", 0, 150000, "WORK", epoch_steps=10000)
    assert "tonic.Trainer(steps=int(150000), epoch_steps=int(10000), show_progress=False)" in arguments
    with pytest.raises(SystemExit, match="not a multiple of --epoch_steps 20000"):
        tonic_sweep.main(["SRC", "--agents", "D4PG", "--environments", "cartpole-swingup", "--steps", "150000"])


@pytest.mark.skipif(not os.environ.get("TONIC_SOURCE"), reason="set TONIC_SOURCE to Tonic v0.3's source folder")
def test_tonics_walker_falls_are_terminations_and_its_time_limit_a_reset_only():
    """Through the adapter, Tonic's own Sequential sees Walker2d-v5's unhealthy falls as
    terminations (no bootstrap) and its own episode limit as a reset without termination
    (bootstrap), as with old gym (parity.md, PPO on Walker2d-v5)."""
    tonic = tonic_v03.load(os.environ["TONIC_SOURCE"])
    env = tonic.environments.distribute(lambda: tonic.environments.Gym("Walker2d-v5"))
    assert env.max_episode_steps == 1000
    env.initialize(seed=0)
    env.start()
    random = np.random.RandomState(0)
    for _ in range(500):  # uniform actions: the walker falls within a few dozen steps
        _, infos = env.step(random.uniform(-1, 1, (1, 6)).astype(np.float32))
        if infos["resets"][0]:
            break
    assert infos["resets"][0] and infos["terminations"][0]  # a fall ends the episode as a termination
    env = tonic.environments.distribute(lambda: tonic.environments.Gym("Walker2d-v5", max_episode_steps=3))
    env.initialize(seed=0)
    env.start()
    flags = [env.step(np.zeros((1, 6), np.float32))[1] for _ in range(3)]
    assert [bool(f["resets"][0]) for f in flags] == [False, False, True]
    assert not any(f["terminations"][0] for f in flags)  # the limit is a reset, not a termination


@pytest.mark.skipif(not os.environ.get("TONIC_SOURCE"), reason="set TONIC_SOURCE to Tonic v0.3's source folder")
def test_tonics_torch_actors_see_raw_observations():
    """Tonic v0.3's torch `models.Actor.initialize` passes the observation normalizer positionally
    into its encoder's `action_space` argument, so every default torch actor gets no normalizer
    while the critics get the shared MeanStd (tonic_trl normalizes both, as Tonic's TF backend
    does). Pinned here because the parity runs depend on it (parity.md, PPO on Walker2d-v5)."""
    tonic = tonic_v03.load(os.environ["TONIC_SOURCE"])
    import tonic.torch  # noqa: F401
    env = tonic.environments.Gym("Walker2d-v5")
    for name in ("A2C", "PPO", "TRPO", "DDPG", "TD3", "D4PG"):
        agent = getattr(tonic.torch.agents, name)()
        agent.initialize(env.observation_space, env.action_space, seed=0)
        assert agent.model.actor.encoder.observation_normalizer is None, name
        assert agent.model.critic.encoder.observation_normalizer is agent.model.observation_normalizer, name
        assert agent.model.observation_normalizer is not None, name


@pytest.mark.skipif(not os.environ.get("TONIC_SOURCE"), reason="set TONIC_SOURCE to Tonic v0.3's source folder")
def test_sac_batch_update_equals_tonics_from_the_same_state(monkeypatch):
    """One SAC batch (critic step, actor step, target update) from the same weights, normalizer
    statistics, batch and Gaussian noise: tonic_trl's losses and updated weights equal Tonic
    v0.3's once our actor reads raw observations as Tonic's does (parity.md, SAC on
    HalfCheetah-v5); with our default normalized actor the losses differ."""
    tonic = tonic_v03.load(os.environ["TONIC_SOURCE"])
    import tonic.torch  # noqa: F401
    sizes, batch_size = (17, 6), 100
    generator = torch.Generator().manual_seed(1)
    normal = [torch.randn(batch_size, sizes[1], generator=generator) for _ in range(2)]  # next actions, actions
    queue = []
    monkeypatch.setattr(torch_normal, "_standard_normal", lambda shape, dtype, device: queue.pop(0).clone())

    def rsample(self, sample_shape=torch.Size()):
        noise = queue.pop(0).clone()
        self._last = (torch.tanh(self.loc + self.scale * noise), noise)
        return self._last[0]
    monkeypatch.setattr(policies.TanhNormal, "rsample", rsample)
    batch = {"observations": torch.randn(batch_size, sizes[0], generator=generator) * 2,
             "actions": torch.rand(batch_size, sizes[1], generator=generator) * 1.8 - 0.9,
             "next_observations": torch.randn(batch_size, sizes[0], generator=generator) * 2,
             "rewards": torch.randn(batch_size, generator=generator), "discounts": torch.full((batch_size,), 0.99)}
    mean, std = torch.randn(sizes[0], generator=generator), torch.rand(sizes[0], generator=generator) + 0.5

    def update(model):
        theirs = tonic.torch.agents.SAC()
        theirs.initialize(gymnasium.spaces.Box(-np.inf, np.inf, (sizes[0],), np.float32),
                          gymnasium.spaces.Box(-1, 1, (sizes[1],), np.float32), seed=0)
        ours = tonic_trl.agents.SAC(model=model)
        ours.initialize(Composite(observation=Unbounded((sizes[0],))), Bounded(-1, 1, shape=(sizes[1],)), seed=0)
        their_model, actor = theirs.model, ours.model.actor.module[0].module
        critics = dict(ours.model.critic.module.network.named_parameters())
        targets = ours.loss.target_qvalue_network_params["0", "module", "network"]
        pairs = [(their_model.actor.torso.model[0], actor.torso[0]), (their_model.actor.torso.model[2], actor.torso[2]),
                 (their_model.actor.head.loc_layer[0], actor.head.loc_layer),
                 (their_model.actor.head.scale_layer[0], actor.head.scale_layer)]
        with torch.no_grad():  # Tonic's weights into ours (our twin critics are stacked, [in, out])
            for theirs_layer, ours_layer in pairs:
                ours_layer.weight.copy_(theirs_layer.weight)
                ours_layer.bias.copy_(theirs_layer.bias)
            for index, (critic, target) in enumerate(((their_model.critic_1, their_model.target_critic_1),
                                                      (their_model.critic_2, their_model.target_critic_2))):
                for name, online, old in (("torso.0", critic.torso.model[0], target.torso.model[0]),
                                          ("torso.2", critic.torso.model[2], target.torso.model[2]),
                                          ("head.linear", critic.head.v_layer, target.head.v_layer)):
                    critics[f"{name}.weight"][index].copy_(online.weight.T)
                    critics[f"{name}.bias"][index, 0].copy_(online.bias)
                    targets[(*name.split("."), "weight")][index].copy_(old.weight.T)
                    targets[(*name.split("."), "bias")][index, 0].copy_(old.bias)
            their_model.observation_normalizer._mean.copy_(mean)
            their_model.observation_normalizer._std.copy_(std)
            ours.normalizer.mean.copy_(mean)
            ours.normalizer.std.copy_(std)
        queue[:] = list(normal)
        their_infos = theirs._update_actor_critic(**batch)
        queue[:] = list(normal)
        tensordict = TensorDict({"observation": batch["observations"], "action": batch["actions"],
                                 "next": {"observation": batch["next_observations"],
                                          "reward": batch["rewards"][:, None],
                                          "discount": batch["discounts"][:, None]}}, batch_size=[batch_size])
        critic_infos, actor_infos = ours._critic_step(tensordict), ours._actor_step(tensordict)
        ours.loss.update_targets()
        losses = [(float(their_infos["critic"]["loss"]), float(critic_infos["loss_qvalue"])),
                  (float(their_infos["actor"]["loss"]), float(actor_infos["loss_actor"]))]
        weights = [(theirs_layer.weight, ours_layer.weight) for theirs_layer, ours_layer in pairs]
        weights += [(their_model.critic_2.torso.model[2].weight.T, critics["torso.2.weight"][1]),
                    (their_model.target_critic_1.torso.model[2].weight.T, targets[("torso", "2", "weight")][0])]
        return losses, weights

    losses, weights = update(raw_actor.sac_model)
    for theirs_value, ours_value in losses:
        assert ours_value == pytest.approx(theirs_value, rel=1e-5)
    for theirs_weight, ours_weight in weights:
        torch.testing.assert_close(ours_weight, theirs_weight, rtol=0, atol=1e-6)
    losses, _ = update(None)  # the default: our actor reads normalized observations
    assert abs(losses[1][1] - losses[1][0]) > 1e-3


def test_the_raw_actor_ppo_model_is_the_default_but_for_the_actor_input():
    torch.manual_seed(0)
    default = a2c.default_model(17, 6)
    torch.manual_seed(0)
    raw = raw_actor.ppo_model(17, 6)
    assert all(torch.equal(a, b) for a, b in zip(default.parameters(), raw.parameters()))
    assert raw.actor.network.encoder.normalizer is None
    assert raw.critic.module.encoder.normalizer is raw.observation_normalizer is not None
