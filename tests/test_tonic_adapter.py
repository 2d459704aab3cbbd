"""The old-gym stand-in that runs the original Tonic (benchmark/peers/tonic_v03.py) on gymnasium 1.x.

Tonic itself is not a dependency: these tests check the API it relies on, and the last one runs
Tonic's own builder when its source is given in TONIC_SOURCE (skipped otherwise).
"""

import os
import sys

import numpy as np
import pytest

from benchmark.peers import tonic_v03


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
