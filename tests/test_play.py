"""Tests of `python -m tonic_trl.play`: videos of tiny trained runs on Pendulum-v1 and dm_control
cartpole (frame counts, and scores equal to test episodes run here with the same seeds), the
dm_control viewer adapter driven by the viewer's own runtime, and every error case.

A video holds the frame after each reset plus one frame per step: L + 1 frames per episode.
Runs are trained once per module in a temporary folder, through `tonic_trl.train.main`.
"""

import os
import re
import shutil
import subprocess
import sys

import imageio.v2 as imageio
import pytest
import torch
import yaml
from PIL import Image
from torchrl.envs.utils import set_exploration_type

from tonic_trl import checkpoint, play, seeding
from tonic_trl.train import evaluate, execute, main as train_main, namespace

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"
# Short episodes and small frames keep software rendering fast.
CARTPOLE = "tonic_trl.envs.ControlSuite('cartpole-balance', max_episode_steps=50, render_size=(96, 128))"
LINEAR_HEADER = """
import torch
from tensordict.nn import TensorDictModule

class Linear(tonic_trl.agents.Agent):
    def initialize(self, observation_spec, action_spec, seed=None):
        torch.manual_seed(seed or 0)
        layer = torch.nn.Linear(observation_spec["observation"].shape[-1], action_spec.shape[-1])
        self.policy = self.test_policy = TensorDictModule(layer, ["observation"], ["action"])

    def state_dict(self):
        return {"policy": self.policy.state_dict()}

    def load_state_dict(self, state):
        self.policy.load_state_dict(state["policy"])
"""
EPISODE = re.compile(r"^Episode (\d+): score (-?[\d.]+), length (\d+), (terminated|timed out|truncated), "
                     r"reward min (-?[\d.]+) max (-?[\d.]+), global min (-?[\d.]+) max (-?[\d.]+)$", re.M)


def _offscreen_backend():
    if play.has_display():
        return "display"
    for backend in ("egl", "osmesa"):
        if play._backend_works(backend):
            return backend
    return None


BACKEND = _offscreen_backend()
needs_renderer = pytest.mark.skipif(BACKEND is None, reason="no offscreen renderer here: MuJoCo loads "
                                    "neither EGL (libegl1) nor OSMesa (libosmesa6), and there is no display")
if BACKEND in ("egl", "osmesa"):
    os.environ.setdefault("MUJOCO_GL", BACKEND)  # before dm_control is first imported in this process


def trainer(steps, epoch_steps):
    return (f"tonic_trl.Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps={epoch_steps}, "
            "test_episodes=1, show_progress=False)")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three tiny runs: NormalRandom on Pendulum, OrnsteinUhlenbeck on cartpole, and a linear
    agent (defined in --header) on Pendulum. Returns their absolute paths."""
    root = tmp_path_factory.mktemp("runs")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        paths = {}
        for key, arguments in {
            "pendulum": ["--agent", "tonic_trl.agents.NormalRandom()", "--environment", PENDULUM,
                         "--trainer", trainer(2000, 1000)],
            "cartpole": ["--agent", "tonic_trl.agents.OrnsteinUhlenbeck()", "--environment", CARTPOLE,
                         "--trainer", trainer(500, 250)],
            "linear": ["--header", LINEAR_HEADER, "--agent", "Linear()", "--environment", PENDULUM,
                       "--trainer", trainer(400, 200)],
        }.items():
            assert train_main(arguments) == 0
            found = play.run_folders(".")
            (new,) = [path for path in found if os.path.abspath(path) not in paths.values()]
            paths[key] = os.path.abspath(new)
    finally:
        os.chdir(cwd)
    return paths


def run(capsys, arguments):
    """play.main in this process; returns (exit code, stdout, stderr)."""
    capsys.readouterr()
    code = play.main(arguments)
    out, err = capsys.readouterr()
    return code, out, err


def episodes(out):
    """The (score, length, ending) of each episode line printed."""
    return [(float(score), int(length), ending)
            for _, score, length, ending, *_ in EPISODE.findall(out)]


def reference(path, seed, count, checkpoint_name="last"):
    """Scores and lengths of `count` test episodes run here as the Trainer tests: the run's test
    env and agent, seeded from `seed` as play seeds them, with the checkpoint's agent state."""
    with open(os.path.join(path, "config.yaml")) as file:
        resolved = yaml.safe_load(file)["resolved"]
    scope = namespace()
    execute("header", resolved["header"], scope)
    env = evaluate("environment", resolved["test_environment"], scope)
    agent = evaluate("agent", resolved["agent"], scope)
    seeding.seed_globals(seed)
    env.set_seed(seeding.test_env_seed(seed))
    agent.initialize(env.observation_spec, env.action_spec, seed=seeding.agent_seed(seed))
    agent.load_state_dict(checkpoint.load(checkpoint.find(path, checkpoint_name))["agent"])
    results = []
    with set_exploration_type(agent.test_exploration), torch.no_grad():
        for _ in range(count):
            episode = env.rollout(env.max_episode_steps, agent.test_policy, break_when_any_done=True,
                                  auto_reset=True)
            results.append((episode.get(("next", "reward")).sum().item(), episode.numel()))
    env.close()
    return results


