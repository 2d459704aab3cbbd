"""Replay memory per transition for Atari's 4 x 84 x 84 uint8 stacks: `FrameBuffer` (each frame
once) against `Buffer` (the stacked observations stored as they come), on the same transitions.

    python benchmark/pixels_memory.py [--game Breakout] [--steps 1500] [--size 1000] [--workers 2] [--return-steps 3]

Random actions through `envs.Atari` (episodic life: many episode ends); both replays get the
same batches of 10 steps and fill their rings. Bytes are those of the storages' tensors (the
transitions' storage, plus for FrameBuffer its frame ring and its episodes' first frames).
"""

import argparse

import torch

from tonic_trl.envs import Atari, distribute
from tonic_trl.replays import Buffer, FrameBuffer


def storage_bytes(storage):
    return storage.get(torch.arange(storage.max_size)).bytes()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--game", default="Breakout")
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--return-steps", type=int, default=3)
    arguments = parser.parse_args()
    env = distribute(lambda: Atari(arguments.game), 1, arguments.workers)
    env.set_seed(0)
    options = dict(size=arguments.size, return_steps=arguments.return_steps, batch_size=32)
    stacked, frames = Buffer(**options), FrameBuffer(frames=4, **options)
    stacked.initialize(seed=0), frames.initialize(seed=0)
    generator = torch.Generator().manual_seed(0)
    root, ends = env.reset(), 0
    for _ in range(arguments.steps // (10 * arguments.workers)):
        steps = []
        for _ in range(10):
            root["action"] = torch.randint(0, env.action_spec.space.n, env.batch_size, generator=generator)
            step, root = env.step_and_maybe_reset(root)
            steps.append(step.exclude("step_count", ("next", "step_count")).clone())
        batch = torch.stack(steps, 1)
        ends += int(batch["next", "done"].sum())
        stacked.extend(batch), frames.extend(batch)
    env.close()
    count = len(stacked)
    naive = storage_bytes(stacked.replay_buffer.storage) / count
    firsts = sum(frame.numel() for frame in frames.firsts.values())
    single = (storage_bytes(frames.replay_buffer.storage) + storage_bytes(frames.frame_storage) + firsts) / count
    print(f"{arguments.game}, {count} transitions stored ({arguments.workers} workers, {ends} episode ends, "
          f"{len(frames.firsts)} first frames kept, n = {arguments.return_steps})")
    print(f"Buffer (stacks):       {naive:10.0f} B per transition, {naive * 1e5 / 2 ** 30:.2f} GiB per 100k")
    print(f"FrameBuffer (frames):  {single:10.0f} B per transition, {single * 1e5 / 2 ** 30:.2f} GiB per 100k")
    print(f"ratio: {single / naive:.3f}")


if __name__ == "__main__":
    main()
