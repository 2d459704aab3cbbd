"""tonic_trl's losses in plain TorchRL loops: nothing from tonic_trl but the loss.

Each loop uses TorchRL's GymEnv (with TorchRL's DoubleToFloat and ActionScaling to [-1, 1]), Collector,
TensorDictReplayBuffer (off-policy) or GAE (on-policy), SoftUpdate and stock modules
(MLP, TensorDictModule, ProbabilisticActor, ValueOperator, AdditiveGaussianModule):

    nice -n 10 python -m benchmark.interop --loss sac --seed 0   # SACLoss, Pendulum-v1, 30k steps
    nice -n 10 python -m benchmark.interop --loss td4 --seed 0   # TD4Loss
    nice -n 10 python -m benchmark.interop --loss mpo --seed 0   # MPOLoss
    nice -n 10 python -m benchmark.interop --loss ppo --seed 0   # ClippedRatioLoss, InvertedPendulum-v5, 300k

Off-policy: 1,000 random steps, then batches of 50 env steps each followed by 50 updates
(batch 256, Adam 3e-4, tau 0.005); TD4 updates its actor and targets every 2nd batch and
explores with N(0, 0.1). PPO: Tonic's schedule (segments of 4,096 steps, 80 full-batch
iterations, Adam 3e-4 / 1e-3, KL stop at 0.015) with TorchRL's GAE (0.99, 0.97). Every
`--eval` steps, the mean score of 5 deterministic test episodes is printed and appended to
`benchmark/data/<env>/interop-<LOSS>/<seed>/log.csv` (columns as a tonic_trl run's, so
`python -m tonic_trl.plot` reads them), next to a config.yaml naming the command, commit and
versions. `python -m benchmark.report interop --write` writes results/interop.md from them.
"""

import argparse
import os
import subprocess
import sys
import time

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ActionScaling, Compose, DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SoftUpdate
from torchrl.objectives.value import GAE

from tonic_trl.losses import ClippedRatioLoss, MPOLoss, SACLoss, TD4Loss


def make_env(name, seed):
    env = TransformedEnv(GymEnv(name), Compose(DoubleToFloat(), ActionScaling()))
    env.set_seed(seed)
    return env


def mlp(inputs, outputs, hidden, activation=nn.ReLU):
    return MLP(in_features=inputs, out_features=outputs, num_cells=[hidden, hidden], activation_class=activation)


def gaussian_actor(observations, actions, hidden, distribution_class, activation=nn.ReLU, bounded_loc=False):
    layers = [mlp(observations, 2 * actions, hidden, activation), NormalParamExtractor()]
    modules = [TensorDictModule(nn.Sequential(*layers), ["observation"], ["loc_raw" if bounded_loc else "loc", "scale"])]
    if bounded_loc:  # MPO's Gaussian: the mean in [-1, 1], as Tonic's head
        modules.append(TensorDictModule(nn.Tanh(), ["loc_raw"], ["loc"]))
    return ProbabilisticActor(TensorDictSequential(*modules), in_keys=["loc", "scale"], distribution_class=distribution_class)


def critic(observations, actions, outputs=1, hidden=256):
    return ValueOperator(mlp(observations + actions, outputs, hidden), in_keys=["observation", "action"])


def evaluate(env, policy, episodes=5):
    scores = []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(episodes):
            scores.append(env.rollout(10000, policy).get(("next", "reward")).sum().item())
    return sum(scores) / len(scores)


ENVIRONMENTS = {"sac": "Pendulum-v1", "td4": "Pendulum-v1", "mpo": "Pendulum-v1", "ppo": "InvertedPendulum-v5"}
COLUMNS = ("train/steps", "test/episode_score/mean", "train/seconds")


class Log:
    """log.csv rows (a tonic_trl run's column names), each flushed as it is written."""

    def __init__(self, folder, command):
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, "log.csv")
        if os.path.exists(path):
            raise SystemExit(f"{path} exists: remove it to record this run again")
        self._write_config(folder, command)
        self.file = open(path, "w")
        self.file.write(",".join(COLUMNS) + "\n")
        self.file.flush()

    @staticmethod
    def _write_config(folder, command):
        import tensordict
        import torchrl
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
        lines = [f"command: {command!r}", f"commit: {commit or 'unknown'}", f"torch: {torch.__version__}",
                 f"torchrl: {torchrl.__version__}", f"tensordict: {tensordict.__version__}"]
        temporary = os.path.join(folder, "config.yaml.tmp")
        with open(temporary, "w") as file:
            file.write("\n".join(lines) + "\n")
        os.replace(temporary, os.path.join(folder, "config.yaml"))

    def row(self, steps, score, seconds):
        print(f"{steps},{score:.1f},{seconds:.0f}", flush=True)
        self.file.write(f"{steps},{score},{seconds}\n")
        self.file.flush()


