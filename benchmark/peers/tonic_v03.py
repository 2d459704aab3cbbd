"""Runs the original Tonic (v0.3, PyTorch backend) unmodified on gymnasium 1.x / MuJoCo v5.

    python benchmark/peers/tonic_v03.py TONIC_SOURCE [--root DIR] [--threads N] -- TRAIN_FLAGS...

TONIC_SOURCE is a folder holding Tonic's `tonic/` package, e.g. from
`git -C <tonic repo> archive HEAD tonic | tar -x -C /tmp/tonic_v03`. It is put first
on `sys.path`; nothing of it is copied or edited. TRAIN_FLAGS go to Tonic's own
`python -m tonic.train` (run with runpy in this process), e.g.

    python benchmark/peers/tonic_v03.py /tmp/tonic_v03 --root benchmark/data -- \\
        --header "import tonic.torch" --agent "tonic.torch.agents.TRPO()" \\
        --environment "tonic.environments.Gym('InvertedDoublePendulum-v5')" \\
        --trainer "tonic.Trainer(steps=int(3e5))" --seed 0 --name Tonic-TRPO

Tonic writes `<root>/<env>/<name>/<seed>/{config.yaml,log.csv,script.py,checkpoints}`
relative to `--root` (default: the current folder).

Tonic v0.3 needs the old gym API (gym <= 0.21), which is not installed. Before
Tonic is imported, `install()` puts a stand-in `gym` module into `sys.modules`
with exactly the parts Tonic uses:
- `gym.make(name, **kwargs)`: the gymnasium env with no gymnasium TimeLimit
  (`max_episode_steps=-1`, as tonic_trl builds it), behind an old-API adapter
  (`reset() -> obs`, `step() -> (obs, reward, terminated, info)`, `seed(s)` that
  seeds the next reset), wrapped in an old-gym `TimeLimit` carrying
  `_max_episode_steps` from the gymnasium spec. Tonic's builder reads that limit
  and strips the wrapper again (`terminal_timeouts=False`), so the episode length
  is counted by Tonic's own `Sequential`, as it was with old gym.
- `gym.wrappers.TimeLimit`, `gym.core.Env`, `gym.Wrapper`, `gym.ActionWrapper`
  with old-gym semantics, and `gym.spaces` = gymnasium's spaces.
dm_control runs through Tonic's own `ControlSuite` builder (it only needs the
classes above). Two numpy aliases Tonic uses and numpy 2 removed (`np.int`,
`np.bool`) are set to the builtins they aliased, and `termcolor` (used only to
colour terminal text) gets a no-colour stand-in if it is not installed.
Nothing else is changed: Tonic's builders, wrappers, agents, replays, Trainer
and logger run as published.
"""

import argparse
import os
import runpy
import sys
import types

import gymnasium
import numpy as np


class Env:
    """Old-gym `gym.core.Env`: spaces as attributes, `reset() -> obs`, 4-tuple `step`."""

    observation_space = None
    action_space = None
    metadata = {}

    @property
    def unwrapped(self):
        return self

    def seed(self, seed=None):
        return [seed]

    def render(self, *args, **kwargs):
        raise NotImplementedError

    def close(self):
        pass


class Wrapper(Env):
    """Old-gym `gym.Wrapper`: forwards everything to `env`; spaces may be overridden."""

    def __init__(self, env):
        self.env = env
        self._observation_space = self._action_space = None

    @property
    def observation_space(self):
        return self._observation_space if self._observation_space is not None else self.env.observation_space

    @observation_space.setter
    def observation_space(self, space):
        self._observation_space = space

    @property
    def action_space(self):
        return self._action_space if self._action_space is not None else self.env.action_space

    @action_space.setter
    def action_space(self, space):
        self._action_space = space

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def step(self, action):
        return self.env.step(action)

    def reset(self, **kwargs):
        return self.env.reset(**kwargs)

    def seed(self, seed=None):
        return self.env.seed(seed)

    def render(self, *args, **kwargs):
        return self.env.render(*args, **kwargs)

    def close(self):
        return self.env.close()


class ActionWrapper(Wrapper):
    """Old-gym `gym.ActionWrapper`: `step(a)` steps the env with `self.action(a)`."""

    def step(self, action):
        return self.env.step(self.action(action))

    def action(self, action):
        raise NotImplementedError


