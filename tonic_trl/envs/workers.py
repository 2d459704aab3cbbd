"""The numpy core under every tonic_trl env: a group of gymnasium envs stepped together.

`Workers` steps its envs in this process, `ParallelWorkers` spreads groups of
them over processes. Both speak numpy arrays of shape [W, ...], so that the
TorchRL layer above builds one TensorDict per step for all workers, whatever
their number. Tonic's shared tricks happen here, once:
- actions are clipped to [-1, 1], then mapped onto the true bounds;
- episode lengths are counted here, and reaching `max_episode_steps` is a
  truncation (or a termination with `terminal_timeouts=True`);
- a finished worker is reset at once, after its final observation is returned.
"""

import multiprocessing

import cloudpickle
import numpy as np

from tonic_trl.seeding import plain


class Workers:
    """Envs stepped one after the other in this process."""

    def __init__(self, envs, max_episode_steps, terminal_timeouts=False, scaled_actions=True):
        self.envs = list(envs)
        self.max_episode_steps = int(max_episode_steps)
        self.terminal_timeouts = terminal_timeouts
        self.scaled_actions = scaled_actions
        space = self.envs[0].action_space
        self.action_low = space.low.astype(np.float32)
        self.action_high = space.high.astype(np.float32)
        self._action_scale = (self.action_high - self.action_low) / 2
        self._action_bias = (self.action_high + self.action_low) / 2
        self._unit_bounds = bool((self.action_low == -1).all() and (self.action_high == 1).all())
        self.observation_size = int(np.prod(self.envs[0].observation_space.shape))
        self.action_size = int(np.prod(space.shape))
        count = len(self.envs)
        self.lengths = np.zeros((count, 1), np.int64)
        self.observations = np.zeros((count, self.observation_size), np.float32)
        self.seeds = [None] * count

    def __len__(self):
        return len(self.envs)

    def seed(self, seeds):
        """Seeds take effect at each env's next reset, as in gymnasium."""
        self.seeds = list(seeds)
        for env, seed in zip(self.envs, seeds):
            env.action_space.seed(seed)

    # Arrays handed out are never written to afterwards (reset and step make new ones),
    # so tensors built on them without a copy stay valid.
    def current(self):
        """The observations to act on next, and the episode lengths so far."""
        return self.observations, self.lengths

    def reset(self, mask=None):
        """Resets the envs where `mask` is set (all if None); returns all current observations."""
        self.observations, self.lengths = self.observations.copy(), self.lengths.copy()
        for index, env in enumerate(self.envs):
            if mask is None or mask[index]:
                observation, _ = env.reset(seed=self.seeds[index])
                self.seeds[index] = None
                self.observations[index] = np.ravel(observation)
                self.lengths[index] = 0
        return self.current()

    def env_actions(self, actions):
        if not self.scaled_actions:
            return actions
        if self._unit_bounds:  # already [-1, 1]: only the clip is left to do
            return actions.clip(-1.0, 1.0)
        return self._action_bias + self._action_scale * actions.clip(-1.0, 1.0)

    def step(self, actions, auto_reset=False):
        """Steps every env. Returns next observations [W, O], then rewards, terminations,
        truncations, dones and episode lengths, each [W, 1]; with `auto_reset`, also the
        observations to act on next (resets applied) and their lengths."""
        actions = self.env_actions(np.asarray(actions, np.float32).reshape(len(self.envs), -1))
        result = self._step_one(actions[0]) if len(self.envs) == 1 else self._step_all(actions)
        self.observations, self.lengths = result[0], result[5]
        if auto_reset:
            done = result[4]
            if done.any():
                self.reset(done[:, 0])
            result += self.current()
        return result

    def _step_all(self, actions):
        outputs = [env.step(action) for env, action in zip(self.envs, actions)]
        observations = np.array([np.ravel(output[0]) for output in outputs], np.float32)
        rewards = np.array([[output[1]] for output in outputs], np.float32)
        terminated = np.array([[output[2]] for output in outputs], bool)
        truncated = np.array([[output[3]] for output in outputs], bool)
        lengths = self.lengths + 1
        timeouts = lengths >= self.max_episode_steps
        if self.terminal_timeouts:
            terminated |= timeouts
        truncated = (truncated | timeouts) & ~terminated
        return observations, rewards, terminated, truncated, terminated | truncated, lengths

    def _step_one(self, action):
        """`_step_all` for one env, with the flags in Python (a few us less per step)."""
        observation, reward, terminated, truncated, _ = self.envs[0].step(action)
        length = int(self.lengths[0, 0]) + 1
        timeout = length >= self.max_episode_steps
        terminated = bool(terminated) or (self.terminal_timeouts and timeout)
        truncated = (bool(truncated) or timeout) and not terminated
        flags = np.array([[[terminated]], [[truncated]], [[terminated or truncated]]])
        observations = np.array(observation, np.float32).reshape(1, -1)  # a copy: envs may reuse theirs
        return (observations, np.array([[reward]], np.float32), flags[0], flags[1], flags[2],
                np.array([[length]], np.int64))

    def close(self):
        for env in self.envs:
            env.close()

    def get_state(self):
        """What it takes to continue exactly: counters, observations, and each env's
        physics and generator, where the env exposes them (see `env_state`)."""
        return {
            "lengths": self.lengths.tolist(),
            "observations": self.observations.tolist(),
            "envs": [env_state(env) for env in self.envs],
        }

    def set_state(self, state):
        self.lengths = np.asarray(state["lengths"], np.int64).reshape(-1, 1)
        self.observations = np.asarray(state["observations"], np.float32)
        self.seeds = [None] * len(self.envs)
        for env, env_saved in zip(self.envs, state["envs"]):
            env.reset()  # gymnasium refuses to step an env never reset; the state then overrides it
            set_env_state(env, env_saved)


