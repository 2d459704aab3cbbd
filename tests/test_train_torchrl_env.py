"""`python -m tonic_trl.train` on TorchRL's own envs: through `wrap` (GymEnv, DMControlEnv),
and unwrapped (only the adapters and ActionRescale are added); a run on them is killed and
resumed exactly, then played; a feature the env cannot support (exact resume without env
state, unbounded actions) fails in one named line, or with --inexact-resume continues and
is recorded."""

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from test_play import BACKEND, count_mp4_frames, episodes
from test_train import argv, assert_one_line_error, column, run, run_ok, trainer
from helpers import assert_same, read_log, without_time
import tonic_trl
from tonic_trl import checkpoint, play
from tonic_trl.envs import wrap
from tonic_trl.envs.control_suite import RUN_PATH_VARIABLE

WRAPPED = "tonic_trl.envs.wrap(torchrl.envs.GymEnv('Pendulum-v1'))"
TD3 = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(steps_before_batches=300, batch_size=32, "
       "batch_iterations=5), "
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


# A TD3 whose actions follow its actor from step 100 on (so they depend on the observations a
# resume restores), with few small updates; 2,000 steps, a checkpoint at 1,000, 50-step episodes.
SMALL_TD3 = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(size=10000, batch_iterations=1, batch_size=16, "
             "steps_before_batches=100, steps_between_batches=50), "
             "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))")
SCHEDULE = trainer(steps=2000, epoch_steps=500, save_steps=1000)
# Right after the first checkpoint is written: kill -9 (a subprocess), or, at a fraction of the
# cost, a KeyboardInterrupt in this process, which leaves the same files (tests/test_resume_matrix.py).
KILL = ("import os, signal\n"
        "trainer.register_hook('checkpoint', lambda trainer, path: os.kill(os.getpid(), signal.SIGKILL))")
STOP = ("def stop(trainer, path):\n"
        "    raise KeyboardInterrupt\n"
        "trainer.register_hook('checkpoint', stop)")
TORCHRL_ENVS = {  # (run folder name, env, how its run is stopped)
    "GymEnv": ("Hopper-v5", "tonic_trl.envs.wrap(torchrl.envs.GymEnv('Hopper-v5'{}), max_episode_steps={})", "kill"),
    "DMControlEnv": ("cartpole", "tonic_trl.envs.wrap(torchrl.envs.DMControlEnv('cartpole', 'swingup'{}), "
                                 "max_episode_steps={})", "stop"),
}


def env_snippet(kind, episode_steps, options=""):
    return TORCHRL_ENVS[kind][1].format(options, episode_steps)


@pytest.mark.parametrize("kind", list(TORCHRL_ENVS))
def test_a_killed_run_resumes_exactly_then_plays(kind, capsys, tmp_path):
    name, _, stop = TORCHRL_ENVS[kind]
    flags = ["--agent", SMALL_TD3, "--environment", env_snippet(kind, 50), "--trainer", SCHEDULE,
             "--environment_name", name]
    run_ok(capsys, [*flags, "--name", "full"])
    if stop == "kill":
        killed = subprocess.run([sys.executable, "-m", "tonic_trl.train", *flags, "--name", "part",
                                 "--before_training", KILL], capture_output=True, text=True, timeout=300,
                                env=dict(os.environ, OMP_NUM_THREADS="1"))
        assert killed.returncode == -signal.SIGKILL, killed.stdout + killed.stderr
    else:
        assert run(capsys, [*flags, "--name", "part", "--before_training", STOP])[0] == 130
    full, part = (os.path.join(name, run_name, "0") for run_name in ("full", "part"))
    assert checkpoint.available_steps(part) == [1000]
    reference = without_time(read_log(full))
    assert column(reference, "train/steps") == [500, 1000, 1500, 2000]
    assert column(reference, "train/episodes")[-1] >= 40  # 50-step episodes at most: resets on both sides
    assert without_time(read_log(part)) == reference[:2]

    run_ok(capsys, ["--path", part])
    assert without_time(read_log(part)) == reference
    final = [checkpoint.load(checkpoint.path_for(path, 2000)) for path in (full, part)]
    assert final[0]["env"]["kind"] == kind
    for key in ("agent", "rng", "env", "test_env"):
        assert_same(final[0][key], final[1][key], key)

    capsys.readouterr()  # the run's own env, played without rendering (no display here)
    assert play.main(["--path", part, "--episodes", "2"]) == 0
    printed = episodes(capsys.readouterr().out)
    assert len(printed) == 2 and all(length <= 50 for _, length, _ in printed)
    if BACKEND is None:
        pytest.skip("no offscreen renderer here: the video part needs EGL or OSMesa")
    video = tmp_path / f"{kind}.mp4"  # a 3-step episode, small frames: software rendering is slow
    code = play.main(["--path", part, "--video", str(video),
                      "--environment", env_snippet(kind, 3, ", width=64, height=64" if kind == "GymEnv" else "")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert [length for _, length, _ in episodes(out)] == [3]
    assert count_mp4_frames(str(video)) == 3 + 1


STILL = ("import gymnasium, numpy as np\n"
         "class Still(gymnasium.Env):\n"
         "    observation_space = gymnasium.spaces.Box(-1, 1, (2,), np.float32)\n"
         "    action_space = gymnasium.spaces.Box(-1, 1, (1,), np.float32)\n"
         "    def reset(self, *, seed=None, options=None): return np.zeros(2, np.float32), {}\n"
         "    def step(self, action): return np.zeros(2, np.float32), float(action[0]), False, False, {}\n")
STILL_ENV = "tonic_trl.envs.wrap(torchrl.envs.GymWrapper(Still()), max_episode_steps=50)"


def test_resume_without_env_state_is_one_named_line_or_inexact_and_recorded(capsys):
    run_ok(capsys, argv(env=STILL_ENV, header=STILL, environment_name="still",
                        trainer_=trainer(steps=300, epoch_steps=150, save_steps=150)))
    path = os.path.join("still", "NormalRandom", "0")
    longer = trainer(steps=450, epoch_steps=150, save_steps=150)
    code, _, err = run(capsys, ["--path", path, "--trainer", longer])
    assert_one_line_error(code, err, "exact resume needs the envs' state", "GymWrapper's Still has no state",
                          "--inexact-resume")
    run_ok(capsys, ["--path", path, "--trainer", longer, "--inexact-resume"])
    assert column(read_log(path), "train/steps") == [150, 300, 450]
    with open(os.path.join(path, "config.yaml")) as file:
        (resume,) = yaml.safe_load(file)["resumes"]
    assert "GymWrapper's Still has no state" in resume["inexact_resume"]
    code, _, err = run(capsys, argv(env=STILL_ENV, header=STILL, inexact_resume=None) + ["--inexact-resume"])
    assert_one_line_error(code, err, "--inexact-resume is for a resume")


def test_resume_on_another_kind_of_env_names_both(capsys):
    run_ok(capsys, argv(env=WRAPPED, trainer_=trainer(steps=300, epoch_steps=300, save_steps=300)))
    code, _, err = run(capsys, ["--path", os.path.join("Pendulum-v1", "NormalRandom", "0"),
                                "--trainer", trainer(steps=600, epoch_steps=300, save_steps=300),
                                "--environment", "tonic_trl.envs.Gym('Pendulum-v1')"])
    assert_one_line_error(code, err, "the checkpoint holds the state of a GymEnv, and this env is a TonicEnv")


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


def test_torchrls_stateless_pendulumenv_through_wrap_steps_as_the_raw_env():
    """PendulumEnv has scalar observation entries (th, thdot, params/*: no feature dimension) and
    reads them back from the root at each step (its state spec): the concatenated observation
    holds them all, and the wrapped env's steps are the raw env's on the same states."""
    from torchrl.envs import PendulumEnv
    from torchrl.envs.utils import check_env_specs

    from tonic_trl.envs import wrap
    raw, env = PendulumEnv(), wrap(PendulumEnv(), max_episode_steps=20)
    check_env_specs(env)
    assert env.observation_spec["observation"].shape == (8,)  # params (6), th, thdot, in CatTensors' order
    generator = torch.Generator().manual_seed(0)
    root = env.reset()
    for step in range(25):
        action = torch.rand(1, generator=generator) * 2 - 1
        state = root.select("th", "thdot", "params").clone()
        expected = raw.step(state.set("action", action * 2.0))["next"]  # ActionRescale: [-1, 1] to [-2, 2]
        root.set("action", action)
        root, following = env.step_and_maybe_reset(root)
        observation = root["next", "observation"]
        assert torch.equal(observation[-2:], torch.stack([expected["th"], expected["thdot"]]))
        assert torch.equal(root["next", "reward"], expected["reward"])
        assert bool(root["next", "truncated"]) == (step == 19) and not root["next", "terminated"]
        root = following
    assert root["step_count"].item() == 5  # a new episode after the limit


def test_td3_trains_on_torchrls_pendulumenv_wrapped_or_not(capsys):
    wrapped = "tonic_trl.envs.wrap(torchrl.envs.PendulumEnv(), max_episode_steps=100)"
    run_ok(capsys, argv(agent=TD3.replace("300", "100"), env=wrapped,
                        trainer_=trainer(steps=300, epoch_steps=100, save_steps=300)))
    rows = read_log(os.path.join("PendulumEnv", "TD3", "0"))
    assert column(rows, "train/steps") == [100, 200, 300]
    assert column(rows, "test/episode_length/mean") == [100] * 3
    assert column(rows, "train/episodes") == [1, 2, 3]
    assert np.isfinite(column(rows, "test/episode_score/mean")).all()
    # Unwrapped (for_agents: its adapters and ActionRescale): PendulumEnv ends no episode, so no
    # test episodes here.
    run_ok(capsys, argv(agent=TD3.replace("300", "100"), env="torchrl.envs.PendulumEnv()", name="raw",
                        trainer_=trainer(steps=200, epoch_steps=200, save_steps=200, test_episodes=0)))
    rows = read_log(os.path.join("PendulumEnv", "raw", "0"))
    assert column(rows, "train/steps") == [200] and column(rows, "train/episodes") == [0]


def test_a_test_env_without_a_step_limit_is_named_in_one_warning(capsys):
    """TorchRL's PendulumEnv never ends an episode: without a limit, each test episode would run to
    the trainer's bound, so the trainer says so once, with the way out."""
    from torchrl.envs import PendulumEnv
    agent = tonic_trl.agents.UniformRandom()
    env, limited = wrap(PendulumEnv()), wrap(PendulumEnv(), max_episode_steps=20)
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    capsys.readouterr()
    tonic_trl.Trainer(steps=10, test_episodes=2).initialize(agent, limited, limited)
    assert "no step limit" not in capsys.readouterr().out
    tonic_trl.Trainer(steps=10, test_episodes=2).initialize(agent, limited, env)
    out = capsys.readouterr().out
    assert out.count("the test env has no step limit") == 1 and "max_episode_steps=N" in out, out
    tonic_trl.Trainer(steps=10, test_episodes=0).initialize(agent, limited, env)
    assert "no step limit" not in capsys.readouterr().out
