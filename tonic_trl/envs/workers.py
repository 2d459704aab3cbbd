"""The numpy core under every tonic_trl env: a group of gymnasium envs stepped together.

`Workers` steps its envs in this process, `ParallelWorkers` spreads groups of
them over processes. Both speak numpy arrays of shape [W, ...], so that the
TorchRL layer above builds one TensorDict per step for all workers, whatever
their number. The core owns no rule: actions arrive in the env's units (see
`transforms.ActionRescale`), and episode lengths and time limits are the
`transforms.Timeouts` transform's. It only steps, resets and reports the
suite's own flags.
"""

import multiprocessing
import signal

import cloudpickle
import numpy as np

from tonic_trl.seeding import plain


# The flags [terminated, truncated, done] of one env, each [1, 1], for each (terminated, truncated).
_FLAGS = np.array([[[[[t]], [[u]], [[t or u]]] for u in (False, True)] for t in (False, True)], bool)


class Workers:
    """Envs stepped one after the other in this process."""

    def __init__(self, envs):
        self.envs = list(envs)
        space = self.envs[0].action_space
        self.observation_size = int(np.prod(self.envs[0].observation_space.shape))
        self.observation_shape, self.observation_dtype = observation_form(self.envs[0].observation_space)
        # A Discrete space: one index per env in [0, n), shifted by the space's start when stepping.
        self.action_count, self.action_start = discrete(space)
        if self.action_count is None:
            self.action_low = space.low.astype(np.float32)
            self.action_high = space.high.astype(np.float32)
            self.action_size = int(np.prod(space.shape))
        else:
            self.action_low = self.action_high = None
            self.action_size = 1
        self.observations = np.zeros((len(self.envs), *self.observation_shape), self.observation_dtype)
        self._observation_shape = (len(self.envs), *self.envs[0].observation_space.shape)
        self.seeds = [None] * len(self.envs)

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
        """The observations to act on next."""
        return self.observations

    def reset(self, mask=None):
        """Resets the envs where `mask` is set (all if None); returns all current observations."""
        self.observations = self.observations.copy()
        for index, env in enumerate(self.envs):
            if mask is None or mask[index]:
                observation, _ = env.reset(seed=self.seeds[index])
                self.seeds[index] = None
                self.observations[index] = np.reshape(observation, self.observation_shape)
        return self.observations

    def step(self, actions):
        """Steps every env with `actions` [W, A] in env units (Discrete: [W] indices). Returns
        next observations [W, O], then rewards, terminations, truncations and dones, each [W, 1]."""
        if self.action_count is None:
            actions = np.asarray(actions, np.float32).reshape(len(self.envs), -1)
        else:
            actions = np.asarray(actions, np.int64).reshape(len(self.envs)) + self.action_start
        result = self._step_one(actions[0]) if len(self.envs) == 1 else self._step_all(actions)
        self.observations = result[0]
        return result

    def _step_all(self, actions):
        # Filled in place, entry by entry, rather than built from lists (benchmark/results/env_speed.md).
        observations = np.empty(self._observation_shape, self.observation_dtype)
        rewards = np.empty((len(self.envs), 1), np.float32)
        flags = np.zeros((3, len(self.envs), 1), bool)
        for index, (env, action) in enumerate(zip(self.envs, actions)):
            observation, reward, terminated, truncated, _ = env.step(action)
            observations[index] = observation
            rewards[index] = reward
            if terminated or truncated:
                flags[:, index] = ((terminated,), (truncated,), (True,))
        return observations.reshape(len(self.envs), *self.observation_shape), rewards, flags[0], flags[1], flags[2]

    def _step_one(self, action):
        """`_step_all` for one env, without the per-worker loop and arrays."""
        observation, reward, terminated, truncated, _ = self.envs[0].step(action)
        flags = _FLAGS[int(bool(terminated)), int(bool(truncated))].copy()  # a copy: arrays handed out stay unwritten
        observations = np.array(observation, self.observation_dtype).reshape(1, *self.observation_shape)  # a copy: envs may reuse theirs
        return observations, np.array([[reward]], np.float32), flags[0], flags[1], flags[2]

    def close(self):
        for env in self.envs:
            env.close()

    def get_state(self):
        """What it takes to continue exactly: the observations, each env's physics and
        generator, where the env exposes them (see `env_state`), and the seeds of its next
        reset (a test env saved before its first test has not used them yet)."""
        return {
            "observations": self.observations.tolist(),
            "envs": [env_state(env) for env in self.envs],
            "seeds": list(self.seeds),
        }

    def set_state(self, state):
        self.observations = np.asarray(state["observations"], self.observation_dtype)
        for env, env_saved in zip(self.envs, state["envs"]):
            env.reset()  # gymnasium refuses to step an env never reset; the state then overrides it
            set_env_state(env, env_saved)
        self.seeds = list(state.get("seeds") or [None] * len(self.envs))


def observation_form(space):
    """(shape, dtype) of the observations the core hands out: an image (a uint8 Box of rank 3,
    H x W x C) as it is, so that pixels stay uint8 until the model; anything else as one float32
    vector."""
    if getattr(space, "dtype", None) == np.uint8 and len(space.shape) == 3:
        return tuple(space.shape), np.uint8
    return (int(np.prod(space.shape)),), np.float32


def discrete(space):
    """(n, start) of a gymnasium Discrete space, else (None, 0)."""
    if hasattr(space, "n") and not hasattr(space, "low") and not np.shape(space.n):
        return int(space.n), int(getattr(space, "start", 0))
    return None, 0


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
    elif hasattr(base, "point_env") and hasattr(base, "goal"):  # gymnasium-robotics' PointMaze
        state["physics"] = {"point": env_state(base.point_env), "goal": base.goal.tolist()}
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
    elif "point" in physics:  # the MuJoCo point, then the goal it is rewarded for reaching
        set_env_state(base.point_env, physics["point"])
        base.goal = np.asarray(physics["goal"])
        base.update_target_site_pos()
    else:
        base.state = np.asarray(physics["state"])


def _serve(connection, payload):
    """A worker process: builds its envs, then answers (method, args) messages."""
    # Ctrl+C on a terminal reaches every process of the group: the main process decides (the
    # trainer saves a checkpoint, which reads the envs' states from here, then closes them).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from tonic_trl.threads import for_worker
    for_worker()
    make_env, count = cloudpickle.loads(payload)
    workers = Workers([make_env() for _ in range(count)])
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

    def __init__(self, make_env, groups, per_group):
        template = make_env()
        local = Workers([template])  # reads the spaces in this process
        self.observation_size, self.action_size = local.observation_size, local.action_size
        self.observation_shape, self.observation_dtype = local.observation_shape, local.observation_dtype
        self.action_low, self.action_high = local.action_low, local.action_high
        self.action_count, self.action_start = local.action_count, local.action_start
        template.close()
        self.groups, self.per_group = groups, per_group
        context = multiprocessing.get_context("spawn")
        payload = cloudpickle.dumps((make_env, per_group))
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
        return np.concatenate(self._call("reset", [(m,) for m in masks]))

    def current(self):
        return np.concatenate(self._call("current", [()] * self.groups))

    def step(self, actions):
        dtype = np.float32 if self.action_count is None else np.int64
        chunks = self._split(np.asarray(actions, dtype).reshape(len(self), -1))
        results = self._call("step", [(chunk,) for chunk in chunks])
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