class TimeLimit(Wrapper):
    """Old-gym `gym.wrappers.TimeLimit` (done at the limit, `_max_episode_steps`).
    Tonic's builder strips it with `terminal_timeouts=False`, its default."""

    def __init__(self, env, max_episode_steps=None):
        super().__init__(env)
        self._max_episode_steps = max_episode_steps
        self._elapsed_steps = None

    def step(self, action):
        observation, reward, done, info = self.env.step(action)
        self._elapsed_steps += 1
        if self._elapsed_steps >= self._max_episode_steps:
            info["TimeLimit.truncated"] = not done
            done = True
        return observation, reward, done, info

    def reset(self, **kwargs):
        self._elapsed_steps = 0
        return self.env.reset(**kwargs)


class GymnasiumEnv(Env):
    """A gymnasium 1.x env behind the old API. `seed(s)` seeds the next reset only,
    as old gym's `env.seed(s)` seeded the env's generator once."""

    def __init__(self, env):
        self.env = env
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.metadata = env.metadata
        self._seed = None

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def seed(self, seed=None):
        self._seed = seed
        return [seed]

    def reset(self):
        observation, _ = self.env.reset(seed=self._seed)
        self._seed = None
        return observation

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        if truncated and not terminated:  # no gymnasium TimeLimit is applied, so this is the env's own
            raise RuntimeError(f"{self.env} truncated an episode by itself; Tonic's old-gym API cannot say so")
        return observation, reward, terminated, info

    def render(self, *args, **kwargs):
        return self.env.render()

    def close(self):
        self.env.close()


def make(name, **kwargs):
    """`gym.make`: the gymnasium env without its TimeLimit, adapted, in an old-gym TimeLimit."""
    limit = gymnasium.spec(name).max_episode_steps
    env = gymnasium.make(name, max_episode_steps=-1, disable_env_checker=True, **kwargs)
    return TimeLimit(GymnasiumEnv(env), limit)


def _module(name, **attributes):
    module = types.ModuleType(name)
    module.__dict__.update(attributes)
    return module


def install():
    """Puts the stand-in `gym` (and, if missing, `termcolor`) into sys.modules; sets np.int/np.bool."""
    wrappers = _module("gym.wrappers", TimeLimit=TimeLimit)
    core = _module("gym.core", Env=Env, Wrapper=Wrapper, ActionWrapper=ActionWrapper)
    gym = _module("gym", make=make, Env=Env, Wrapper=Wrapper, ActionWrapper=ActionWrapper,
                  wrappers=wrappers, core=core, spaces=gymnasium.spaces, __version__="0.21-adapter")
    gym.__path__ = []  # a package, so that `import gym.wrappers` resolves to the module above
    sys.modules.update({"gym": gym, "gym.wrappers": wrappers, "gym.core": core, "gym.spaces": gymnasium.spaces})
    for alias, builtin in (("int", int), ("bool", bool)):
        if alias not in np.__dict__:
            setattr(np, alias, builtin)
    try:
        import termcolor  # noqa: F401
    except ImportError:
        sys.modules["termcolor"] = _module("termcolor", colored=lambda text, *args, **kwargs: text,
                                           cprint=lambda text, *args, **kwargs: print(text))


def load(source):
    """Installs the adapter, puts `source` first on sys.path and imports Tonic from it."""
    tonic_init = os.path.join(source, "tonic", "__init__.py")
    if not os.path.isfile(tonic_init):
        raise SystemExit(f"Error: {source!r} holds no tonic/__init__.py (export Tonic's source there)")
    install()
    sys.path.insert(0, os.path.abspath(source))
    import tonic
    if os.path.dirname(os.path.dirname(os.path.abspath(tonic.__file__))) != os.path.abspath(source):
        raise SystemExit(f"Error: imported tonic from {tonic.__file__}, not from {source}")
    return tonic


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" in argv:
        ours, train_flags = argv[:argv.index("--")], argv[argv.index("--") + 1:]
    else:
        ours, train_flags = argv[:1], argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="folder holding Tonic's tonic/ package")
    parser.add_argument("--root", default=".", help="folder Tonic's runs are written under")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads before training")
    args = parser.parse_args(ours)
    load(args.source)
    if args.threads is not None:
        import torch
        torch.set_num_threads(args.threads)
    os.makedirs(args.root, exist_ok=True)
    os.chdir(args.root)
    sys.argv = ["tonic.train"] + train_flags
    runpy.run_module("tonic.train", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