def off_policy(name, seed, steps, every, log):
    env, test_env = make_env("Pendulum-v1", seed), make_env("Pendulum-v1", seed + 1000)
    observations, actions = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    if name == "sac":
        actor = gaussian_actor(observations, actions, 256, TanhNormal)
        loss = SACLoss(actor, [critic(observations, actions) for _ in range(2)])
        policy, delay = actor, 1
    elif name == "mpo":
        actor = gaussian_actor(observations, actions, 256, IndependentNormal, bounded_loc=True)
        loss = MPOLoss(actor, critic(observations, actions), action_size=actions)
        policy, delay = actor, 1
    else:
        actor = TensorDictModule(nn.Sequential(mlp(observations, actions, 256), nn.Tanh()), ["observation"], ["action"])
        loss = TD4Loss(actor, [critic(observations, actions, 51) for _ in range(2)])
        noise = AdditiveGaussianModule(env.action_spec, sigma_init=0.1, sigma_end=0.1, safe=True)
        policy, delay = TensorDictSequential(actor, noise), 2
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=3e-4)
    critic_optimizer = torch.optim.Adam(loss.qvalue_network.parameters(), lr=3e-4)
    dual_optimizer = torch.optim.Adam(loss.dual_parameters(), lr=1e-2) if name == "mpo" else None
    updater = SoftUpdate(loss, tau=0.005)
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(steps), batch_size=256)
    collector = Collector(env, policy, frames_per_batch=50, total_frames=steps, init_random_frames=1000,
                          auto_register_policy_transforms=False)
    start, done = time.time(), 0
    for batch in collector:
        replay.extend(batch.reshape(-1))
        done += batch.numel()
        if done > 1000:
            for index in range(batch.numel()):
                sample = replay.sample()
                step([critic_optimizer], loss.critic_loss(sample)["loss_qvalue"])
                if (index + 1) % delay == 0:
                    terms = loss.actor_loss(sample)
                    step([actor_optimizer] + ([dual_optimizer] if dual_optimizer else []),
                         sum(value for key, value in terms.items() if key.startswith("loss_")))
                    updater.step()
        if done % every == 0:
            log.row(done, evaluate(test_env, actor), time.time() - start)
    collector.shutdown()


def step(optimizers, loss):
    for optimizer in optimizers:
        optimizer.zero_grad()
    loss.backward()
    for optimizer in optimizers:
        optimizer.step()


def ppo(seed, steps, every, log, segment=4096):
    env, test_env = make_env("InvertedPendulum-v5", seed), make_env("InvertedPendulum-v5", seed + 1000)
    observations, actions = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor = gaussian_actor(observations, actions, 64, IndependentNormal, nn.Tanh, bounded_loc=True)
    value = ValueOperator(mlp(observations, 1, 64, nn.Tanh), in_keys=["observation"])
    loss = ClippedRatioLoss(actor, value)
    advantages = GAE(gamma=0.99, lmbda=0.97, value_network=value, average_gae=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=3e-4)
    critic_optimizer = torch.optim.Adam(value.parameters(), lr=1e-3)
    collector = Collector(env, actor, frames_per_batch=segment, total_frames=steps, auto_register_policy_transforms=False)
    start, done, next_eval = time.time(), 0, every
    for batch in collector:
        with torch.no_grad():
            batch = advantages(batch)
            batch.set("action_log_prob", actor.get_dist(batch).log_prob(batch.get("action")))
        done += batch.numel()
        train_actor = True
        for _ in range(80):
            if train_actor:
                output = loss.actor_loss(batch)
                step([actor_optimizer], output["loss_objective"])
                train_actor = not output["stop"]
            step([critic_optimizer], loss.critic_loss(batch)["loss_critic"])
        if done >= next_eval:
            next_eval += every
            log.row(done, evaluate(test_env, actor), time.time() - start)
    collector.shutdown()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loss", choices=["sac", "td4", "mpo", "ppo"], required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--eval", type=int)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--root", default=os.path.join(os.path.dirname(__file__), "data"),
                        help="the logs go to ROOT/<env>/interop-<LOSS>/<seed>/ (default: benchmark/data)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    folder = os.path.join(args.root, ENVIRONMENTS[args.loss], f"interop-{args.loss.upper()}", str(args.seed))
    log = Log(folder, " ".join(["python -m benchmark.interop", *sys.argv[1:]]))
    print(",".join(COLUMNS), flush=True)
    if args.loss == "ppo":
        ppo(args.seed, args.steps or 300000, args.eval or 20000, log)
    else:
        off_policy(args.loss, args.seed, args.steps or 30000, args.eval or 2000, log)


if __name__ == "__main__":
    main()
