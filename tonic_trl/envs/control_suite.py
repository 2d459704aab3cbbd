"""DeepMind Control Suite tasks as gymnasium envs, the shape `Workers` steps.

Observation dicts are flattened in the suite's own key order, or with `observation_keys`
into the chosen keys in that order (`observation_layout` then says which values are
whose, and `TonicEnv` gives them as a dict observation). Only a task
termination is a termination: the suite's time limit is lifted, and the episode
length is counted by `Workers`, so reaching it is a truncation. A physics error
(MuJoCo instability) ends the episode as a termination and is written to
`crashes.txt` in the run folder (`$TONIC_TRL_RUN_PATH`), or warned about.
`PixelControlSuiteEnv` is a task seen from its camera (its observation a uint8 frame), with
DrQ-v2's settings (Yarats et al. 2021, https://arxiv.org/abs/2107.09645).
With `visualize_reward` (the suite's option: the colours show the reward), the colours are
set when a frame is rendered, from the reward of the state shown, not after every step:
the suite's after-step colouring computes the task's reward a second time per step (what
that costs: benchmark/results/speed_walker.md).
"""

import os
import warnings

import gymnasium
import numpy as np

from tonic_trl.envs.observations import layout
from tonic_trl.seeding import plain

RUN_PATH_VARIABLE = "TONIC_TRL_RUN_PATH"


def _import_suite():
    # Without a display, dm_control's default GLFW backend prints errors on import.
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        from dm_control import suite
    except ModuleNotFoundError as error:
        if error.name and error.name.split(".")[0] == "dm_control":
            raise ImportError("ControlSuite needs dm_control: pip install dm-control") from None
        raise
    except ImportError as error:  # installed but broken, e.g. a MUJOCO_GL renderer that does not load
        raise ImportError(f"dm_control failed to import ({error}); if MUJOCO_GL is set, check that its "
                          "renderer is installed (MUJOCO_GL=egl needs libegl1)") from None
    return suite


def split_name(name):
    """'domain-task' -> (domain, task), with a clear error for anything else."""
    if not isinstance(name, str) or name.count("-") != 1 or name.startswith("-") or name.endswith("-"):
        raise ValueError(f"a ControlSuite name is 'domain-task', e.g. 'walker-walk' or "
                         f"'finger-turn_hard'; got {name!r}")
    return tuple(name.split("-"))


def check_task(domain, task):
    import difflib
    suite = _import_suite()
    if (domain, task) not in suite.ALL_TASKS:
        names = [f"{d}-{t}" for d, t in suite.ALL_TASKS]
        close = difflib.get_close_matches(f"{domain}-{task}", names, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown ControlSuite task '{domain}-{task}'{hint}")


class ControlSuiteEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, domain, task, task_kwargs=None, environment_kwargs=None,
                 visualize_reward=True, render_size=(480, 640), camera_id=0, observation_keys=None):
        suite = _import_suite()
        check_task(domain, task)
        self.name = f"{domain}-{task}"
        self.environment = suite.load(domain, task, task_kwargs=task_kwargs,
                                      environment_kwargs=environment_kwargs, visualize_reward=False)
        self.visualize_reward = bool(visualize_reward)  # applied in render()
        self.step_limit = int(self.environment._step_limit)
        self.environment._step_limit = float("inf")  # our own counter ends episodes
        sizes = {key: int(np.prod(spec.shape)) for key, spec in self.environment.observation_spec().items()}
        self.observation_layout = None if observation_keys is None else layout(sizes, observation_keys, self.name)
        if self.observation_layout is not None:
            sizes = self.observation_layout
        sizes = list(sizes.values())
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (sum(sizes),), np.float32)
        action = self.environment.action_spec()
        self.action_space = gymnasium.spaces.Box(action.minimum.astype(np.float32),
                                                 action.maximum.astype(np.float32), dtype=np.float32)
        self.render_mode = "rgb_array"
        self.render_size, self.camera_id = render_size, camera_id
        self.last_observation = np.zeros(self.observation_space.shape, np.float32)

    def _flatten(self, observation):
        if self.observation_layout is not None:
            observation = {key: observation[key] for key in self.observation_layout}
        return np.concatenate([np.ravel(value) for value in observation.values()]).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.environment.task._random = np.random.RandomState(seed)
        time_step = self.environment.reset()
        self.last_observation = self._flatten(time_step.observation)
        return self.last_observation, {}

    def step(self, action):
        try:
            time_step = self.environment.step(action)
        except Exception as error:  # dm_control raises PhysicsError, MuJoCo its own errors
            self._record_crash(error)
            return np.zeros_like(self.last_observation), 0.0, True, False, {"crash": str(error)}
        self.last_observation = self._flatten(time_step.observation)
        task = self.environment.task
        terminated = time_step.last() and task.get_termination(self.environment.physics) is not None
        return self.last_observation, float(time_step.reward or 0.0), bool(terminated), False, {}

    def _record_crash(self, error):
        message = f"{self.name}: {type(error).__name__}: {error}"
        folder = os.environ.get(RUN_PATH_VARIABLE)
        if folder:
            os.makedirs(folder, exist_ok=True)
            with open(os.path.join(folder, "crashes.txt"), "a") as file:
                file.write(message + "\n")
        warnings.warn(f"physics crash, episode ended as a termination: {message}")

    def render(self):
        height, width = self.render_size
        self.show_reward()
        return self.environment.physics.render(height=height, width=width, camera_id=self.camera_id)

    def show_reward(self):
        """With `visualize_reward`, colours the model by the current state's reward. It runs
        the suite's base `Task.after_step` (the colouring and nothing else), not the task's own
        `after_step`, whose other bookkeeping, if a task adds some, must not run per frame."""
        if self.visualize_reward:
            task = self.environment.task
            task.visualize_reward = True
            try:
                _import_suite().base.Task.after_step(task, self.environment.physics)
            finally:
                task.visualize_reward = False

    def tonic_get_state(self):
        return control_state(self.environment)

    def tonic_set_state(self, state):
        set_control_state(self.environment, state)


