"""Trajectories of the default env builders, and the same trajectories by hand, for
tests/test_env_identity.py.

`trajectory` steps a builder's env (the numpy core under Tonic's transform stack) with
`step_and_maybe_reset`, the loop a collector runs, on fixed actions uniform in
[-1.5, 1.5] (so a third of them are out of bounds). `by_hand` steps raw suite envs from
the same factory with the same seeds and actions, and applies Tonic's rules itself:
clip to [-1, 1] and map onto the bounds, count the steps, flag the limit as a truncation
(or a termination with `terminal_timeouts`), append the time feature, reset what is done.
"""

import numpy as np
import torch

from tonic_trl import seeding
from tonic_trl.envs import TimeFeature

STEPS = 2000
CASES = {
    "Pendulum-v1": "Gym('Pendulum-v1')",
    "HalfCheetah-v5": "Gym('HalfCheetah-v5')",
    "cartpole-swingup": "ControlSuite('cartpole-swingup')",
    "Pendulum-v1 sequential=3 time_feature terminal": (
        "distribute(lambda: Gym('Pendulum-v1', time_feature=True, terminal_timeouts=True, "
        "max_episode_steps=150), sequential=3)"),
}
ENTRIES = {
    "observation": lambda stepped: stepped["observation"],
    "next_observation": lambda stepped: stepped["next", "observation"],
    "reward": lambda stepped: stepped["next", "reward"],
    "terminated": lambda stepped: stepped["next", "terminated"],
    "truncated": lambda stepped: stepped["next", "truncated"],
    "done": lambda stepped: stepped["next", "done"],
    "step_count": lambda stepped: stepped["next", "step_count"],
}


def build(expression):
    import tonic_trl.envs
    return eval(expression, vars(tonic_trl.envs))


def actions(seed, shape, steps=STEPS):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.5, 1.5, shape).astype(np.float32) for _ in range(steps)]


def trajectory(expression, steps=STEPS, seed=3):
    env = build(expression)
    try:
        env.set_seed(seed)
        tensordict = env.reset()
        rows = {name: [] for name in ENTRIES}
        for action in actions(seed, tuple(env.action_spec.shape), steps):
            tensordict.set("action", torch.from_numpy(action))
            stepped, tensordict = env.step_and_maybe_reset(tensordict)
            for name, read in ENTRIES.items():
                rows[name].append(read(stepped).clone())
    finally:
        env.close()
    return {name: torch.stack(values).numpy() for name, values in rows.items()}


def by_hand(expression, steps=STEPS, seed=3):
    """`trajectory`'s arrays, from raw envs and Tonic's rules written out here."""
    env = build(expression)
    base, limit, terminal = env.base_env, env.max_episode_steps, env.timeouts.terminal
    time_feature = any(isinstance(transform, TimeFeature) for transform in env.transform)
    batched, count = bool(env.batch_size), max(env.batch_size.numel(), 1)
    shape = tuple(env.action_spec.shape)
    env.close()
    raws = [base.factory() for _ in range(count)]
    low, high = raws[0].action_space.low.astype(np.float32), raws[0].action_space.high.astype(np.float32)
    scale, offset = (high - low) / np.float32(2), (high + low) / np.float32(2)
    unit = bool((low == -1).all() and (high == 1).all())  # then the clipped action as it is

    def observe(observation, steps_done):
        observation = np.asarray(observation, np.float32).ravel()
        if time_feature:
            # -1 + 2 t / T, each operation in float32 as the transform computes it
            feature = np.float32(-1) + np.float32(2) * np.float32(steps_done) / np.float32(limit)
            observation = np.append(observation, feature).astype(np.float32)
        return observation

    seeds = seeding.worker_seeds(seed, count)
    counts = [0] * count
    current = [observe(raw.reset(seed=s)[0], 0) for raw, s in zip(raws, seeds)]
    rows = {name: [] for name in ENTRIES}
    for action in actions(seed, shape, steps):
        action = action.reshape(count, -1)
        step = {name: [] for name in ENTRIES}
        for index, raw in enumerate(raws):
            clipped = np.minimum(np.maximum(action[index], np.float32(-1)), np.float32(1))
            observation, reward, terminated, truncated, _ = raw.step(clipped if unit else clipped * scale + offset)
            counts[index] += 1
            timeout = counts[index] >= limit
            terminated = bool(terminated) or (terminal and timeout)
            truncated = (bool(truncated) or timeout) and not terminated
            following = observe(observation, counts[index])
            for name, value in (("observation", current[index]), ("next_observation", following),
                                ("reward", np.float32([reward])), ("terminated", [terminated]),
                                ("truncated", [truncated]), ("done", [terminated or truncated]),
                                ("step_count", [counts[index]])):
                step[name].append(value)
            if terminated or truncated:
                counts[index] = 0
                following = observe(raw.reset()[0], 0)
            current[index] = following
        for name, values in step.items():
            rows[name].append(np.array(values) if batched else np.array(values[0]))
    for raw in raws:
        raw.close()
    dtypes = {"terminated": bool, "truncated": bool, "done": bool, "step_count": np.int64}
    return {name: np.stack(values).astype(dtypes.get(name, np.float32)) for name, values in rows.items()}
