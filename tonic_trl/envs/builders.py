"""Tonic's environment builders: `Gym`, `Bullet` and `ControlSuite`.

Each returns `TransformedEnv(TonicEnv, Compose(...))`, the stack of `envs.wrap` on
the fast numpy base env, with Tonic's options:
- `terminal_timeouts=False`: the suite's time limit is removed and reaching
  `max_episode_steps` is a truncation, which agents bootstrap from;
- `time_feature=False`: append the remaining-time feature (`TimeFeature`);
- `max_episode_steps="default"`: the suite's own limit;
- `scaled_actions=True`: the agent acts in [-1, 1]; actions are clipped, then
  mapped onto the true bounds;
- `observation_keys=None`: a dict observation is flattened into one vector (Tonic); with
  a list of its keys, "observation" is a nested TensorDict of those entries, in that order
  (see `envs.observations`; the default models concatenate them, each normalized by its own
  statistics).
`ControlSuite(..., from_pixels=True)` sees the task from its camera instead (`envs.pixels`):
uint8 [3 * frames, size, size] stacks of rendered frames, with DrQ-v2's settings by default
(Yarats et al. 2021: 84 x 84, 3 frames, action repeat 2; `control_suite.PixelControlSuiteEnv`).
Other keyword arguments go to the underlying constructor. gymnasium-robotics ids (e.g.
"PointMaze_UMazeDense-v3") are registered when first asked for, if it is installed.
"""

import contextlib
import difflib
import functools
import io

import gymnasium

from tonic_trl import fast
from tonic_trl.envs.control_suite import ControlSuiteEnv, PixelControlSuiteEnv, check_task, split_name
from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.observations import FlatDictObservation
from tonic_trl.envs.workers import Workers
from tonic_trl.envs.wrap import wrap


def _make_gym(name, kwargs, observation_keys=None):
    _gym_spec(name)  # registers a gymnasium-robotics id here too (in a worker process)
    try:
        env = gymnasium.make(name, max_episode_steps=-1, disable_env_checker=True, **kwargs)
    except gymnasium.error.Error as error:
        raise _unknown_gym_env(name, error) from None
    if isinstance(env.observation_space, gymnasium.spaces.Dict):
        return FlatDictObservation(env, observation_keys, name)
    if observation_keys is not None:
        env.close()
        raise ValueError(f"observation_keys need a dict observation; {name}'s is a "
                         f"{type(env.observation_space).__name__}")
    return env


def _unknown_gym_env(name, error):
    names = list(gymnasium.envs.registry.keys())
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    if not _ROBOTICS:
        hint += "; gymnasium-robotics envs need pip install gymnasium-robotics"
    return ValueError(f"unknown gymnasium env {name!r}{hint} ({error})")


_ROBOTICS = []  # [True] once gymnasium-robotics' envs are registered


def _register_robotics():
    """Registers gymnasium-robotics' envs (once); False if it is not installed."""
    if not _ROBOTICS:
        try:
            # Its import prints a notice on the Adroit envs' rewards to stderr, which would
            # break the one-line error of an unknown id (any unknown id comes here first).
            with contextlib.redirect_stderr(io.StringIO()):
                import gymnasium_robotics
        except ImportError:
            return False
        gymnasium.register_envs(gymnasium_robotics)
        _ROBOTICS.append(True)
    return True


def _gym_spec(name):
    """gymnasium's spec of `name`, registering gymnasium-robotics' envs if it is not known yet."""
    try:
        return gymnasium.spec(name)
    except gymnasium.error.Error as error:
        if not _ROBOTICS and _register_robotics():
            return _gym_spec(name)
        raise _unknown_gym_env(name, error) from None


def _gym_limit(name):
    return _gym_spec(name).max_episode_steps


def _register_bullet():
    from tonic_trl.logger import banners_dropped
    try:
        with banners_dropped():  # pybullet's C code prints a "build time" line when imported
            import pybullet  # noqa: F401
            import pybullet_envs_gymnasium  # noqa: F401  (registers the Bullet envs)
    except ImportError as error:
        raise ImportError(f"Bullet needs pybullet: pip install pybullet-envs-gymnasium ({error})") from None


def _make_bullet(name, kwargs, observation_keys=None):
    _register_bullet()
    return QuietConnection(_make_gym(name, kwargs, observation_keys))