def assert_same_episodes(printed, expected):
    assert len(printed) == len(expected)
    for (score, length, _), (expected_score, expected_length) in zip(printed, expected):
        assert length == expected_length
        assert score == pytest.approx(expected_score, abs=2e-3)


def count_mp4_frames(path):
    reader = imageio.get_reader(path)
    try:
        return reader.count_frames()
    finally:
        reader.close()


@needs_renderer
def test_pendulum_video(runs, capsys, tmp_path):
    video = tmp_path / "videos" / "pendulum.mp4"  # the folder is created
    code, out, err = run(capsys, ["--path", runs["pendulum"], "--video", str(video), "--episodes", "2",
                                  "--seed", "3"])
    assert code == 0, err
    printed = episodes(out)
    assert [ending for *_, ending in printed] == ["timed out", "timed out"]
    assert_same_episodes(printed, reference(runs["pendulum"], 3, 2))
    assert count_mp4_frames(video) == sum(length + 1 for _, length, _ in printed) == 402
    frame = imageio.get_reader(video).get_data(0)
    assert frame.shape == (500, 500, 3) and frame.std() > 0  # a real picture, not a blank
    assert f"Wrote {video}: 2 episodes" in out and "402 frames at 30 fps" in out
    assert "step_2000.pt" in err  # the last checkpoint was loaded


@needs_renderer
def test_cartpole_video(runs, capsys, tmp_path):
    video = tmp_path / "cartpole.mp4"
    code, out, err = run(capsys, ["--path", runs["cartpole"], "--video", str(video), "--episodes", "2",
                                  "--seed", "1"])
    assert code == 0, err
    printed = episodes(out)
    assert_same_episodes(printed, reference(runs["cartpole"], 1, 2))
    assert count_mp4_frames(video) == 2 * (50 + 1)
    assert imageio.get_reader(video).get_data(10).shape == (96, 128, 3)
    assert "at 100 fps" in out  # dm_control's control rate: 1 / 0.01 s


@needs_renderer
def test_gif_video_and_default_one_episode(runs, capsys, tmp_path):
    video = tmp_path / "cartpole.gif"
    code, out, err = run(capsys, ["--path", runs["cartpole"], "--video", str(video), "--checkpoint", "250"])
    assert code == 0, err
    printed = episodes(out)
    assert_same_episodes(printed, reference(runs["cartpole"], 0, 1, checkpoint_name="250"))
    # Pillow merges identical consecutive GIF frames (adding up their delays), so the total
    # duration counts the frames: 51 frames of 20 ms (the shortest delay players honour).
    durations = []
    with Image.open(video) as image:
        for index in range(image.n_frames):
            image.seek(index)
            durations.append(image.info["duration"])
    assert sum(durations) == 51 * 20 and len(durations) > 1
    assert "at 50 fps" in out


