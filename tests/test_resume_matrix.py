"""Exact resume for every agent and worker layout, through `python -m tonic_trl.train` only.

Each case trains a run for N steps with a checkpoint halfway (the reference), runs the same
command again but stops it right after that checkpoint, resumes it with `--path`, and checks
that the resumed log.csv equals the reference's, time columns aside, and that the two final
checkpoints hold the same agent, generators and envs. A run is stopped in one of two ways:
"kill", `kill -9` of its process (a subprocess) from the checkpoint hook; "stop", a
KeyboardInterrupt raised in the same hook of an in-process run, which leaves the same files
at a fraction of the cost (no interpreter start). The default suite runs every agent at 1x1
with "stop", TD3 and PPO with "kill", and TD3 at 2x2 with "stop"; `-m slow` runs the whole
matrix with "kill" (benchmark/results/reliability.md records it).

Schedules are short (400 steps at 1x1 and 800 at 2x2, a checkpoint halfway, 4 epochs,
50-step episodes) and updates few
(2 batches of 16 per phase, 5 iterations per segment), so the default networks stay.
"""

import os
import signal
import subprocess
import sys

import pytest

from tonic_trl import checkpoint
from tonic_trl.train import main

from helpers import assert_same, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1', max_episode_steps=50)"  # episodes end mid-epoch
CARTPOLE = "tonic_trl.envs.Gym('CartPole-v1', max_episode_steps=50)"  # discrete actions; terminations too
LAYOUTS = {"1x1": (1, 1), "2x2": (2, 2)}
STEPS = {"1x1": 400, "2x2": 800}  # 2x2: off-policy batches are 50 steps x 4 workers


def trainer(layout):
    steps = STEPS[layout]
    return (f"tonic_trl.Trainer(steps={steps}, epoch_steps={steps // 4}, save_steps={steps // 2}, "
            "test_episodes=1, show_progress=False)")



def off_policy(agent, return_steps=1, exploration="NormalActionNoise"):
    replay = (f"tonic_trl.replays.Buffer(size=10000, return_steps={return_steps}, batch_iterations=2, "
              "batch_size=16, steps_before_batches=100, steps_between_batches=25)")
    if exploration is None:
        return f"tonic_trl.agents.{agent}(replay={replay})"
    start = "annealing_steps=200, start_steps=100" if exploration == "EpsilonGreedy" else "start_steps=100"
    return f"tonic_trl.agents.{agent}(replay={replay}, exploration=tonic_trl.explorations.{exploration}({start}))"


def on_policy(agent):
    return f"tonic_trl.agents.{agent}(replay=tonic_trl.replays.Segment(size=25, batch_iterations=5))"


AGENTS = {
    "Constant": "tonic_trl.agents.Constant()",
    "NormalRandom": "tonic_trl.agents.NormalRandom()",
    "OrnsteinUhlenbeck": "tonic_trl.agents.OrnsteinUhlenbeck()",
    "UniformRandom": "tonic_trl.agents.UniformRandom()",
    "A2C": on_policy("A2C"),
    "PPO": on_policy("PPO"),
    "TRPO": on_policy("TRPO"),
    "DDPG": off_policy("DDPG"),
    "TD3": off_policy("TD3"),
    "D4PG": off_policy("D4PG", return_steps=3),
    "TD4": off_policy("TD4", return_steps=3),
    "SAC": off_policy("SAC", exploration="NoActionNoise"),
    "MPO": off_policy("MPO", return_steps=3, exploration=None),
    "DQN": off_policy("DQN", return_steps=3, exploration="EpsilonGreedy").replace(
        "DQN(", "DQN(target_update_interval=5, ", 1),  # periodic target copies, their counter resumed
    "DecQN": off_policy("DecQN", return_steps=3, exploration="EpsilonGreedy"),
}
ENVIRONMENTS = {"DQN": ("CartPole-v1", CARTPOLE)}  # the others: Pendulum-v1
# Right after the first (halfway) checkpoint is written.
KILL = ("import os, signal\n"
        "trainer.register_hook('checkpoint', lambda trainer, path: os.kill(os.getpid(), signal.SIGKILL))")
STOP = ("def stop(trainer, path):\n"
        "    raise KeyboardInterrupt\n"
        "trainer.register_hook('checkpoint', stop)")


def flags(agent, layout, name):
    parallel, sequential = LAYOUTS[layout]
    environment = ENVIRONMENTS.get(agent, ("Pendulum-v1", PENDULUM))[1]
    return ["--agent", AGENTS[agent], "--environment", environment, "--trainer", trainer(layout), "--name", name,
            "--parallel", str(parallel), "--sequential", str(sequential)]


def check_exact_resume(agent, layout, stop):
    assert main(flags(agent, layout, "full")) == 0
    environment = ENVIRONMENTS.get(agent, ("Pendulum-v1", PENDULUM))[0]
    full, part = (os.path.join(environment, name, "0") for name in ("full", "part"))
    if stop == "kill":
        killed = subprocess.run([sys.executable, "-m", "tonic_trl.train", *flags(agent, layout, "part"),
                                 "--before_training", KILL], capture_output=True, text=True, timeout=300,
                                env=dict(os.environ, OMP_NUM_THREADS="1"))
        assert killed.returncode == -signal.SIGKILL, killed.stdout + killed.stderr
    else:
        assert main([*flags(agent, layout, "part"), "--before_training", STOP]) == 130
    (saved,) = checkpoint.available_steps(part)  # the first batch boundary at or past HALF
    assert STEPS[layout] // 2 <= saved < STEPS[layout]
    reference = without_time(read_log(full))
    steps = [float(row["train/steps"]) for row in reference]
    assert len(steps) >= 3 and steps[-1] >= STEPS[layout]
    assert without_time(read_log(part)) == [row for row, step in zip(reference, steps) if step <= saved]

    assert main(["--path", part]) == 0
    assert without_time(read_log(part)) == reference
    final = [checkpoint.load(checkpoint.path_for(path, steps[-1])) for path in (full, part)]
    for key in ("agent", "rng", "env", "test_env"):
        assert_same(final[0][key], final[1][key], key)


DEFAULT = [(agent, "1x1", "stop") for agent in AGENTS if agent not in ("TD3", "PPO")] + [
    ("TD3", "1x1", "kill"), ("PPO", "1x1", "kill"), ("TD3", "2x2", "stop")]


@pytest.mark.parametrize("agent, layout, stop", DEFAULT)
def test_exact_resume(in_tmp_path, agent, layout, stop):
    check_exact_resume(agent, layout, stop)


@pytest.mark.slow
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("agent", AGENTS)
def test_exact_resume_after_kill_9_every_agent_and_layout(in_tmp_path, agent, layout):
    check_exact_resume(agent, layout, "kill")
