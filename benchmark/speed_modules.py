"""Per-call costs of tonic_trl's lean module subclasses and losses next to TorchRL's stock ones,
interleaved in one process (median microseconds over rounds; paired ratios per round):

    nice -n 10 python -m benchmark.speed_modules --rounds 5

- acting, one env step: `models.GaussianActor` vs a stock ProbabilisticActor (TanhNormal)
  over the same 64x64 network; `models.DeterministicActor` vs a TensorDictModule;
- one TD3 critic step (batch 256, 256x256): twin critics as one `models.Ensemble` vs a
  plain list of two ValueOperators, both through `losses.TD3Loss`;
- one SAC update (critic + actor steps, targets), batch 256, 256x256: `losses.SACLoss` vs
  TorchRL's SACLoss with the same stock modules and Adam.
"""

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss as TorchRLSACLoss
from torchrl.objectives import SoftUpdate

from tonic_trl import losses, models, optimizers
from tonic_trl.agents import ddpg

OBS, ACT, BATCH = 17, 6, 256


def timed(function, calls):
    start = time.perf_counter()
    for _ in range(calls):
        function()
    return (time.perf_counter() - start) / calls * 1e6


def acting():
    network = nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[64, 64], activation_class=nn.Tanh),
                            NormalParamExtractor())
    lean = models.GaussianActor(network, models.TanhNormal, seed=0)
    stock = ProbabilisticActor(TensorDictModule(network, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                               distribution_class=TanhNormal)
    deterministic = nn.Sequential(MLP(in_features=OBS, out_features=ACT, num_cells=[64, 64]), nn.Tanh())
    td = TensorDict(observation=torch.randn(1, OBS), batch_size=[1])

    def run(module):
        return lambda: module(td)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return {"GaussianActor": timed(run(lean), 2000), "ProbabilisticActor": timed(run(stock), 2000),
                "DeterministicActor": timed(run(models.DeterministicActor(deterministic)), 2000),
                "TensorDictModule": timed(run(TensorDictModule(deterministic, ["observation"], ["action"])), 2000)}


def batch():
    return TensorDict({"observation": torch.randn(BATCH, OBS), "action": torch.rand(BATCH, ACT) * 2 - 1,
                       "next": {"observation": torch.randn(BATCH, OBS), "reward": torch.randn(BATCH, 1),
                                "done": torch.zeros(BATCH, 1, dtype=torch.bool),
                                "terminated": torch.zeros(BATCH, 1, dtype=torch.bool)}}, batch_size=[BATCH])


def critic_step():
    data = batch()
    results = {}
    for name in ("Ensemble", "list"):
        torch.manual_seed(0)
        actor = ddpg.actor(OBS, ACT, None)
        if name == "Ensemble":
            critics = ddpg.critics(OBS, ACT, None, 2)
        else:
            critics = [ValueOperator(MLP(in_features=OBS + ACT, out_features=1, num_cells=[256, 256],
                                         activation_class=nn.ReLU), in_keys=["observation", "action"])
                       for _ in range(2)]
        loss = losses.TD3Loss(actor, critics)
        optimizer = optimizers.adam(1e-3)(loss.qvalue_network.parameters())
        results[name] = timed(lambda: optimizers.step(loss.critic_loss(data), optimizer), 30)
    return results


def sac_update():
    data = batch()
    results = {}
    for name in ("tonic_trl SACLoss", "TorchRL SACLoss"):
        torch.manual_seed(0)
        network = nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[256, 256],
                                    activation_class=nn.ReLU), NormalParamExtractor())
        actor = ProbabilisticActor(TensorDictModule(network, ["observation"], ["loc", "scale"]),
                                   in_keys=["loc", "scale"], distribution_class=TanhNormal)
        critic = ValueOperator(MLP(in_features=OBS + ACT, out_features=1, num_cells=[256, 256], activation_class=nn.ReLU),
                               in_keys=["observation", "action"])
        if name == "tonic_trl SACLoss":
            loss = losses.SACLoss(actor, critic)
            critic_optimizer = optimizers.adam(3e-4)(loss.qvalue_network.parameters())
            actor_optimizer = optimizers.adam(3e-4)(actor.parameters())

            def update():
                optimizers.step(loss.critic_loss(data), critic_optimizer)
                optimizers.step(loss.actor_loss(data), actor_optimizer)
                updater.step()
        else:
            loss = TorchRLSACLoss(actor, critic, num_qvalue_nets=2, fixed_alpha=True, alpha_init=0.2, target_entropy=-ACT,
                                  loss_function="l2")
            optimizer = optimizers.adam(3e-4)(loss.parameters())

            def update():
                output = loss(data.clone(False))
                optimizer.zero_grad(set_to_none=True)
                (output["loss_actor"] + output["loss_qvalue"]).backward()
                optimizer.step()
                updater.step()
        updater = SoftUpdate(loss, tau=0.005)
        update()
        results[name] = timed(update, 20)
    return results


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rounds = [{**acting(), **critic_step(), **sac_update()} for _ in range(args.rounds)]
    pairs = [("GaussianActor", "ProbabilisticActor"), ("DeterministicActor", "TensorDictModule"),
             ("Ensemble", "list"), ("tonic_trl SACLoss", "TorchRL SACLoss")]
    print("| system | median us per call | per-round ratio to the stock one |\n|---|---|---|")
    for ours, theirs in pairs:
        for name in (ours, theirs):
            ratios = ", ".join(f"{result[name] / result[theirs]:.2f}" for result in rounds)
            print(f"| {name} | {statistics.median(result[name] for result in rounds):.0f} | {ratios} |")


if __name__ == "__main__":
    main()
