"""tonic_trl's default models with the actor input of Tonic v0.3's torch agents: raw
observations (its `models.Actor.initialize` never hands the normalizer to the encoder; the
critics keep the shared one). For the parity diagnostics of benchmark/results/parity.md:

    python -m benchmark.sweep --agents "SAC-rawactor=tonic_trl.agents.SAC(model=benchmark.peers.raw_actor.sac_model)" \\
        --header "import benchmark.peers.raw_actor" --environments HalfCheetah-v5 --seeds 0-4 ...

Each is built in its default's order, so the initial weights equal the default's for a seed.
"""

from torch import nn

from tonic_trl import models, normalizers
from tonic_trl.agents import ddpg


def sac_model(observation_size, action_size):
    """`agents.sac.default_model` with an actor that reads raw observations."""
    normalizer = normalizers.mean_std(observation_size)
    network = models.Network(models.ObservationEncoder(None),
                             models.MLP(models.flat_size(observation_size), (256, 256), nn.ReLU),
                             models.GaussianPolicyHead(256, action_size, loc_activation=None))
    return models.ActorCritic(models.GaussianActor(network, models.TanhNormal),
                              ddpg.critics(observation_size, action_size, normalizer, 2), normalizer)
