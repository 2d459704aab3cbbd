"""Tonic's environment builders: `Gym`, `Bullet` and `ControlSuite`.

Each returns `TransformedEnv(TonicEnv, Compose(...))`, the stack of `envs.wrap` on
the fast numpy base env, with Tonic's options:
- `terminal_timeouts=False`: the suite's time limit is removed and reaching
  `max_episode_steps` is a truncation, which agents bootstrap from;
- `time_feature=False`: append the remaining-time feature (`TimeFeature`);
- `max_episode_steps="default"`: the suite's own limit;
- `scaled_actions=True`: the agent acts in [-1, 1]; actions are clipped, then
  mapped onto the true bounds.
Other keyword arguments go to the underlying constructor.
"""

import difflib
import functools

import gymnasium

from tonic_trl.envs.control_suite import ControlSuiteEnv, check_task, split_name
from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.workers import Workers
from tonic_trl.envs.wrap import wrap


def _make_gym(name, kwargs):
    try:
        return gymnasium.make(name, max_episode_steps=-1, disable_env_checker=True, **kwargs)
    except gymnasium.error.Error as error:
        raise _unknown_gym_env(name, error) from None


def _unknown_gym_env(name, error):
    names = list(gymnasium.envs.registry.keys())
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return ValueError(f"unknown gymnasium env {name!r}{hint} ({error})")


def _gym_limit(name):
    try:
        spec = gymnasium.spec(name)
    except gymnasium.error.Error as error:
        raise _unknown_gym_env(name, error) from None
    return spec.max_episode_steps


def _register_bullet():
    try:
        import pybullet_envs_gymnasium  # noqa: F401  (registers the Bullet envs)
    except ImportError as error:
        raise ImportError(f"Bullet needs pybullet: pip install pybullet-envs-gymnasium ({error})") from None


def _make_bullet(name, kwargs):
    _register_bullet()
    return _make_gym(name, kwargs)


def _make_control_suite(domain, task, kwargs):
    return ControlSuiteEnv(domain, task, **kwargs)


def build(factory, name, default_limit, terminal_timeouts=False, time_feature=False,
          max_episode_steps="default", scaled_actions=True):
    """One raw env from `factory` in a `TonicEnv`, with Tonic's stack (`wrap`) on top."""
    raw = factory()
    suite_limit = default_limit(raw)
    if max_episode_steps == "default" and suite_limit is None:
        raw.close()
        raise ValueError(f"{name} has no default episode length: pass max_episode_steps")
    base = TonicEnv(Workers([raw]), name=name, batched=False, factory=factory,
                    default_max_episode_steps=suite_limit)
    return wrap(base, terminal_timeouts=terminal_timeouts, time_feature=time_feature,
                max_episode_steps=max_episode_steps, scaled_actions=scaled_actions)


def Gym(name, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
        scaled_actions=True, **kwargs):
    """A gymnasium env by id, e.g. `Gym("HalfCheetah-v5")`."""
    limit = _gym_limit(name)
    factory = functools.partial(_make_gym, name, kwargs)
    return build(factory, name, lambda raw: limit, terminal_timeouts, time_feature,
                 max_episode_steps, scaled_actions)


def Bullet(name, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
           scaled_actions=True, **kwargs):
    """A PyBullet env from pybullet_envs_gymnasium, e.g. `Bullet("AntBulletEnv-v0")`."""
    _register_bullet()
    limit = _gym_limit(name)
    factory = functools.partial(_make_bullet, name, kwargs)
    return build(factory, name, lambda raw: limit, terminal_timeouts, time_feature,
                 max_episode_steps, scaled_actions)


def ControlSuite(name, terminal_timeouts=False, time_feature=False, max_episode_steps="default",
                 scaled_actions=True, **kwargs):
    """A DeepMind Control Suite task by 'domain-task', e.g. `ControlSuite("walker-walk")`."""
    domain, task = split_name(name)
    check_task(domain, task)
    factory = functools.partial(_make_control_suite, domain, task, kwargs)
    return build(factory, name, lambda raw: raw.step_limit, terminal_timeouts, time_feature,
                 max_episode_steps, scaled_actions)
