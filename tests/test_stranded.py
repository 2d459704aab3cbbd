"""A run is never stranded: SIGINT (Ctrl+C) or SIGTERM makes the trainer save a checkpoint at
the end of the batch, from which `--path` resumes exactly; a run folder stopped before any
checkpoint restarts in place with `--restart`, which both refusals name; the final partial
epoch is logged, and a resume that extends the run drops that row; a normal run prints no
TorchRL INFO line.

"Exactly" is tests/test_resume_matrix.py's check: the resumed log.csv equals an
uninterrupted run's, time columns aside, and the final checkpoints hold the same agent,
generators and envs. Runs are TD3 on 50-step Pendulum episodes, 400 steps in epochs of 200
and 50-step batches (small updates, as in the matrix), through `tonic_trl.train.main`;
signals come from a hook in the same process (at 30% of the first epoch, between the
batch's collection and its update), or from this process to a child's process group, as
Ctrl+C on a terminal reaches the env worker processes too.
"""

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from tonic_trl import checkpoint
from tonic_trl.logger import QUIET_VARIABLE
from tonic_trl.train import main

from helpers import assert_same, in_folder, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1', max_episode_steps=50)"
TD3 = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(size=10000, batch_iterations=2, batch_size=16, "
       "steps_before_batches=100, steps_between_batches=25), "
       "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))")
STEPS, EPOCH = 400, 200
TRAINER = f"tonic_trl.Trainer(steps={STEPS}, epoch_steps={EPOCH}, save_steps={STEPS}, test_episodes=1, show_progress=False)"
SIGNAL_AT = 60  # 30% of the first epoch; the batch holding it (50 steps) ends at step 100


def flags(name, parallel=1):
    return ["--agent", TD3, "--environment", PENDULUM, "--trainer", TRAINER, "--name", name,
            "--parallel", str(parallel)]


def signal_hook(number, times=1):
    """--before_training code: `times` signals to this process once a batch has collected SIGNAL_AT steps."""
    return ("import os\n"
            "sent = []\n"
            "def interrupt(trainer, batch):\n"
            f"    if trainer.steps >= {SIGNAL_AT} and not sent:\n"
            "        sent.append(True)\n"
            f"        for _ in range({times}):\n"
            f"            os.kill(os.getpid(), {int(number)})\n"
            "trainer.register_hook('after_collect', interrupt)")


def child_environment():
    """This environment for a child process, without the quiet settings main() left here."""
    return {key: value for key, value in os.environ.items()
            if key not in ("RL_LOGGING_LEVEL", QUIET_VARIABLE)} | {"OMP_NUM_THREADS": "1"}


def run_path(name):
    return os.path.join("Pendulum-v1", name, "0")