def test_scores_without_video_and_seed(runs, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, out, err = run(capsys, ["--path", runs["pendulum"], "--episodes", "4", "--seed", "3"])
    assert code == 0, err
    printed = episodes(out)
    assert_same_episodes(printed, reference(runs["pendulum"], 3, 4))
    assert "without rendering" in err
    code, other, _ = run(capsys, ["--path", runs["pendulum"], "--episodes", "4", "--seed", "4"])
    assert code == 0 and [s for s, *_ in episodes(other)] != [s for s, *_ in printed]
    # The global min and max cover all episodes so far (Tonic printed the episode's).
    lines = EPISODE.findall(out)
    lows, highs = [float(line[4]) for line in lines], [float(line[5]) for line in lines]
    for index, line in enumerate(lines):
        assert float(line[6]) == min(lows[:index + 1]) and float(line[7]) == max(highs[:index + 1])
    # Some episode's extremes lie within earlier ones', so that the check above can fail.
    assert any(line[6] != line[4] or line[7] != line[5] for line in lines)


def test_checkpoint_none_and_overrides(runs, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    code, out, err = run(capsys, ["--path", runs["linear"], "--checkpoint", "none", "--episodes", "1"])
    assert code == 0, err
    assert "untrained" in err and len(episodes(out)) == 1
    # Without a run folder, --agent and --environment are enough.
    code, out, err = run(capsys, ["--agent", "tonic_trl.agents.Constant(0.5)", "--env", PENDULUM,
                                  "--episodes", "1"])
    assert code == 0, err
    assert episodes(out)[0][1:] == (200, "timed out")


def test_render_mode_rebuild_keeps_kwargs():
    from tonic_trl.envs import Gym
    env = Gym("Pendulum-v1", g=5.0)
    play.set_render_mode(env, "rgb_array")
    raw = play.raw_env(env)
    assert raw.render_mode == "rgb_array" and raw.unwrapped.g == 5.0
    env.close()


def test_viewer_environment_in_the_dm_control_runtime(runs, capsys):
    """The adapter handed to dm_control.viewer, driven by the viewer's own Runtime (no window)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # glfw warns that there is no display
        from dm_control.viewer import runtime
    with open(os.path.join(runs["cartpole"], "config.yaml")) as file:
        resolved = yaml.safe_load(file)["resolved"]
    env, agent = play.build(None, resolved["agent"], resolved["test_environment"], seed=2)
    agent.load_state_dict(checkpoint.load(checkpoint.find(runs["cartpole"]))["agent"])
    player = play.Player(env, agent, episodes=2)
    adapter = play.ViewerEnvironment(player)
    engine = runtime.Runtime(adapter, policy=adapter.policy)
    errors = []
    engine.on_error += errors.append
    for _ in range(1000):
        engine.tick(0.25, paused=False)
        if engine.state == runtime.State.STOPPED:
            break
    env.close()
    assert not errors and engine.state == runtime.State.STOPPED
    assert adapter.action_spec().shape == (1,)
    printed = episodes(capsys.readouterr().out)
    assert_same_episodes(printed, reference(runs["cartpole"], 2, 2))  # one episode after the other


# Errors: one line "Error: ..." on stderr, exit code 2, no traceback.
def assert_error(capsys, arguments, *fragments):
    code, out, err = run(capsys, arguments)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), err
    for fragment in fragments:
        assert fragment in lines[0]
    return lines[0]


def test_missing_run_folder_lists_runs(runs, capsys, monkeypatch):
    pendulum = os.path.dirname(os.path.dirname(runs["pendulum"]))  # .../Pendulum-v1
    assert_error(capsys, ["--path", os.path.join(pendulum, "NormalRandom", "7"), "--episodes", "1"],
                 "does not exist", f"run folders under {os.path.join(pendulum, 'NormalRandom')}: "
                 f"{os.path.join(pendulum, 'NormalRandom', '0')}")
    assert_error(capsys, ["--path", pendulum, "--episodes", "1"], "no config.yaml",
                 os.path.join(pendulum, "Linear", "0"), os.path.join(pendulum, "NormalRandom", "0"))
    monkeypatch.chdir(os.path.dirname(pendulum))
    assert_error(capsys, ["--path", "Nowhere/X/0", "--episodes", "1"], "run folders under .:",
                 "Pendulum-v1/NormalRandom/0", "cartpole-balance/OrnsteinUhlenbeck/0")


def test_missing_checkpoint_lists_steps(runs, capsys, tmp_path):
    assert_error(capsys, ["--path", runs["pendulum"], "--checkpoint", "1500", "--episodes", "1"],
                 "no checkpoint at step 1500", "available: 1000, 2000")
    assert_error(capsys, ["--path", runs["pendulum"], "--checkpoint", "best", "--episodes", "1"],
                 "'last', 'none' or a step")
    empty = tmp_path / "run"
    empty.mkdir()
    (empty / "config.yaml").write_text((open(os.path.join(runs["pendulum"], "config.yaml")).read()))
    assert_error(capsys, ["--path", str(empty), "--episodes", "1"], "no checkpoint in", "--checkpoint none")


def test_incompatible_checkpoint_names_the_shapes(runs, capsys):
    line = assert_error(capsys, ["--path", runs["linear"], "--env", CARTPOLE, "--episodes", "1"],
                        "does not fit Linear on cartpole-balance (observation [5], action [1])",
                        "policy.module.weight is [1, 3] in the checkpoint but [1, 5] here",
                        "the run's Linear() on tonic_trl.envs.Gym('Pendulum-v1')")
    assert "size mismatch" in line  # torch's own error follows
    assert_error(capsys, ["--path", runs["pendulum"], "--agent", "Linear()", "--header", LINEAR_HEADER,
                          "--episodes", "1"],
                 "does not fit Linear on Pendulum-v1", "missing from the checkpoint: policy.module.weight",
                 "not in this agent: policy.generator")


def test_bad_arguments(runs, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = runs["pendulum"]
    assert_error(capsys, ["--path", path], "no display", "--video")
    assert_error(capsys, ["--path", path, "--video", "out.avi"], ".mp4 or .gif")
    assert_error(capsys, ["--path", path, "--episodes", "0"], "at least 1")
    assert_error(capsys, ["--path", path, "--video", "x.mp4", "--fps", "0"], "--fps")
    assert_error(capsys, ["--episodes", "1"], "--path")
    assert_error(capsys, ["--path", path, "--agent", "tonic_trl.agents.NoSuchAgent()", "--episodes", "1"],
                 "could not evaluate --agent", "NoSuchAgent")
    assert_error(capsys, ["--path", path, "--episodes", "1", "--device", "banana"], "--device", "'banana'")
    with pytest.raises(SystemExit) as exit_:
        play.main(["--path", path, "--seed", "x"])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.startswith("Error: argument --seed")


def _child_env(**changes):
    """This environment as a user's headless shell has it: no display, no renderer chosen (this
    process may have set MUJOCO_GL and PYOPENGL_PLATFORM)."""
    dropped = ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")
    env = {key: value for key, value in os.environ.items() if key not in dropped}
    env.update(changes)
    return env


@needs_renderer
def test_module_records_headless_by_default(runs, tmp_path):
    """`python -m tonic_trl.play` with no DISPLAY and no MUJOCO_GL picks an offscreen backend."""
    video = tmp_path / "cartpole.mp4"
    result = subprocess.run([sys.executable, "-m", "tonic_trl.play", "--path", runs["cartpole"],
                             "--video", str(video)], env=_child_env(), capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert len(episodes(result.stdout)) == 1 and count_mp4_frames(video) == 51


def _assert_renderer_advice(result, video):
    """Exit code 2, and stderr ends in the one error line (after at most the 'Loaded' line)."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr
    assert len(lines) <= 2 and all(line.startswith("Loaded ") for line in lines[:-1]), result.stderr
    for fragment in ("Error: ", "MUJOCO_GL=osmesa", "MUJOCO_GL=egl", "libegl1", "libosmesa6"):
        assert fragment in lines[-1]
    assert not video.exists()


def _play_video(runs, video, **env):
    return subprocess.run([sys.executable, "-m", "tonic_trl.play", "--path", runs["cartpole"],
                           "--video", str(video)], env=_child_env(**env), capture_output=True, text=True,
                          timeout=120)


def test_module_without_a_renderer_says_what_to_install(runs, tmp_path):
    """MUJOCO_GL=osmesa where OSMesa is missing: one clear line."""
    video = tmp_path / "cartpole.mp4"
    result = _play_video(runs, video, MUJOCO_GL="osmesa")
    if result.returncode == 0:  # OSMesa is installed here: then the fallback records
        assert count_mp4_frames(video) == 51
        return
    _assert_renderer_advice(result, video)


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler to build the stand-in library")
def test_renderer_that_fails_to_start_and_to_free_itself(runs, tmp_path):
    """As on the CI image: PyOpenGL loads an OSMesa that lacks OSMesaCreateContextExt, so the
    context fails after the checkpoint is loaded, and again in its __del__ (no traceback then)."""
    source = tmp_path / "osmesa.c"
    source.write_text("void *OSMesaGetCurrentContext(void) { return 0; }\n"
                      "unsigned glGetError(void) { return 0; }\n")
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(tmp_path / "libOSMesa.so"), str(source)], check=True)
    video = tmp_path / "cartpole.mp4"
    result = _play_video(runs, video, MUJOCO_GL="osmesa", LD_LIBRARY_PATH=str(tmp_path))
    assert "OSMesaCreateContextExt" in result.stderr, result.stderr  # the stand-in was loaded
    _assert_renderer_advice(result, video)