def env_state(env):
    """The generator and physics state of a gymnasium env, as plain lists; None parts are
    not restorable (then a resumed run restarts those episodes)."""
    base = env.unwrapped
    saver = getattr(base, "tonic_get_state", None)
    if saver is not None:
        return saver()
    state = {"rng": None, "physics": None}
    if getattr(base, "_np_random", None) is not None:
        state["rng"] = plain(base.np_random.bit_generator.state)
    if hasattr(base, "data") and hasattr(base, "set_state"):  # gymnasium MuJoCo
        state["physics"] = {"qpos": base.data.qpos.tolist(), "qvel": base.data.qvel.tolist(),
                            "time": float(base.data.time)}
    elif isinstance(getattr(base, "state", None), (np.ndarray, list, tuple)):  # classic control
        state["physics"] = {"state": plain(base.state)}
    return state


def set_env_state(env, state):
    base = env.unwrapped
    loader = getattr(base, "tonic_set_state", None)
    if loader is not None:
        return loader(state)
    if state["rng"] is not None:
        rng = np.random.Generator(getattr(np.random, state["rng"]["bit_generator"])())
        rng.bit_generator.state = state["rng"]
        base.np_random = rng
    physics = state["physics"]
    if physics is None:
        return
    if "qpos" in physics:
        base.set_state(np.asarray(physics["qpos"]), np.asarray(physics["qvel"]))
        base.data.time = physics["time"]
    else:
        base.state = np.asarray(physics["state"])


def _serve(connection, payload):
    """A worker process: builds its envs, then answers (method, args) messages."""
    make_env, count, options = cloudpickle.loads(payload)
    workers = Workers([make_env() for _ in range(count)], **options)
    while True:
        try:
            method, args = connection.recv()
        except (EOFError, KeyboardInterrupt):  # the main process is gone or interrupted
            workers.close()
            return
        if method == "close":
            workers.close()
            connection.close()
            return
        try:
            connection.send((True, getattr(workers, method)(*args)))
        except Exception as error:  # report it to the main process rather than hang
            connection.send((False, f"{type(error).__name__}: {error}"))


class ParallelWorkers:
    """`groups` processes, each stepping `per_group` envs in turn; synchronous, like Tonic.

    The env factory travels with cloudpickle, so lambdas work under the spawn start
    method that torchrl sets."""

    def __init__(self, make_env, groups, per_group, max_episode_steps, terminal_timeouts=False,
                 scaled_actions=True):
        options = dict(max_episode_steps=max_episode_steps, terminal_timeouts=terminal_timeouts,
                       scaled_actions=scaled_actions)
        template = make_env()
        local = Workers([template], **options)  # reads the spaces in this process
        self.observation_size, self.action_size = local.observation_size, local.action_size
        self.action_low, self.action_high = local.action_low, local.action_high
        self.max_episode_steps, self.scaled_actions = local.max_episode_steps, scaled_actions
        template.close()
        self.groups, self.per_group = groups, per_group
        context = multiprocessing.get_context("spawn")
        payload = cloudpickle.dumps((make_env, per_group, options))
        self.connections, self.processes = [], []
        for _ in range(groups):
            parent, child = context.Pipe()
            process = context.Process(target=_serve, args=(child, payload), daemon=True)
            process.start()
            child.close()
            self.connections.append(parent)
            self.processes.append(process)

    def __len__(self):
        return self.groups * self.per_group

    def _call(self, method, per_group_args):
        for connection, args in zip(self.connections, per_group_args):
            connection.send((method, args))
        results = []
        for connection, process in zip(self.connections, self.processes):
            try:
                ok, value = connection.recv()
            except EOFError:
                raise RuntimeError(f"env worker process {process.pid} died "
                                   f"(exit code {process.exitcode})") from None
            if not ok:
                raise RuntimeError(f"env worker process {process.pid} failed: {value}")
            results.append(value)
        return results

    def _split(self, array):
        return np.split(np.asarray(array), self.groups)

    def seed(self, seeds):
        self._call("seed", [(chunk.tolist(),) for chunk in self._split(seeds)])  # python ints

    def reset(self, mask=None):
        masks = [None] * self.groups if mask is None else self._split(mask)
        results = self._call("reset", [(m,) for m in masks])
        return tuple(np.concatenate(parts) for parts in zip(*results))

    def current(self):
        results = self._call("current", [()] * self.groups)
        return tuple(np.concatenate(parts) for parts in zip(*results))

    def step(self, actions, auto_reset=False):
        chunks = self._split(np.asarray(actions, np.float32).reshape(len(self), -1))
        results = self._call("step", [(chunk, auto_reset) for chunk in chunks])
        return tuple(np.concatenate(parts) for parts in zip(*results))

    def get_state(self):
        states = self._call("get_state", [()] * self.groups)
        return {"groups": states}

    def set_state(self, state):
        self._call("set_state", [(group,) for group in state["groups"]])

    def close(self):
        for connection in self.connections:
            try:
                connection.send(("close", ()))
            except (BrokenPipeError, OSError):
                pass
        for process in self.processes:
            process.join(timeout=5)
            if process.is_alive():  # stuck in an env call: stop it
                process.terminate()
                process.join(timeout=5)
        self.connections, self.processes = [], []
