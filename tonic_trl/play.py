"""Watches a trained agent: `python -m tonic_trl.play --path RUN`, in a window or as a video.

The agent and the env come from the run's config.yaml (the test environment is
preferred) unless `--agent` / `--environment` override them; the `--header` code
runs first, as in train. The checkpoint's weights are loaded (`--checkpoint
last|none|N`) and the agent's test policy runs under its test exploration type.

- With a display: gymnasium renders in `render_mode="human"`, PyBullet in its
  GUI and the DeepMind Control Suite in `dm_control.viewer`. Episodes follow each
  other until the window is closed, Ctrl+C is pressed or `--episodes` are done.
- Headless: `--video out.mp4` (or `.gif`) records `--episodes` episodes (1 by
  default) offscreen. A video holds the frame after each reset and one frame
  after every step, so an episode of L steps gives L + 1 frames. MuJoCo renders
  through EGL when there is no display (OSMesa if EGL does not load).
- `--episodes N` without `--video` and without a display only plays and prints.

At the end of every episode one line gives its number, score, length, how it
ended, its min and max reward and the min and max reward over all episodes so far.
`--seed` seeds the env (and the agent's initialization) as training seeds its
test env, so the scores are reproducible.
"""

import argparse
import importlib.util
import math
import os
import re
import subprocess
import sys

VIDEO_FORMATS = (".mp4", ".gif")
RENDERER_ADVICE = ("install the Debian packages libegl1 and libgl1 to render with MUJOCO_GL=egl, "
                   "or libosmesa6 to render with MUJOCO_GL=osmesa")
_GL_ERROR = re.compile(r"OpenGL|MUJOCO_GL|PYOPENGL|EGL|OSMesa|glGetError|GLFW", re.IGNORECASE)
_PROBE = "import mujoco; context = mujoco.GLContext(16, 16); context.make_current(); context.free()"


