"""The fast layer changes no number: the same seed and config give the same log.csv (time
columns aside) and the same final agent, parameters, optimizer state and generators included,
with the layer on and off, for TD3, SAC, D4PG, MPO, PPO, TRPO and DQN.

The runs are short, in process (`train.main` under `fast.enabled(...)`), with the default
networks: every update runs the loss's networks, the optimizers and the acting path of each
agent both ways. `test_a_broken_trick_makes_the_runs_differ` shows that a wrong op in the
fast layer's flattened calls is caught by this comparison.
"""

import os

import pytest
import torch
from torch import nn

from tonic_trl import checkpoint, fast
from tonic_trl.fast import calls
from tonic_trl.train import main

from helpers import assert_same, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

STEPS = 300
PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1', max_episode_steps=50)"
CARTPOLE = "tonic_trl.envs.Gym('CartPole-v1', max_episode_steps=50)"
REPLAY = ("tonic_trl.replays.Buffer(size=10000, return_steps={}, batch_iterations=2, batch_size=16, "
          "steps_before_batches=100, steps_between_batches=50)")
SEGMENT = "tonic_trl.replays.Segment(size=100, batch_iterations=3)"
AGENTS = {
    "TD3": f"tonic_trl.agents.TD3(replay={REPLAY.format(1)}, "
           "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))",
    "SAC": f"tonic_trl.agents.SAC(replay={REPLAY.format(1)}, "
           "exploration=tonic_trl.explorations.NoActionNoise(start_steps=100))",
    "D4PG": f"tonic_trl.agents.D4PG(replay={REPLAY.format(3)}, "
            "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))",
    "MPO": f"tonic_trl.agents.MPO(replay={REPLAY.format(3)})",
    "PPO": f"tonic_trl.agents.PPO(replay={SEGMENT})",
    "TRPO": f"tonic_trl.agents.TRPO(replay={SEGMENT})",
    "DQN": f"tonic_trl.agents.DQN(replay={REPLAY.format(3)}, "
           "exploration=tonic_trl.explorations.EpsilonGreedy(annealing_steps=200, start_steps=100))",
}


def run(agent, name, layer):
    """Trains `agent` with the fast layer on or off; returns (log rows without time, final agent state)."""
    environment = CARTPOLE if agent == "DQN" else PENDULUM
    trainer = (f"tonic_trl.Trainer(steps={STEPS}, epoch_steps=100, save_steps={STEPS}, test_episodes=1, "
               "show_progress=False)")
    with fast.enabled(layer):
        assert main(["--agent", AGENTS[agent], "--environment", environment, "--trainer", trainer,
                     "--name", name, "--seed", "3"]) == 0
    path = os.path.join("CartPole-v1" if agent == "DQN" else "Pendulum-v1", name, "3")
    rows = without_time(read_log(path))
    assert len(rows) == STEPS // 100 and float(rows[-1]["train/steps"]) == STEPS
    return rows, checkpoint.load(checkpoint.path_for(path, STEPS))["agent"]


@pytest.mark.parametrize("agent", list(AGENTS))
def test_the_fast_layer_on_and_off_give_the_same_run(in_tmp_path, agent):
    on, off = run(agent, "on", True), run(agent, "off", False)
    assert on[0] == off[0]
    assert_same(on[1], off[1], "agent")


def test_a_broken_trick_makes_the_runs_differ(in_tmp_path, monkeypatch):
    """The mutation check: a flattened ReLU that leaks a little below zero changes the run."""
    leaky = {**calls._LEAVES, nn.ReLU: lambda module: lambda values: torch.nn.functional.leaky_relu(values, 1e-3)}
    monkeypatch.setattr(calls, "_LEAVES", leaky)
    on, off = run("TD3", "on", True), run("TD3", "off", False)
    assert on[0] != off[0]
