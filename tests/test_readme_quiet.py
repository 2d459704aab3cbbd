"""A normal run prints no simulator banner (issue 31): pybullet's `argv[0]=` lines, printed when a
Bullet env connects to its physics server at its first reset, are dropped unless --verbose."""

import os
import subprocess
import sys

import pytest

from tonic_trl.logger import QUIET_VARIABLE

pytest.importorskip("pybullet_envs_gymnasium", reason="pybullet's envs are not installed")

ENV = "tonic_trl.envs.Bullet('InvertedPendulumBulletEnv-v0')"
BANNER = "argv[0]="


def child_environment():
    return {key: value for key, value in os.environ.items()
            if key not in ("RL_LOGGING_LEVEL", QUIET_VARIABLE)} | {"OMP_NUM_THREADS": "1"}


def run(arguments, cwd):
    result = subprocess.run([sys.executable, *arguments], cwd=cwd, capture_output=True, text=True, timeout=300,
                            env=child_environment())
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout + result.stderr


def test_a_normal_bullet_run_and_its_play_print_no_pybullet_line(tmp_path):
    agent = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(steps_before_batches=100), "
             "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))")
    output = run(["-m", "tonic_trl.train", "--agent", agent, "--environment", ENV, "--trainer",
                  "tonic_trl.Trainer(steps=100, epoch_steps=100, test_episodes=1)"], tmp_path)
    assert "episode score" in output  # it trained and tested: the train and the test env connected
    assert BANNER not in output and "pybullet build time" not in output, output
    # play rebuilds the env with render_mode="rgb_array" from its spec, which keeps the wrapper.
    output = run(["-m", "tonic_trl.play", "--path", "InvertedPendulumBulletEnv-v0/TD3/0", "--video", "bullet.gif",
                  "--episodes", "1"], tmp_path)
    assert (tmp_path / "bullet.gif").stat().st_size > 0
    assert BANNER not in output, output


@pytest.mark.parametrize("verbose", [False, True])
def test_the_connection_lines_come_back_with_verbose(verbose, tmp_path):
    code = ("from tonic_trl.logger import quiet_libraries\n"
            f"quiet_libraries(verbose={verbose})\n"
            f"import tonic_trl\nenv = {ENV}\nenv.reset()\nenv.close()\nprint('reset')\n")
    output = run(["-c", code], tmp_path)
    assert "reset" in output and (BANNER in output) == verbose, output
