"""`python -m tonic_trl.train` on TorchRL's own envs: through `wrap` (GymEnv, DMControlEnv),
and unwrapped (only the adapters and ActionRescale are added); a feature the env cannot
support (exact resume without env state, unbounded actions) fails in one named line."""

import os

import numpy as np
import pytest
import torch

from test_train import argv, assert_one_line_error, column, run, run_ok, trainer
from helpers import read_log
from tonic_trl.envs.control_suite import RUN_PATH_VARIABLE

WRAPPED = "tonic_trl.envs.wrap(torchrl.envs.GymEnv('Pendulum-v1'))"
TD3 = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(steps_before_batches=300, batch_size=32), "
       "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=300))")


@pytest.fixture(autouse=True)
def in_tmp_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(RUN_PATH_VARIABLE, str(tmp_path))
    return tmp_path


def test_td3_trains_on_a_wrapped_gymenv(capsys):
    run_ok(capsys, argv(agent=TD3, env=WRAPPED, trainer_=trainer(steps=600, epoch_steps=300, save_steps=600)))
    path = os.path.join("Pendulum-v1", "TD3", "0")  # the GymEnv's env_name names the run
    rows = read_log(path)
    assert column(rows, "train/steps") == [300, 600]
    assert column(rows, "test/episode_length/mean") == [200, 200]  # Timeouts' limit (the suite's)
    assert column(rows, "train/episodes") == [1, 3]
    assert os.path.isfile(os.path.join(path, "checkpoints", "step_600.pt"))
    assert np.isfinite(column(rows, "test/episode_score/mean")).all()


def test_resume_without_env_state_is_one_named_line(capsys):
    run_ok(capsys, argv(env=WRAPPED, trainer_=trainer(steps=300, epoch_steps=300, save_steps=300)))
    code, _, err = run(capsys, ["--path", os.path.join("Pendulum-v1", "NormalRandom", "0"),
                                "--trainer", trainer(steps=600, epoch_steps=300, save_steps=300)])
    assert_one_line_error(code, err, "exact resume needs env state", "GymEnv", "get_state")


def test_an_unwrapped_torchrl_env_trains(capsys):
    env = "torchrl.envs.GymEnv('Pendulum-v1')"
    run_ok(capsys, argv(env=env, trainer_=trainer(steps=400, epoch_steps=400, save_steps=400)))
    rows = read_log(os.path.join("Pendulum-v1", "NormalRandom", "0"))
    assert column(rows, "test/episode_length/mean") == [200]  # gymnasium's own TimeLimit ends it
    assert column(rows, "train/episodes") == [2]


def test_for_agents_adds_only_what_an_env_lacks(monkeypatch):
    from gymnasium.envs.classic_control.pendulum import PendulumEnv
    from torchrl.envs import DMControlEnv, GymEnv

    from tonic_trl.envs import ActionRescale, Gym
    from tonic_trl.envs.wrap import for_agents
    ours = Gym("Pendulum-v1")
    assert for_agents(ours) is ours
    received = []
    original = PendulumEnv.step
    monkeypatch.setattr(PendulumEnv, "step",
                        lambda self, u: (received.append(float(np.ravel(u)[0])), original(self, u))[1])
    env = for_agents(GymEnv("Pendulum-v1"))
    assert [type(t) for t in env.transform] == [ActionRescale]
    td = env.reset()
    td.set("action", torch.tensor([0.75]))
    env.step(td)
    assert received == [1.5]
    dmc = for_agents(DMControlEnv("cartpole", "swingup"))
    assert dmc.observation_spec["observation"].dtype == torch.float32
    assert dmc.action_spec.dtype == torch.float32


def test_unbounded_actions_are_one_named_line(capsys):
    header = ("import gymnasium, numpy as np\n"
              "class Free(gymnasium.Env):\n"
              "    observation_space = gymnasium.spaces.Box(-1, 1, (2,), np.float32)\n"
              "    action_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float32)\n"
              "    def reset(self, *, seed=None, options=None): return np.zeros(2, np.float32), {}\n"
              "    def step(self, action): return np.zeros(2, np.float32), 0.0, False, False, {}\n")
    code, _, err = run(capsys, argv(env="torchrl.envs.GymWrapper(Free())", header=header))
    assert_one_line_error(code, err, "--environment", "ActionRescale needs a bounded action spec")


def test_dm_control_through_wrap_trains(capsys):
    env = "tonic_trl.envs.wrap(torchrl.envs.DMControlEnv('cartpole', 'swingup'), max_episode_steps=100)"
    run_ok(capsys, argv(env=env, trainer_=trainer(steps=200, epoch_steps=200, save_steps=200),
                        environment_name="dmc-cartpole-swingup"))
    rows = read_log(os.path.join("dmc-cartpole-swingup", "NormalRandom", "0"))
    assert column(rows, "test/episode_length/mean") == [100]
    assert column(rows, "train/episodes") == [2]