class PixelControlSuiteEnv(ControlSuiteEnv):
    """A task from pixels: the observation is the frame of camera `camera_id` rendered at
    `size` x `size` (uint8 [size, size, 3]), and each action is repeated `action_repeat` times,
    the rewards summed (the episode limit counts agent steps: the suite's over `action_repeat`).
    Defaults are DrQ-v2's (Yarats et al. 2021, their `dmc.py`): 84 x 84 frames, action repeat 2,
    camera 2 for quadruped and 0 otherwise, and no reward colouring (it would show the reward
    in the observation)."""

    def __init__(self, domain, task, size=84, action_repeat=2, camera_id=None, visualize_reward=False, **kwargs):
        camera_id = (2 if domain == "quadruped" else 0) if camera_id is None else camera_id
        super().__init__(domain, task, visualize_reward=visualize_reward, camera_id=camera_id, **kwargs)
        self.size, self.action_repeat = int(size), int(action_repeat)
        if self.action_repeat < 1 or self.size < 1:
            raise ValueError(f"a pixel task needs size >= 1 and action_repeat >= 1, not {size} and {action_repeat}")
        self.step_limit = -(-self.step_limit // self.action_repeat)
        self.observation_space = gymnasium.spaces.Box(0, 255, (self.size, self.size, 3), np.uint8)

    def _pixels(self):
        return self.environment.physics.render(height=self.size, width=self.size, camera_id=self.camera_id)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed, options=options)
        return self._pixels(), {}

    def step(self, action):
        reward = 0.0
        for _ in range(self.action_repeat):
            _, step_reward, terminated, truncated, info = super().step(action)
            reward += step_reward
            if "crash" in info:
                return np.zeros(self.observation_space.shape, np.uint8), reward, True, False, info
            if terminated:
                break
        return self._pixels(), reward, terminated, truncated, info


def control_state(environment):
    """A dm_control `control.Environment`'s state, as plain lists: the task's generator, the
    physics state and time, and the step count."""
    physics = environment.physics
    return {"rng": plain(environment.task.random.get_state()),
            "physics": {"state": physics.get_state().tolist(), "time": float(physics.data.time),
                        "step_count": int(environment._step_count)}}


def set_control_state(environment, state):
    if not hasattr(environment, "_reset_next_step") or environment._reset_next_step:
        environment.reset()  # dm_control refuses to step before a first reset (the generator is set after it)
    version, key, position, has_gauss, gauss = state["rng"]
    environment.task.random.set_state((version, np.asarray(key, np.uint32), position, has_gauss, gauss))
    physics = environment.physics
    with physics.reset_context():
        physics.set_state(np.asarray(state["physics"]["state"]))
    physics.data.time = state["physics"]["time"]
    environment._step_count = state["physics"]["step_count"]