def test_quiet_renderer_cleanup_drops_only_opengl_errors():
    code = ("import sys; from tonic_trl.play import quiet_renderer_cleanup; quiet_renderer_cleanup()\n"
            "from OpenGL.error import NullFunctionError\n"
            "class Context:\n    def __del__(self): raise NullFunctionError('OSMesaDestroyContext')\n"
            "class Other:\n    def __del__(self): raise ValueError('a real bug')\n"
            "Context(); Other()\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "a real bug" in result.stderr and "OSMesaDestroyContext" not in result.stderr


def _scores(capsys, arguments):
    code, out, err = run(capsys, arguments)
    assert code == 0, err
    return episodes(out)


def test_play_runs_every_env_the_trainer_accepts(runs, capsys, monkeypatch):
    """A batch plays as one env of it (with the same seed, the same episode as that env alone);
    an unwrapped TorchRL env gets the trainer's adaptation, and its own limit ends it."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    path = runs["pendulum"]
    (alone,) = _scores(capsys, ["--path", path, "--episodes", "1", "--seed", "4"])
    (batch,) = _scores(capsys, ["--path", path, "--episodes", "1", "--seed", "4", "--environment",
                                "tonic_trl.envs.distribute(lambda: tonic_trl.envs.Gym('Pendulum-v1'), 1, 2)"])
    assert batch == alone and alone[1:] == (200, "timed out")
    (gymenv,) = _scores(capsys, ["--path", path, "--episodes", "1", "--seed", "4",
                                 "--environment", "torchrl.envs.GymEnv('Pendulum-v1')"])
    assert gymenv[1:] == (200, "truncated")  # gymnasium's TimeLimit, not a Timeouts transform
    (serial,) = _scores(capsys, ["--path", path, "--episodes", "1", "--seed", "4", "--environment",
                                 "torchrl.envs.SerialEnv(2, lambda: torchrl.envs.GymEnv('Pendulum-v1'))"])
    assert serial == gymenv


def test_an_env_play_cannot_render_is_one_line():
    from torchrl.envs import Compose, PendulumEnv

    from tonic_trl.envs import TonicTransformedEnv
    from tonic_trl.train import UserError
    env = TonicTransformedEnv(PendulumEnv(), Compose())
    with pytest.raises(UserError, match="^play can't record PendulumEnv: a PendulumEnv is neither a gymnasium "
                                        r"nor a dm_control env; play it without rendering \(--episodes N"):
        play.set_render_mode(env, "rgb_array")
    with pytest.raises(UserError, match="^play can't show PendulumEnv"):
        play.watch(env, None)