def assert_same_runs(full, part):
    assert without_time(read_log(part)) == without_time(read_log(full))
    final = [checkpoint.load(checkpoint.path_for(path, STEPS)) for path in (full, part)]
    for key in ("agent", "rng", "env", "test_env"):
        assert_same(final[0][key], final[1][key], key)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The reference: the same run, never interrupted."""
    root = tmp_path_factory.mktemp("uninterrupted")
    with in_folder(root):
        assert main(flags("full")) == 0
    rows = read_log(root / run_path("full"))
    assert [float(row["train/steps"]) for row in rows] == [EPOCH, STEPS]
    return root / run_path("full")


# ---------------------------------------------------------------------------
# A signal: a checkpoint at the end of the batch, an exact resume


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_saves_a_checkpoint_and_the_resume_is_exact(in_tmp_path, capfd, uninterrupted, number):
    part = run_path("part")
    assert main([*flags("part"), "--before_training", signal_hook(number)]) == 128 + number
    err = capfd.readouterr().err
    assert "saving a checkpoint at the end of this batch" in err
    assert f"Interrupted: stopped by {signal.Signals(number).name} at step 100" in err
    assert f"resume with --path {part}" in err
    assert checkpoint.available_steps(part) == [100]  # the end of the batch the signal came in
    assert not os.path.exists(os.path.join(part, "log.csv"))  # no epoch ended yet
    assert signal.getsignal(number) is not None and signal.getsignal(number) == {
        signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}[number]  # given back

    assert main(["--path", part]) == 0
    assert_same_runs(uninterrupted, part)


def test_a_second_signal_stops_at_once_and_restart_starts_the_run_again(in_tmp_path, capsys, uninterrupted):
    part = run_path("part")
    assert main([*flags("part"), "--before_training", signal_hook(signal.SIGINT, times=2)]) == 130
    err = capsys.readouterr().err
    assert "--restart" in err.splitlines()[-1]
    assert checkpoint.available_steps(part) == []  # stopped at once: no checkpoint
    assert os.path.isfile(os.path.join(part, "config.yaml"))

    # The folder is not stranded: --path names the flag that restarts it, and that flag works.
    assert main(["--path", part]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no checkpoint" in err and f"--path {part} --restart" in err
    assert main(["--path", part, "--restart"]) == 0
    assert_same_runs(uninterrupted, part)


def test_the_same_command_names_restart_for_a_run_without_checkpoint(in_tmp_path, capsys, uninterrupted):
    """A run stopped after its first epoch but before any checkpoint: its command again is
    refused with the flag that works, and with that flag it trains from step 0 in place."""
    name = "early"
    hook = ("def stop(trainer, batch):\n"
            "    if trainer.epochs:\n"
            "        raise KeyboardInterrupt\n"
            "trainer.register_hook('after_collect', stop)")
    assert main([*flags(name), "--before_training", hook]) == 130
    path = run_path(name)
    assert len(read_log(path)) == 1 and checkpoint.available_steps(path) == []
    capsys.readouterr()
    assert main(flags(name)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "already holds a run" in err and "--restart" in err
    assert main([*flags(name), "--restart"]) == 0
    assert_same_runs(uninterrupted, path)


@pytest.mark.parametrize("extra, refusal", [([], "checkpoints up to step 400): resume it with --path run"),
                                            (["--checkpoint", "400"], "--restart starts from step 0")])
def test_restart_refuses_a_run_with_checkpoints(in_tmp_path, capsys, uninterrupted, extra, refusal):
    shutil.copytree(uninterrupted, "run")
    before = read_log("run")
    assert main(["--path", "run", "--restart", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("Error: ") and refusal in err, err
    assert read_log("run") == before and checkpoint.available_steps("run") == [STEPS]


def test_ctrl_c_on_a_terminal_with_env_worker_processes(in_tmp_path):
    """SIGINT to the whole process group, as Ctrl+C on a terminal sends it, with --parallel 2:
    the worker processes leave the decision to the trainer, whose checkpoint reads their envs."""
    ready = in_tmp_path / "ready"
    hook = ("import os, time\n"
            "def wait(trainer, batch):\n"
            f"    if trainer.steps >= {SIGNAL_AT} and not os.path.exists({str(ready)!r}):\n"
            f"        open({str(ready)!r}, 'w').close()\n"
            "        time.sleep(5)  # the signal comes in here\n"
            "trainer.register_hook('after_collect', wait)")
    part = run_path("part")
    child = subprocess.Popen([sys.executable, "-m", "tonic_trl.train", *flags("part", parallel=2),
                              "--before_training", hook], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True, env=child_environment())
    try:
        deadline = time.monotonic() + 240
        while not ready.exists() and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists(), child.communicate()
        os.killpg(child.pid, signal.SIGINT)
        out, err = child.communicate(timeout=240)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 130, out + err
    assert "Interrupted: stopped by SIGINT at step" in err and "Traceback" not in err, err
    (saved,) = checkpoint.available_steps(part)
    assert SIGNAL_AT <= saved < STEPS
    assert "[torchrl]" not in out + err  # no TorchRL INFO line on a normal run

    assert main(["--path", part]) == 0
    assert main(flags("full", parallel=2)) == 0
    assert_same_runs(run_path("full"), part)


# ---------------------------------------------------------------------------
# The final partial epoch


ON_POLICY = "tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(size=300, batch_iterations=2))"
CARTPOLE = "tonic_trl.envs.Gym('CartPole-v1')"


def on_policy_trainer(steps):
    return f"tonic_trl.Trainer(steps={steps}, epoch_steps=1000, save_steps=100000, test_episodes=1, show_progress=False)"


def on_policy(steps, name):
    return ["--agent", ON_POLICY, "--environment", CARTPOLE, "--trainer", on_policy_trainer(steps), "--name", name]


def test_the_final_partial_epoch_is_logged_and_a_longer_resume_drops_it(in_tmp_path):
    """300-step segments, epochs of 1,000: epochs end at 1,200 and 2,400 (the first batch
    boundary past them); a 1,500-step run logs its last 300 steps in a final row, and the same
    run resumed to 2,700 steps logs what the 2,700-step run does."""
    assert main(on_policy(1500, "short")) == 0
    short = os.path.join("CartPole-v1", "short", "0")
    rows = read_log(short)
    assert [float(row["train/steps"]) for row in rows] == [1200, 1500]
    assert [float(row["train/epoch_steps"]) for row in rows] == [1200, 300]
    assert [float(row["test/episode_score/size"]) for row in rows] == [1, 1]  # tested like any epoch

    assert main(on_policy(2700, "long")) == 0
    long = os.path.join("CartPole-v1", "long", "0")
    assert [float(row["train/steps"]) for row in read_log(long)] == [1200, 2400, 2700]
    assert main(["--path", short, "--trainer", on_policy_trainer(2700)]) == 0
    assert without_time(read_log(short)) == without_time(read_log(long))


# ---------------------------------------------------------------------------
# Quiet by default


def test_a_normal_run_prints_no_torchrl_line_and_verbose_brings_it_back(in_tmp_path):
    outputs = {}
    for verbose in (False, True):
        result = subprocess.run([sys.executable, "-m", "tonic_trl.train", *flags(f"verbose{verbose}"),
                                 *(["--verbose"] if verbose else [])], capture_output=True, text=True,
                                timeout=300, env=child_environment())
        assert result.returncode == 0, result.stderr
        outputs[verbose] = result.stdout + result.stderr
    assert "[torchrl]" not in outputs[False] and "LazyTensorStorage" not in outputs[False]
    assert "[torchrl][INFO]" in outputs[True] and "Initialized LazyTensorStorage" in outputs[True]
    assert "\033" not in outputs[False] + outputs[True]  # no colour codes off a terminal


@pytest.mark.parametrize("verbose", [False, True])
def test_pybullet_banner_is_dropped_unless_verbose(verbose):
    """`banners_dropped` around the import, as Bullet envs import pybullet (its C code prints
    a "build time" line on stderr)."""
    code = ("from tonic_trl.logger import banners_dropped, quiet_libraries\n"
            f"quiet_libraries(verbose={verbose})\n"
            "with banners_dropped():\n"
            "    import pybullet\n"
            "print('imported')\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                            env=child_environment())
    assert result.returncode == 0 and result.stdout == "imported\n", result.stderr
    assert ("pybullet build time" in result.stderr) == verbose, result.stderr
