"""Where an off-policy agent's time goes on walker-walk, in both libraries, without a profiler.

    python -m benchmark.peers.walker_costs TONIC_SOURCE [--agent DDPG] [--library both|ours|tonic]

Builds each library's default agent (one torch thread; updates from step 1,000 and policy
actions from step 0, so every timed step acts with the policy), fills the replay with 1,100
steps, then reports the best of 5 repeats, in CPU microseconds (`time.process_time`):
- update: one batch of Tonic's update phase (50 batches of 100), the phase's sampling included;
- acting: the exploration policy alone on one observation, repeated;
- act + env: acting and stepping the env in turn (ours: the collector's batch of 50 steps,
  its final stack included), which is what a training step costs besides the update.
cProfile inflates many-small-call Python code (Tonic's per-tensor Adam, our TensorDict
plumbing) unevenly; these are the unprofiled costs. Both libraries pay a cost for alternating
MuJoCo and torch (caches): acting + env is more than acting plus env timed apart.
"""

import argparse
import sys
import time

REPEATS = 5


def best(function, count):
    """The best over REPEATS of the mean CPU time per call of `function`, in us."""
    times = []
    for _ in range(REPEATS):
        start = time.process_time()
        for _ in range(count):
            function()
        times.append((time.process_time() - start) / count * 1e6)
    return min(times)


def ours(agent_name):
    import torch
    torch.set_num_threads(1)
    import tonic_trl
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from torchrl.collectors import Collector
    from tonic_trl import fast, seeding
    from tonic_trl.trainer import _FiniteActions
    env = tonic_trl.envs.ControlSuite("walker-walk")
    agent = getattr(tonic_trl.agents, agent_name)(
        replay=tonic_trl.replays.Buffer(steps_before_batches=1000),
        exploration=tonic_trl.explorations.NormalActionNoise(start_steps=0))
    seeding.seed_globals(0)
    env.set_seed(0)
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    policy = _FiniteActions(agent.policy, "action")  # what the trainer gives the collector
    collector = fast.lean(Collector)(env, policy, frames_per_batch=agent.steps_between_updates, total_frames=-1,
                              exploration_type=ExplorationType.RANDOM, track_traj_ids=False,
                              auto_register_policy_transforms=False)
    batches, steps = iter(collector), 0
    while steps < 1100:
        steps += agent.steps_between_updates
        agent.update(next(batches), steps)
    update = best(agent._update_phase, 4) / agent.replay.batch_iterations
    carrier = collector._carrier
    with set_exploration_type(ExplorationType.RANDOM), torch.inference_mode():
        acting = best(lambda: policy(carrier), 500)
    act_env = best(lambda: next(batches), 4) / agent.steps_between_updates
    collector.shutdown(close_env=True)
    return update, acting, act_env


def tonic(agent_name, source):
    from benchmark.peers import tonic_v03
    tonic = tonic_v03.load(source)
    import torch
    torch.set_num_threads(1)
    import tonic.torch  # noqa: F401
    env = tonic.environments.distribute(lambda: tonic.environments.ControlSuite("walker-walk"))
    agent = getattr(tonic.torch.agents, agent_name)(
        replay=tonic.replays.Buffer(steps_before_batches=1000),
        exploration=tonic.explorations.NormalActionNoise(start_steps=0))
    agent.initialize(observation_space=env.observation_space, action_space=env.action_space, seed=0)
    state = {"observations": env.start(), "steps": 0}

    def act_and_step(update=False):
        actions = agent.step(state["observations"], state["steps"])
        state["observations"], infos = env.step(actions)
        state["steps"] += 1
        if update:
            agent.update(**infos, steps=state["steps"])

    for _ in range(1100):
        act_and_step(update=True)

    def phase():  # Tonic's _update normalizes with what was recorded since the last phase
        agent.model.observation_normalizer.record(state["observations"])
        agent._update(state["steps"])

    update = best(phase, 4) / agent.replay.batch_iterations
    acting = best(lambda: agent.step(state["observations"], state["steps"]), 500)
    act_env = best(act_and_step, 200)
    return update, acting, act_env


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="folder holding Tonic's tonic/ package")
    parser.add_argument("--agent", default="DDPG", choices=("DDPG", "TD3"))
    parser.add_argument("--library", default="both", choices=("both", "ours", "tonic"))
    args = parser.parse_args(argv)
    if args.library == "both":  # one process per library, Tonic first
        import subprocess
        for library in ("tonic", "ours"):
            subprocess.run([sys.executable, "-m", "benchmark.peers.walker_costs", args.source, "--agent", args.agent,
                            "--library", library], check=True)
        return 0
    library = args.library
    update, acting, act_env = tonic(args.agent, args.source) if library == "tonic" else ours(args.agent)
    per_50 = (50 * update + 50 * act_env) / 1000
    print(f"{library:5s} {args.agent}: update {update:6.0f} us/batch, acting {acting:4.0f} us/step, "
          f"act + env {act_env:4.0f} us/step; per 50 env steps (50 batches): {per_50:5.1f} ms", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
