"""The state of a TorchRL env, for exact resumes.

`get_state(env)` / `set_state(env, state, continue_episodes)` are what the trainer saves
and restores: the state of an env that also restores the observations it acts on next,
i.e. a tonic_trl env (`TonicTransformedEnv` records them, see `wrap`), an env with
`get_state()`/`set_state()` of its own, or a `SerialEnv` of those.

`simulator_state(env)` / `set_simulator_state(env, state)` are the state under such an env,
what tonic_trl's own base env saves (`workers.env_state`), read from wherever the env keeps
its simulator:
- a `GymEnv`/`GymWrapper`: its gymnasium env's `workers.env_state` (MuJoCo's qpos, qvel,
  time and generator; classic control's state array; ...) and its `TimeLimit` step counts;
- a `DMControlEnv`/`DMControlWrapper`: `control_suite.control_state` (physics, task
  generator, step count), the state tonic_trl's `ControlSuite` saves;
- a `SerialEnv`: each worker's; a `TransformedEnv`: its base env's and its transforms' state_dict;
- an env with `get_state()`/`set_state()` of its own: those.
An env with no readable state raises `StateError`, one line naming the env class and
what it lacks.
"""

from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv

from tonic_trl import fast
from tonic_trl.envs.control_suite import control_state, set_control_state
from tonic_trl.envs.workers import env_state, set_env_state


class StateError(NotImplementedError):
    """An env whose state can't be saved or restored; the message says which and why."""


def own_state(env):
    """Whether `env`'s class has get_state()/set_state() (read on the class: a SerialEnv's
    attribute lookup forwards to its workers)."""
    return callable(getattr(type(env), "get_state", None)) and callable(getattr(type(env), "set_state", None))


def gym_env(env):
    """The gymnasium env of a GymWrapper (GymEnv), else None (TorchRL's wrappers keep the env
    they wrap as `_env`, the attribute their `_build_env` sets)."""
    from torchrl.envs.libs.gym import GymWrapper
    return env._env if isinstance(env, GymWrapper) else None


def dm_control_env(env):
    """The dm_control `control.Environment` of a DMControlWrapper (DMControlEnv), else None."""
    from torchrl.envs.libs.dm_control import DMControlWrapper
    if not isinstance(env, DMControlWrapper):
        return None
    environment = env._env
    while not hasattr(environment, "_step_limit") and hasattr(environment, "_env"):  # pixels.Wrapper
        environment = environment._env
    return environment


def time_limits(raw):
    """The gymnasium `TimeLimit` wrappers around `raw`, outermost first."""
    import gymnasium
    found = []
    while isinstance(raw, gymnasium.Wrapper):
        if isinstance(raw, gymnasium.wrappers.TimeLimit):
            found.append(raw)
        raw = raw.env
    return found


def workers_of(env):
    """A SerialEnv's worker envs (started: they exist after its first reset)."""
    envs = vars(env).get("_envs")  # (SerialEnv's __getattr__ forwards to its workers: read the dict)
    if not envs:
        raise StateError(f"a {type(env).__name__} has no workers before its first reset: reset it first")
    return envs


def kind(env):
    """What state `simulator_state(env)` gives, as a name (e.g. "GymEnv", "SerialEnv[GymEnv, GymEnv]"):
    a state restores only onto an env of the same kind."""
    if own_state(env):
        return fast.readable(type(env)).__name__
    if gym_env(env) is not None:
        return "GymEnv"
    if dm_control_env(env) is not None:
        return "DMControlEnv"
    if isinstance(env, SerialEnv):
        return f"SerialEnv[{', '.join(kind(worker) for worker in workers_of(env))}]"
    if isinstance(env, TransformedEnv):
        return f"TransformedEnv({kind(env.base_env)})"
    return type(env).__name__


def get_state(env):
    """The state of an env the trainer runs, its next observations included; raises StateError
    where it has none."""
    if own_state(env):
        return env.get_state()
    if isinstance(env, SerialEnv):
        return [get_state(worker) for worker in workers_of(env)]
    simulator_state(env)  # raises if even that is missing
    raise StateError(f"the {type(env).__name__} does not record the observations it acts on next: "
                     "wrap it with tonic_trl.envs.wrap")


def set_state(env, state, continue_episodes=True):
    """Restores `get_state(env)`; with `continue_episodes`, the next reset continues the saved
    episodes instead of starting new ones."""
    if isinstance(env, SerialEnv) and not own_state(env):
        for worker, saved in zip(workers_of(env), state):
            set_state(worker, saved, continue_episodes)
        return None
    return env.set_state(state, continue_episodes=continue_episodes)


def problem(env, state):
    """Why `state` (a `get_state()`) can't be restored onto `env` (one line), or None."""
    if isinstance(env, SerialEnv) and not own_state(env):
        workers = workers_of(env)
        if not isinstance(state, list) or len(state) != len(workers):
            return f"the checkpoint's env state is not that of a SerialEnv of {len(workers)} workers"
        return next(filter(None, map(problem, workers, state)), None)
    check = getattr(type(env), "state_problem", None)
    return None if check is None else check(env, state)


def simulator_state(env):
    """`env`'s simulator state (plain lists, dicts and tensors); raises StateError where it has none."""
    if own_state(env):
        return env.get_state()
    raw = gym_env(env)
    if raw is not None:
        state = env_state(raw)
        if state["physics"] is None:
            raise StateError(f"the {type(env).__name__}'s {type(raw.unwrapped).__name__} has no state to save "
                             "(no MuJoCo data, state array or tonic_get_state())")
        return {"env": state, "time_limits": [wrapper._elapsed_steps for wrapper in time_limits(raw)]}
    environment = dm_control_env(env)
    if environment is not None:
        return control_state(environment)
    if isinstance(env, ParallelEnv):
        raise StateError("a ParallelEnv's workers run in other processes, where their state can't be read "
                         "(a SerialEnv's can)")
    if isinstance(env, SerialEnv):
        return [simulator_state(worker) for worker in workers_of(env)]
    if isinstance(env, TransformedEnv):
        return {"base": simulator_state(env.base_env), "transforms": dict(env.transform.state_dict())}
    raise StateError(f"{type(env).__name__} has no get_state()/set_state() and is neither a GymEnv, a "
                     "DMControlEnv nor a SerialEnv of them")


def set_simulator_state(env, state, continue_episodes=True):
    """Restores `simulator_state(env)` onto an env of the same `kind`."""
    if own_state(env):
        return env.set_state(state, continue_episodes=continue_episodes)
    raw = gym_env(env)
    if raw is not None:
        raw.reset()  # gymnasium refuses to step an env never reset; the state then overrides it
        set_env_state(raw, state["env"])
        for wrapper, steps in zip(time_limits(raw), state["time_limits"]):
            wrapper._elapsed_steps = steps
        return None
    environment = dm_control_env(env)
    if environment is not None:
        return set_control_state(environment, state)
    if isinstance(env, SerialEnv):
        for worker, saved in zip(workers_of(env), state):
            set_simulator_state(worker, saved, continue_episodes)
        return None
    if isinstance(env, TransformedEnv):
        set_simulator_state(env.base_env, state["base"], continue_episodes)
        env.transform.load_state_dict(state["transforms"])
        return None
    raise StateError(f"{type(env).__name__} has no set_state()")