def has_display():
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _backend_works(backend):
    """Whether MuJoCo can open an offscreen context with `backend`, tried in a child process
    (MUJOCO_GL is read once, when mujoco is imported)."""
    try:
        result = subprocess.run([sys.executable, "-c", _PROBE], env={**os.environ, "MUJOCO_GL": backend},
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return False
    return result.returncode == 0


def prepare_offscreen():
    """Before torchrl (which imports mujoco) is imported, on a machine without a display: picks
    MUJOCO_GL for offscreen rendering, EGL else OSMesa. A MUJOCO_GL set by the user is kept.

    Returns False when MuJoCo has no offscreen backend here, else True."""
    if os.environ.get("MUJOCO_GL") or importlib.util.find_spec("mujoco") is None:
        return True
    for backend in ("egl", "osmesa"):
        if _backend_works(backend):
            os.environ["MUJOCO_GL"] = backend
            return True
    return False


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit code 2, like every other bad input
        print(f"Error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def parser():
    parser = _Parser(prog="python -m tonic_trl.play", description=__doc__.splitlines()[0])
    parser.add_argument("--path", help="a run folder (holding config.yaml and checkpoints/)")
    parser.add_argument("--checkpoint", default="last", help="'last' (default), 'none' or a step")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="where the agent acts (default cpu, whatever device "
                                                        "the run trained on; auto: CUDA when available)")
    parser.add_argument("--header", help="Python code run before the agent and env are evaluated")
    parser.add_argument("--agent", help="overrides the run's agent")
    parser.add_argument("--environment", "--env", help="overrides the run's (test) environment")
    parser.add_argument("--episodes", type=int, help="stop after this many episodes (default with --video: 1)")
    parser.add_argument("--video", help="record offscreen into this .mp4 or .gif file")
    parser.add_argument("--fps", type=float, help="video frame rate (default: the env's)")
    parser.add_argument("--verbose", action="store_true",
                        help="also print the libraries' INFO lines (TorchRL's storage line, simulators' banners)")
    parser.add_argument("--threads", help="torch's CPU threads, at most the cores this process may use "
                                          "(default 1: tonic_trl/threads.py says why)")
    return parser


def quiet_renderer_cleanup():
    """Drops the errors an OpenGL context raises in `__del__` when it fails to free itself, as
    dm_control's does after failing to start (e.g. OSMesa missing): unraisable, they would print
    a traceback after the one-line error. Other unraisable errors still print."""
    report = sys.unraisablehook

    def hook(unraisable):
        if not type(unraisable.exc_value).__module__.startswith("OpenGL"):
            report(unraisable)

    sys.unraisablehook = hook


def main(argv=None):
    args = parser().parse_args(argv)
    from tonic_trl.logger import quiet_libraries
    quiet_libraries(args.verbose)  # before torchrl is imported
    display = has_display()
    renderer = True
    if args.video:
        quiet_renderer_cleanup()  # kept to the end: the failed context may be freed at exit
    if not display:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame (classic control) draws without one
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if args.video:
            renderer = prepare_offscreen()
    try:
        from tonic_trl import train  # imports torchrl, hence mujoco and its MUJOCO_GL backend
    except Exception as error:
        if os.environ.get("MUJOCO_GL"):
            print(f"Error: {renderer_failure(_error_text(error))}", file=sys.stderr)
            return 2
        raise
    try:
        play(args, window=display and not args.video, renderer=renderer)
    except train.UserError as error:
        print(f"Error: {error}", file=sys.stderr)
        return 2
    except ImportError as error:
        print(f"Error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("Stopped.", file=sys.stderr)
        return 130
    return 0


def renderer_failure(detail, renderer=True):
    """The one line saying that MuJoCo has no offscreen renderer, and what to install."""
    backend = os.environ.get("MUJOCO_GL")
    which = f"with MUJOCO_GL={backend}" if renderer and backend else "with MUJOCO_GL=egl or osmesa"
    return f"MuJoCo cannot render offscreen {which} ({' '.join(str(detail).split())}); {RENDERER_ADVICE}"


def _error_text(error):
    return f"{type(error).__name__}: {error}"


def _check_arguments(args, window, error):
    if args.episodes is not None and args.episodes < 1:
        raise error(f"--episodes must be at least 1, not {args.episodes}")
    if args.fps is not None and not args.fps > 0:
        raise error(f"--fps must be positive, not {args.fps}")
    if args.video and os.path.splitext(args.video)[1].lower() not in VIDEO_FORMATS:
        raise error(f"--video {args.video}: the file must end in {' or '.join(VIDEO_FORMATS)}")
    if not args.video and not window and args.episodes is None:
        raise error("no display to show the agent in (DISPLAY is not set): record a video instead, "
                    "e.g. --video play.mp4 --episodes 3, or pass --episodes N to only print the scores")
    if args.path is None and (args.agent is None or args.environment is None):
        raise error("pass --path RUN_FOLDER (or both --agent and --environment)")


def play(args, window, renderer=True):
    """Everything `python -m tonic_trl.play` does after parsing; raises UserError on bad input."""
    from tonic_trl.threads import ThreadsError, configure
    from tonic_trl.train import UserError
    _check_arguments(args, window, UserError)
    try:  # before anything runs torch
        configure(getattr(args, "threads", None), device=args.device)
    except ThreadsError as error:
        raise UserError(str(error)) from None
    resolved, checkpoint_file = {}, None
    if args.path is not None:
        resolved = read_run(args.path, UserError)
        checkpoint_file = find_checkpoint(args.path, args.checkpoint, UserError)
    header = args.header or resolved.get("header")
    agent_text = args.agent or resolved.get("agent")
    environment_text = args.environment or resolved.get("test_environment") or resolved.get("environment")
    if agent_text is None or environment_text is None:
        missing = "agent" if agent_text is None else "environment"
        raise UserError(f"{args.path}/config.yaml names no {missing}: pass --{missing}")

    mode = "rgb_array" if args.video else ("human" if window else None)
    try:
        env, agent = build(header, agent_text, environment_text, args.seed, mode, args.device)
    except UserError as error:  # dm_control loads its renderer on import, when the env is built
        if mode == "rgb_array" and _GL_ERROR.search(str(error)):
            raise UserError(renderer_failure(error, renderer)) from None
        raise
    try:
        if checkpoint_file is not None:
            load_weights(agent, env, checkpoint_file, args, resolved)
        elif args.path is not None:
            print("Playing the untrained agent (--checkpoint none)", file=sys.stderr)
        if args.video:
            record(env, agent, args.video, args.episodes or 1, args.fps, renderer)
        elif window:
            watch(env, agent, args.episodes)
        else:
            print(f"No display: playing {args.episodes} episodes without rendering "
                  "(record them with --video)", file=sys.stderr)
            Player(env, agent, args.episodes).run()
    finally:
        env.close()


# The run folder.
def run_folders(root, depth=3, limit=2000):
    """Folders holding a config.yaml under `root`, at most `depth` levels down."""
    found, visited = [], 0
    root = os.path.normpath(root)
    for current, directories, files in os.walk(root):
        visited += 1
        if "config.yaml" in files and current != root:
            found.append(os.path.normpath(current))
            directories[:] = []
            continue
        level = 0 if current == root else os.path.relpath(current, root).count(os.sep) + 1
        if level >= depth or visited > limit:
            directories[:] = []
        directories[:] = sorted(name for name in directories
                                if not name.startswith(".") and name != "checkpoints")
    return sorted(found)


def _listing(paths, shown=8):
    text = ", ".join(paths[:shown])
    return text + (f" and {len(paths) - shown} more" if len(paths) > shown else "")


def read_run(path, error):
    """The `resolved` part of a run's config.yaml; errors list the run folders that exist."""
    import yaml
    if not os.path.isdir(path):
        existing = os.path.dirname(os.path.normpath(path)) or "."
        while not os.path.isdir(existing):
            existing = os.path.dirname(existing) or "."
        runs = run_folders(existing)
        where = f"run folders under {existing}: {_listing(runs)}" if runs \
            else f"there is no run folder under {os.path.abspath(existing)}"
        raise error(f"--path {path} does not exist; {where}")
    config_file = os.path.join(path, "config.yaml")
    if not os.path.isfile(config_file):
        runs = run_folders(path)
        inside = f"; run folders inside it: {_listing(runs)}" if runs else ""
        raise error(f"--path {path} has no config.yaml: not a tonic_trl run folder{inside}")
    try:
        with open(config_file) as file:
            config = yaml.safe_load(file) or {}
    except yaml.YAMLError as problem:
        raise error(f"{config_file} is not valid YAML ({type(problem).__name__})") from None
    return config.get("resolved", config) if isinstance(config, dict) else {}


def find_checkpoint(path, name, error):
    from tonic_trl import checkpoint
    try:
        return checkpoint.find(path, name)
    except checkpoint.CheckpointError as problem:
        hint = "; play the untrained agent with --checkpoint none" if name == "last" else ""
        raise error(f"{problem}{hint}") from None


# The agent and the env.
def build(header, agent_text, environment_text, seed, render_mode=None, device="cpu"):
    """Evaluates the snippets as train does, then seeds the env and initializes the agent on
    `device` (over any device in the agent's expression: a run trained on a GPU plays anywhere)."""
    from tonic_trl import devices, seeding
    from tonic_trl.agents import Agent
    from tonic_trl.train import UserError, _describe, evaluate, execute, make_environment, namespace
    try:
        device = devices.resolve(device)
    except devices.DeviceError as error:
        raise UserError(f"--device: {error}") from None
    scope = namespace()
    execute("header", header, scope)
    env = single_env(make_environment("environment", environment_text, scope))
    try:
        if render_mode is not None:
            set_render_mode(env, render_mode)
        agent = evaluate("agent", agent_text, scope)
        if not isinstance(agent, Agent):
            raise UserError(f"--agent {agent_text!r} gave a {type(agent).__name__}, not a tonic_trl agent")
        agent.device = device
        seeding.seed_globals(seed)
        env.set_seed(seeding.test_env_seed(seed))
        try:
            agent.initialize(env.observation_spec, env.action_spec, seed=seeding.agent_seed(seed))
        except Exception as error:
            raise UserError(f"{agent.name}.initialize() failed on {env_name(env)}: {_describe(error)}") from None
        if getattr(agent, "test_policy", None) is None:
            raise UserError(f"agent {agent.name} has no test_policy after initialize()")
    except BaseException:
        env.close()
        raise
    return env, agent


def single_env(env):
    """`env` (as the trainer adapts it), or for a batch of envs one env of the same kind under
    the same transforms: play runs one env."""
    from torchrl.envs import Compose, TransformedEnv
    from torchrl.envs.batched_envs import BatchedEnvBase

    from tonic_trl.envs import TonicEnv, TonicTransformedEnv
    from tonic_trl.envs.workers import Workers
    from tonic_trl.envs.wrap import unwrap
    from tonic_trl.train import UserError
    base = env.base_env if isinstance(env, TransformedEnv) else env  # (the trainer's adaptation: one level)
    if isinstance(base, TonicEnv) and (base.batch_size.numel() != 1 or not isinstance(base.workers, Workers)):
        if base.factory is None:
            raise UserError(f"play runs one env, not a batch of {base.batch_size.numel()}: pass a single env")
        one = TonicEnv(Workers([base.factory()]), name=base.name, batched=False, factory=base.factory,
                       default_max_episode_steps=base.default_max_episode_steps,
                       observation_layout=base.observation_layout)
    elif isinstance(base, BatchedEnvBase):
        one = base.create_env_fn[0](**base.create_env_kwargs[0])
    else:
        return env
    _, transforms = unwrap(env)
    env.close(raise_if_closed=False)  # (a batch not started yet counts as closed)
    return TonicTransformedEnv(one, Compose(*transforms))


def env_name(env):
    return getattr(env, "name", None) or type(env).__name__


def raw_env(env):
    """The gymnasium env under a single env (a tonic_trl env's, a GymEnv's), else None."""
    from torchrl.envs import TransformedEnv

    from tonic_trl.envs import TonicEnv
    from tonic_trl.envs.state import gym_env
    base = env.base_env if isinstance(env, TransformedEnv) else env
    if isinstance(base, TonicEnv):
        return base.workers.envs[0]
    return gym_env(base)


def _set_raw_env(env, raw):
    from torchrl.envs import TransformedEnv

    from tonic_trl.envs import TonicEnv
    base = env.base_env if isinstance(env, TransformedEnv) else env
    if isinstance(base, TonicEnv):
        base.workers.envs[0] = raw
    else:  # a GymEnv: its gymnasium env (GymWrapper keeps it in `_env`)
        base._env = raw


def control_environment(env):
    """The dm_control `control.Environment` under a single env (a ControlSuite's, a DMControlEnv's),
    else None."""
    from torchrl.envs import TransformedEnv

    from tonic_trl.envs.state import dm_control_env
    raw = raw_env(env)
    if raw is not None:
        return raw.unwrapped.environment if is_control_suite(raw) else None
    return dm_control_env(env.base_env if isinstance(env, TransformedEnv) else env)


def _unrenderable(env, where):
    """The error for an env that is neither a gymnasium nor a dm_control env."""
    from torchrl.envs import TransformedEnv

    from tonic_trl.train import UserError
    base = env.base_env if isinstance(env, TransformedEnv) else env
    return UserError(f"play can't {where} {env_name(env)}: a {type(base).__name__} is neither a gymnasium nor "
                     "a dm_control env; play it without rendering (--episodes N, no --video)")


def is_control_suite(raw):
    from tonic_trl.envs.control_suite import ControlSuiteEnv
    return isinstance(raw.unwrapped, ControlSuiteEnv)


def is_bullet(raw):
    kind = type(raw.unwrapped)
    return "Bullet" in kind.__name__ or kind.__module__.startswith("pybullet")


def set_render_mode(env, mode):
    """Rebuilds the gymnasium env under `env` with `render_mode=mode`, from its own spec (so
    with the same id, keyword arguments and time limit). dm_control envs render through their physics."""
    import gymnasium

    from tonic_trl.envs.state import time_limits
    from tonic_trl.train import UserError
    raw = raw_env(env)
    if raw is None:
        if control_environment(env) is None:
            raise _unrenderable(env, "record" if mode == "rgb_array" else "show")
        return
    if is_control_suite(raw) or getattr(raw, "render_mode", None) == mode:
        return
    name = env_name(env)
    modes = raw.metadata.get("render_modes", [])
    if mode not in modes:
        raise UserError(f"{name} cannot render in mode {mode!r} (its modes: {', '.join(modes) or 'none'})")
    if raw.spec is None:
        raise UserError(f"{name} has no gymnasium spec to rebuild it with render_mode={mode!r}: "
                        f"pass render_mode={mode!r} in --environment")
    limits = time_limits(raw)  # (tonic_trl's raw envs have none: their limit is Timeouts')
    try:
        rebuilt = gymnasium.make(raw.spec, max_episode_steps=limits[0]._max_episode_steps if limits else -1,
                                 render_mode=mode)
    except Exception as error:
        raise UserError(f"could not rebuild {name} with render_mode={mode!r}: "
                        f"{type(error).__name__}: {error}") from None
    _set_raw_env(env, rebuilt)
    raw.close()


def _flatten(state, prefix=""):
    if isinstance(state, dict):
        for key, value in state.items():
            yield from _flatten(value, f"{prefix}{key}.")
    elif isinstance(state, (list, tuple)) and state and isinstance(state[0], dict):
        for index, value in enumerate(state):
            yield from _flatten(value, f"{prefix}{index}.")
    else:
        yield prefix[:-1], state


def _dims(shape):
    return "[" + ", ".join(map(str, shape)) + "]"


def _shape(value):
    return _dims(value.shape)


def state_differences(expected, saved):
    """What differs between a fresh agent's state dict and a checkpoint's: the keys whose
    tensors disagree in shape, the keys the checkpoint lacks and those it has in excess."""
    import torch
    fresh, stored = dict(_flatten(expected)), dict(_flatten(saved))
    shapes = [f"{key} is {_shape(stored[key])} in the checkpoint but {_shape(value)} here"
              for key, value in fresh.items()
              if key in stored and torch.is_tensor(value) and torch.is_tensor(stored[key])
              and value.shape != stored[key].shape]
    missing = [key for key in fresh if key not in stored]
    unexpected = [key for key in stored if key not in fresh]
    return shapes, missing, unexpected


def load_weights(agent, env, checkpoint_file, args, resolved):
    from tonic_trl import checkpoint
    from tonic_trl.train import UserError
    try:
        state = checkpoint.load(checkpoint_file)
    except checkpoint.CheckpointError as error:
        raise UserError(str(error)) from None
    if not isinstance(state.get("agent"), dict):
        raise UserError(f"checkpoint {checkpoint_file} holds no agent state")
    try:
        expected = agent.state_dict()
    except Exception:
        expected = {}
    try:
        agent.load_state_dict(state["agent"])
    except Exception as error:
        shapes, missing, unexpected = state_differences(expected, state["agent"])
        details = shapes[:3] + ([f"{len(shapes) - 3} more tensors differ in shape"] if len(shapes) > 3 else [])
        if not shapes and missing:  # (a shape mismatch says enough; lazily built parts may differ too)
            details.append(f"missing from the checkpoint: {_listing(missing, 5)}")
        if not shapes and unexpected:
            details.append(f"not in this agent: {_listing(unexpected, 5)}")
        from tonic_trl.models import observation_size
        size = observation_size(env.observation_spec)  # an int, or {key: size} for a dict observation
        observation = _dims([size]) if isinstance(size, int) else "{" + ", ".join(
            f"{key}: {_dims([value])}" for key, value in size.items()) + "}"
        trained = resolved.get("test_environment") or resolved.get("environment")
        built = f"{agent.name} on {env_name(env)} " \
                f"(observation {observation}, action {_dims(env.action_spec.shape[-1:])})"
        overridden = args.agent is not None or args.environment is not None
        origin = f", the run's {resolved.get('agent')} on {trained}" if overridden and trained else ""
        message = " ".join(str(error).split())  # torch's error spans lines
        limit = 160 if shapes else 400
        message = f"{type(error).__name__}: {message[:limit]}{'...' if len(message) > limit else ''}"
        raise UserError(f"checkpoint {checkpoint_file} does not fit {built}{origin}: "
                        f"{'; '.join(details + [message])}") from None
    print(f"Loaded {checkpoint_file}", file=sys.stderr)


# Playing.
class Player:
    """Runs the agent's test policy in a single env, one step at a time, and prints a line at
    every episode end. `on_frame` is called after each reset and each step (to render)."""

    def __init__(self, env, agent, episodes=None, on_frame=None, output=None):
        from tonic_trl.train import UserError
        self.error = UserError
        from tonic_trl.devices import OnDevice
        self.env, self.agent = env, agent
        self.policy = OnDevice(agent.test_policy, getattr(agent, "device", None) or "cpu")
        self.limit, self.on_frame = episodes, on_frame
        self.output = output or sys.stdout
        timeouts = getattr(env, "timeouts", None)  # the Timeouts transform of a tonic_trl env
        self.max_episode_steps = timeouts.max_episode_steps if timeouts is not None else None
        self.terminal_timeouts = timeouts.terminal if timeouts is not None else False
        self.episodes = 0
        self.scores, self.lengths = [], []
        self.global_min, self.global_max = math.inf, -math.inf
        self.tensordict, self.rewards = None, []

    @property
    def finished(self):
        return self.limit is not None and self.episodes >= self.limit

    def reset(self):
        self.tensordict = self.env.reset()
        self.rewards = []
        if self.on_frame is not None:
            self.on_frame()
        return self.tensordict

    def act(self):
        """The test policy's action for the current observation."""
        import torch
        from torchrl.envs.utils import set_exploration_type
        with set_exploration_type(self.agent.test_exploration), torch.no_grad():
            self.tensordict.update(self.policy(self.tensordict))
        action = self.tensordict.get("action")
        if not torch.isfinite(action).all():
            raise self.error(f"the agent's test policy gave a non-finite action after "
                             f"{len(self.rewards)} steps of episode {self.episodes + 1}")
        return action

    def step(self, action=None):
        """Steps the env (with `action`, else the one from `act`); True when the episode ends."""
        import torch
        if action is not None:
            action = torch.as_tensor(action, dtype=self.env.action_spec.dtype).reshape(self.env.action_spec.shape)
            self.tensordict.set("action", action)
        try:
            tensordict = self.env.step(self.tensordict)
        except FloatingPointError as error:
            raise self.error(str(error)) from None
        following = tensordict.get("next")
        self.rewards.append(float(following.get("reward").item()))
        self.tensordict = self.env.step_mdp(tensordict)
        if self.on_frame is not None:
            self.on_frame()
        if following.get("done").item():
            self.end_episode(bool(following.get("terminated").item()))
            return True
        return False

    def end_episode(self, terminated):
        self.episodes += 1
        length, score = len(self.rewards), sum(self.rewards)
        low, high = min(self.rewards), max(self.rewards)
        self.global_min, self.global_max = min(self.global_min, low), max(self.global_max, high)
        self.scores.append(score)
        self.lengths.append(length)
        if terminated:
            ending = "timed out (terminal)" if self.terminal_timeouts and self._timed_out(length) else "terminated"
        else:
            ending = "timed out" if self._timed_out(length) else "truncated"
        print(f"Episode {self.episodes}: score {score:.3f}, length {length}, {ending}, "
              f"reward min {low:.3f} max {high:.3f}, "
              f"global min {self.global_min:.3f} max {self.global_max:.3f}", file=self.output, flush=True)

    def _timed_out(self, length):
        return self.max_episode_steps is not None and length >= self.max_episode_steps

    def run(self):
        """Plays episodes until the limit is reached (forever without one)."""
        while not self.finished:
            self.reset()
            while not self.step(self.act()):
                pass
        return self.scores


def render_frame(env):
    """One RGB frame (H, W, 3) uint8 of a single env: its gymnasium env's (rgb_array mode), or its
    dm_control physics'."""
    import numpy as np

    from tonic_trl.train import UserError
    raw = raw_env(env)
    if raw is not None:
        frame = raw.render()
    else:
        environment = control_environment(env)
        if environment is None:
            raise _unrenderable(env, "record")
        frame = environment.physics.render(height=480, width=640, camera_id=0)
    name = env_name(env)
    if frame is None:
        raise UserError(f"{name} rendered no frame (is its render_mode 'rgb_array'?)")
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[-1] not in (3, 4):
        raise UserError(f"{name} rendered an array of shape {list(frame.shape)}, not an RGB image")
    if frame.dtype != np.uint8:
        frame = np.clip(frame, 0, 255).astype(np.uint8)
    return frame[..., :3]


def default_fps(env):
    environment = control_environment(env)
    if environment is not None:
        return 1 / environment.control_timestep()
    raw = raw_env(env)
    return (raw.metadata.get("render_fps") if raw is not None else None) or 30


class VideoWriter:
    """Frames into an .mp4 (imageio-ffmpeg, H.264) or a .gif (Pillow), opened at the first frame."""

    def __init__(self, path, fps):
        from tonic_trl.train import UserError
        try:
            import imageio.v2  # noqa: F401
            if path.lower().endswith(".mp4"):
                import imageio_ffmpeg  # noqa: F401
        except ImportError as error:
            raise UserError(f"writing videos needs imageio and imageio-ffmpeg: "
                            f"pip install imageio imageio-ffmpeg ({error})") from None
        self.path, self.fps = path, fps
        self.gif = path.lower().endswith(".gif")
        # GIF delays are in hundredths of a second, and players slow down delays under 20 ms.
        self.frame_milliseconds = max(20, 10 * round(100 / fps)) if self.gif else 1000 / fps
        self.fps_written = 1000 / self.frame_milliseconds
        self.frames, self.writer = 0, None

    def append(self, frame):
        import imageio.v2 as imageio
        if self.writer is None:
            folder = os.path.dirname(os.path.abspath(self.path))
            os.makedirs(folder, exist_ok=True)
            if self.gif:
                self.writer = imageio.get_writer(self.path, mode="I", duration=self.frame_milliseconds, loop=0)
            else:  # a block size of 2 keeps any even frame size as it is
                self.writer = imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=self.fps,
                                                 codec="libx264", pixelformat="yuv420p",
                                                 macro_block_size=2, ffmpeg_log_level="error")
        self.writer.append_data(frame)
        self.frames += 1

    def close(self):
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def record(env, agent, path, episodes, fps=None, renderer=True):
    """Plays `episodes` episodes and writes their frames (after each reset and step) to `path`."""
    from tonic_trl.train import UserError
    raw = raw_env(env)
    if raw is None and control_environment(env) is None:
        raise _unrenderable(env, "record")
    mujoco = control_environment(env) is not None or "mujoco" in type(raw.unwrapped).__module__
    fps = fps or default_fps(env)
    writer = VideoWriter(path, fps)

    def on_frame():
        try:
            frame = render_frame(env)
        except UserError:
            raise
        except Exception as error:
            if mujoco or not renderer:
                raise UserError(renderer_failure(_error_text(error), renderer)) from None
            message = " ".join(str(error).split())
            raise UserError(f"could not render {env_name(env)} ({type(error).__name__}: {message})") from None
        writer.append(frame)

    player = Player(env, agent, episodes, on_frame=on_frame)
    try:
        player.run()
    except KeyboardInterrupt:
        writer.close()
        if writer.frames:
            print(f"Interrupted: {path} holds the {writer.frames} frames recorded so far", file=sys.stderr)
        raise
    except BaseException:
        writer.close()
        if writer.frames and os.path.exists(path):
            os.remove(path)  # a half-written video after an error would only mislead
        raise
    writer.close()
    mean = sum(player.scores) / len(player.scores)
    print(f"Wrote {path}: {player.episodes} episodes (mean score {mean:.3f}), {writer.frames} frames "
          f"at {writer.fps_written:g} fps")
    return player


def watch(env, agent, episodes=None):
    """Shows the agent in a window: gymnasium's human mode, PyBullet's GUI or dm_control's viewer."""
    if control_environment(env) is not None:
        return view_control_suite(env, agent, episodes)
    raw = raw_env(env)
    if raw is None:
        raise _unrenderable(env, "show")
    bullet = is_bullet(raw)
    # gymnasium envs in human mode draw themselves in reset() and step(); PyBullet's are drawn
    # (and paced) by render(), which must first run before the reset that opens the GUI.
    on_frame = raw.render if bullet else None
    if bullet:
        raw.unwrapped.render()  # past gymnasium's order check, which refuses a render before reset
    print(f"Showing {env_name(env)}; stop with Ctrl+C", file=sys.stderr)
    player = Player(env, agent, episodes, on_frame=on_frame)
    try:
        player.run()
    except KeyboardInterrupt:
        print(f"Stopped after {player.episodes} episodes", file=sys.stderr)
    return player


class ViewerEnvironment:
    """What `dm_control.viewer` drives (`reset`, `step`, `action_spec`, `physics`), stepping the
    tonic_trl env through a `Player`, so that actions are rescaled, the time feature is added
    and episodes are timed out as in training. A finished episode is followed by the next one
    at once, until `episodes` are done: then the viewer gets the last time step and stops."""

    def __init__(self, player):
        self.player = player
        self.environment = control_environment(player.env)

    @property
    def physics(self):
        return self.environment.physics

    def action_spec(self):
        from dm_env import specs
        spec = self.player.env.action_spec
        return specs.BoundedArray(tuple(spec.shape), "float32", spec.space.low.numpy(), spec.space.high.numpy())

    def _observation(self):
        from tensordict import is_tensor_collection
        observation = self.player.tensordict.get("observation")
        if is_tensor_collection(observation):  # a dict observation
            return {key: value.numpy() for key, value in observation.items()}
        return observation.numpy()

    def reset(self):
        import dm_env
        self.player.reset()
        return dm_env.restart(self._observation())

    def step(self, action):
        import dm_env
        done = self.player.step(action)
        reward = self.player.rewards[-1]  # kept until the next reset
        if done:
            if self.player.finished:
                print(f"{self.player.episodes} episodes played: Backspace plays one more, "
                      "closing the window exits", file=sys.stderr)
                return dm_env.termination(reward, self._observation())
            self.player.reset()
        return dm_env.transition(reward, self._observation())

    def policy(self, time_step):
        return self.player.act().numpy()


def view_control_suite(env, agent, episodes=None):
    try:
        from dm_control import viewer
    except Exception as error:
        from tonic_trl.train import UserError
        raise UserError(f"the dm_control viewer does not load ({type(error).__name__}: {error})") from None
    player = Player(env, agent, episodes)
    environment = ViewerEnvironment(player)
    print("dm_control viewer: Space starts and pauses, Backspace restarts the episode, [ and ] switch cameras, "
          "double-click then Ctrl+drag applies a force; close the window to stop", file=sys.stderr)
    viewer.launch(environment, policy=environment.policy, title=f"tonic_trl: {env_name(env)}")
    return player


if __name__ == "__main__":
    sys.exit(main())
