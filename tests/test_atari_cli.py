"""Pixel runs through the CLI: the Atari DQN and PPO presets (tiny schedules) train on Pong with
checkpoints, resume exactly (logs and final checkpoints equal to an uninterrupted run's), and
`play --video` writes the trained agent's episode."""

import importlib.util
import os

import pytest

from tonic_trl.play import main as play_main
from tonic_trl.train import main

from helpers import assert_same_checkpoints, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

pytestmark = [pytest.mark.skipif(importlib.util.find_spec("ale_py") is None, reason="needs ale-py (the atari extra)"),
              pytest.mark.usefixtures("in_tmp_path")]

ENV = 'tonic_trl.envs.Atari("Pong")'
TEST_ENV = 'tonic_trl.envs.Atari("Pong", episodic_life=False, clip_rewards=False, max_episode_steps=20)'
AGENTS = {
    "dqn": ("tonic_trl.agents.atari.DQN(replay=tonic_trl.replays.FrameBuffer(size=500, batch_iterations=1, "
            "batch_size=8, steps_before_batches=30, steps_between_batches=4))", []),
    "ppo": ("tonic_trl.agents.atari.PPO(shared_encoder=True, replay=tonic_trl.replays.Segment(size=25, "
            "batch_iterations=2, batch_size=25, trace_decay=0.95))", ["--sequential", "2"]),
}


def trainer(steps):
    return (f"tonic_trl.Trainer(steps={steps}, epoch_steps=100, save_steps=100, test_episodes=1, "
            "show_progress=False)")


def train(agent, steps, name):
    code, flags = AGENTS[agent]
    assert main(["--agent", code, "--environment", ENV, "--test_environment", TEST_ENV,
                 "--trainer", trainer(steps), "--name", name, *flags]) == 0
    return os.path.join("ALE", "Pong-v5", name, "0")


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_a_pixel_run_checkpoints_resumes_exactly_and_plays_a_video(agent):
    full = train(agent, 300, f"{agent}-full")
    part = train(agent, 100, f"{agent}-part")
    assert main(["--path", part, "--trainer", trainer(300)]) == 0  # (a test at 200 before the last save)
    assert without_time(read_log(part)) == without_time(read_log(full))
    assert len(read_log(full)) == 3
    assert_same_checkpoints(full, part)
    assert play_main(["--path", part, "--video", "pong.mp4"]) == 0
    assert os.path.getsize("pong.mp4") > 1000