class QuietConnection(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """A Bullet env whose connection to its physics server, at its first reset, drops what
    pybullet's C code prints then (`argv[0]=` lines) when the scripts are quiet (`banners_dropped`).
    Recorded in the env's spec, so an env rebuilt from it (play's render modes) is quiet too."""

    def __init__(self, env):
        gymnasium.utils.RecordConstructorArgs.__init__(self)
        gymnasium.Wrapper.__init__(self, env)

    def reset(self, **kwargs):
        if getattr(self.unwrapped, "physicsClientId", -1) >= 0:  # connected: nothing is printed
            return self.env.reset(**kwargs)
        from tonic_trl.logger import banners_dropped
        with banners_dropped():
            return self.env.reset(**kwargs)


def _make_control_suite(domain, task, kwargs, observation_keys=None):
    return ControlSuiteEnv(domain, task, observation_keys=observation_keys, **kwargs)


def build(factory, name, default_limit, terminal_timeouts=False, time_feature=False,
          max_episode_steps="default", scaled_actions=True):
    """One raw env from `factory` in a `TonicEnv`, with Tonic's stack (`wrap`) on top."""
    raw = factory()
    suite_limit = default_limit(raw)
    if max_episode_steps == "default" and suite_limit is None:
        raw.close()
        raise ValueError(f"{name} has no default episode length: pass max_episode_steps")
    base = fast.lean(TonicEnv)(Workers([raw]), name=name, batched=False, factory=factory,
                    default_max_episode_steps=suite_limit,
                    observation_layout=getattr(raw, "observation_layout", None))
    return wrap(base, terminal_timeouts=terminal_timeouts, time_feature=time_feature,
                max_episode_steps=max_episode_steps, scaled_actions=scaled_actions)


def Gym(name, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
        scaled_actions=True, observation_keys=None, **kwargs):
    """A gymnasium env by id, e.g. `Gym("HalfCheetah-v5")`."""
    return _registered(_make_gym, name, terminal_timeouts, time_feature, max_episode_steps, scaled_actions,
                       observation_keys, kwargs)


def Bullet(name, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
           scaled_actions=True, observation_keys=None, **kwargs):
    """A PyBullet env from pybullet_envs_gymnasium, e.g. `Bullet("AntBulletEnv-v0")`."""
    _register_bullet()
    return _registered(_make_bullet, name, terminal_timeouts, time_feature, max_episode_steps, scaled_actions,
                       observation_keys, kwargs)


def _registered(make, name, terminal_timeouts, time_feature, max_episode_steps, scaled_actions, observation_keys,
                kwargs):
    """An env of gymnasium's registry made by `make`, its limit the registry's."""
    limit = _gym_limit(name)
    factory = functools.partial(make, name, kwargs, observation_keys)
    return build(factory, name, lambda raw: limit, terminal_timeouts, time_feature,
                 max_episode_steps, scaled_actions)


def _make_pixel_control_suite(domain, task, kwargs):
    return PixelControlSuiteEnv(domain, task, **kwargs)


def ControlSuite(name, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
                 scaled_actions=True, observation_keys=None, from_pixels=False, size=84, frames=3, action_repeat=2,
                 **kwargs):
    """A DeepMind Control Suite task by 'domain-task', e.g. `ControlSuite("walker-walk")`; with
    `from_pixels`, from its camera (`size`, `frames` and `action_repeat` apply only then)."""
    domain, task = split_name(name)
    check_task(domain, task)
    if from_pixels:
        from tonic_trl.envs.pixels import build_images, image_transforms
        unsupported = [option for option, value in (("time_feature", time_feature), ("observation_keys",
                       observation_keys), ("scaled_actions=False", not scaled_actions)) if value]
        if unsupported:
            raise ValueError(f"ControlSuite(from_pixels=True) does not take {', '.join(unsupported)}")
        factory = functools.partial(_make_pixel_control_suite, domain, task,
                                    dict(kwargs, size=size, action_repeat=action_repeat))
        return build_images(factory, name, image_transforms(size=size, grayscale=False), frames,
                            max_episode_steps=max_episode_steps, terminal_timeouts=terminal_timeouts,
                            default_limit=lambda raw: raw.step_limit)
    factory = functools.partial(_make_control_suite, domain, task, kwargs, observation_keys)
    return build(factory, name, lambda raw: raw.step_limit, terminal_timeouts, time_feature,
                 max_episode_steps, scaled_actions)
