"""Rendering: what lies under a single env (its gymnasium env or dm_control environment), its
render mode, its RGB frames, and MuJoCo's offscreen backend on a machine without a display."""

import importlib.util
import os
import re
import subprocess
import sys

from tonic_trl.cli import UserError

RENDERER_ADVICE = ("install the Debian packages libegl1 and libgl1 to render with MUJOCO_GL=egl, "
                   "or libosmesa6 to render with MUJOCO_GL=osmesa")
GL_ERROR = re.compile(r"OpenGL|MUJOCO_GL|PYOPENGL|EGL|OSMesa|glGetError|GLFW", re.IGNORECASE)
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


def quiet_renderer_cleanup():
    """Drops the errors an OpenGL context raises in `__del__` when it fails to free itself, as
    dm_control's does after failing to start (e.g. OSMesa missing): unraisable, they would print
    a traceback after the one-line error. Other unraisable errors still print."""
    report = sys.unraisablehook

    def hook(unraisable):
        if not type(unraisable.exc_value).__module__.startswith("OpenGL"):
            report(unraisable)

    sys.unraisablehook = hook


def renderer_failure(detail, renderer=True):
    """The one line saying that MuJoCo has no offscreen renderer, and what to install."""
    backend = os.environ.get("MUJOCO_GL")
    which = f"with MUJOCO_GL={backend}" if renderer and backend else "with MUJOCO_GL=egl or osmesa"
    return f"MuJoCo cannot render offscreen {which} ({' '.join(str(detail).split())}); {RENDERER_ADVICE}"


def error_text(error):
    return f"{type(error).__name__}: {error}"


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


def unrenderable(env, where):
    """The error for an env that is neither a gymnasium nor a dm_control env."""
    from torchrl.envs import TransformedEnv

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
    raw = raw_env(env)
    if raw is None:
        if control_environment(env) is None:
            raise unrenderable(env, "record" if mode == "rgb_array" else "show")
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


def render_frame(env):
    """One RGB frame (H, W, 3) uint8 of a single env: its gymnasium env's (rgb_array mode), or its
    dm_control physics'."""
    import numpy as np

    raw = raw_env(env)
    if raw is not None:
        frame = raw.render()
    else:
        environment = control_environment(env)
        if environment is None:
            raise unrenderable(env, "record")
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
    from torchrl.envs import TransformedEnv

    environment = control_environment(env)
    raw = raw_env(env)
    if environment is not None:  # a frame per agent step, which repeats its action (pixel tasks, frame_skip)
        base = env.base_env if isinstance(env, TransformedEnv) else env
        repeat = (getattr(raw.unwrapped, "action_repeat", 1) if raw is not None
                  else getattr(base, "wrapper_frame_skip", 1))
        return 1 / (environment.control_timestep() * repeat)
    return (raw.metadata.get("render_fps") if raw is not None else None) or 30

