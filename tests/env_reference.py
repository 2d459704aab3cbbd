"""Trajectories of the default env builders, as digests, for tests/test_env_identity.py.

    PYTHONPATH=<a tonic_trl checkout> python tests/env_reference.py [--write tests/data/env_reference.json]

The same fixed actions (uniform in [-1.5, 1.5], so a third of them out of bounds) and
seeds are stepped with `step_and_maybe_reset`, the loop a collector runs. The reference
file was written from commit 520db25 (the numpy core that owned the rules), so the test
checks that the transform stack gives the same trajectories bit for bit.
"""

import argparse
import hashlib
import json

import numpy as np
import torch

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


def trajectory(expression, steps=STEPS, seed=3):
    import tonic_trl.envs
    env = eval(expression, vars(tonic_trl.envs))
    try:
        env.set_seed(seed)
        rng = np.random.default_rng(seed)
        shape = tuple(env.action_spec.shape)
        tensordict = env.reset()
        rows = {name: [] for name in ENTRIES}
        for _ in range(steps):
            tensordict.set("action", torch.as_tensor(rng.uniform(-1.5, 1.5, shape), dtype=torch.float32))
            stepped, tensordict = env.step_and_maybe_reset(tensordict)
            for name, read in ENTRIES.items():
                rows[name].append(read(stepped).clone())
    finally:
        env.close()
    return {name: torch.stack(values).numpy() for name, values in rows.items()}


def digest(array):
    array = np.ascontiguousarray(array)
    return f"{array.dtype}{list(array.shape)}:" + hashlib.sha256(array.tobytes()).hexdigest()


def summary(arrays):
    return {name: {"digest": digest(array), "head": array[:3].tolist(),
                   "flags": int(array.sum()) if array.dtype == bool else None}
            for name, array in arrays.items()}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write")
    arguments = parser.parse_args()
    result = {name: summary(trajectory(expression)) for name, expression in CASES.items()}
    text = json.dumps(result, indent=1, sort_keys=True)
    if arguments.write:
        with open(arguments.write, "w") as file:
            file.write(text + "\n")
    for name, entries in result.items():
        print(name, {key: value["digest"][-8:] for key, value in entries.items()})


if __name__ == "__main__":
    main()
