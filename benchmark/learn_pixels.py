"""DrQ-v2 on a DeepMind Control task from pixels (Yarats et al. 2021), through the CLI.

Runs `python -m tonic_trl.train` with `agents.DrQv2` on `envs.ControlSuite(task, from_pixels=True)`
(84 x 84, 3 frames, action repeat 2), testing like their code (10 episodes every 10,000 frames =
5,000 agent steps), into <folder>/<task>/DrQv2[-name]/<seed> (`--folder`: benchmark/data by
default). Steps are agent steps (2 frames each). The agent's settings are the paper's, except
what the flags change (`--batch-size`, `--seed-steps`, `--replay-size`, `--schedule-steps`);
`--print` only prints the command.

On a GPU, sized for a few minutes at an estimated 100 agent steps/s (not measured yet; MuJoCo
must render through the GPU's EGL: software rendering alone costs 0.2 s a frame), the paper's
settings, 20,000 agent steps = 40,000 frames, to set against their cartpole-swingup curve there:

    python -m benchmark.learn_pixels --task cartpole-swingup --steps 20000 --device cuda --name gpu-20k

A short CPU run (MuJoCo's software rendering costs about 0.2 s a frame here, and an update of
256 stacks of 84 x 84 several seconds on one thread, so batches are smaller and start earlier):

    OMP_NUM_THREADS=1 nice -n 19 python -m benchmark.learn_pixels --task cartpole-balance --steps 2000 \\
        --device cpu --batch-size 32 --seed-steps 500 --schedule-steps 2000 --replay-size 2000 \\
        --epoch-steps 500 --test-episodes 1 --name cpu-2k
"""

import argparse
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "benchmark", "data")


def agent_code(batch_size=256, seed_steps=2000, replay_size=int(1e6), schedule_steps=500_000):
    """The `--agent` expression: DrQv2() with these settings (its defaults: the paper's)."""
    replay = (f"tonic_trl.replays.FrameBuffer(frames=3, size={replay_size}, return_steps=3, batch_iterations=1, "
              f"batch_size={batch_size}, steps_before_batches={seed_steps}, steps_between_batches=2)")
    schedule = f"tonic_trl.agents.drqv2.LinearSchedule(1.0, 0.1, {schedule_steps})"
    exploration = f"tonic_trl.agents.drqv2.ScheduledNormalActionNoise({schedule}, start_steps={seed_steps})"
    return f"tonic_trl.agents.DrQv2(replay={replay}, exploration={exploration}, std_schedule={schedule})"


def command(args):
    name = "DrQv2" + (f"-{args.name}" if args.name else "")
    return [sys.executable, "-m", "tonic_trl.train",
            "--agent", agent_code(args.batch_size, args.seed_steps, args.replay_size, args.schedule_steps),
            "--environment", f"tonic_trl.envs.ControlSuite({args.task!r}, from_pixels=True)",
            "--trainer", f"tonic_trl.Trainer(steps={args.steps}, epoch_steps={args.epoch_steps}, "
                         f"save_steps={args.steps}, test_episodes={args.test_episodes})",
            "--name", name, "--seed", str(args.seed), "--device", args.device]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--steps", type=int, default=20000, help="agent steps (2 frames each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--seed-steps", type=int, default=2000, help="uniform actions and no updates until then")
    parser.add_argument("--replay-size", type=int, default=int(1e6))
    parser.add_argument("--schedule-steps", type=int, default=500_000, help="the std's 1.0 -> 0.1 length")
    parser.add_argument("--epoch-steps", type=int, default=5000)
    parser.add_argument("--test-episodes", type=int, default=10)
    parser.add_argument("--name", default="")
    parser.add_argument("--folder", default=DATA, help="where the run folder goes")
    parser.add_argument("--print", action="store_true", help="print the command only")
    args = parser.parse_args()
    line = command(args)
    if args.print:
        print(" ".join(map(repr, line)))
        return
    os.makedirs(args.folder, exist_ok=True)
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
    environment.setdefault("MUJOCO_GL", "egl")
    sys.exit(subprocess.call(line, cwd=args.folder, env=environment))


if __name__ == "__main__":
    main()
