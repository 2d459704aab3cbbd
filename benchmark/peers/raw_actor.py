"""tonic_trl's default models with the actor input of Tonic v0.3's torch agents: raw
observations (its `models.Actor.initialize` never hands the normalizer to the encoder; the
critics keep the shared one). For the parity diagnostics of benchmark/results/parity.md:

    python -m benchmark.sweep --agents "SAC-rawactor=tonic_trl.agents.SAC(model=benchmark.peers.raw_actor.sac_model)" \\
        --header "import benchmark.peers.raw_actor" --environments HalfCheetah-v5 --seeds 0-4 ...
    python -m benchmark.sweep --agents "PPO-rawactor=tonic_trl.agents.PPO(model=benchmark.peers.raw_actor.ppo_model)" \\
        --header "import benchmark.peers.raw_actor" --environments Walker2d-v5 --seeds 0-4 ...

Each is its default with the actor's encoder replaced (an encoder has no weights), so the
initial weights equal the default's for a seed.
"""

from tonic_trl import models
from tonic_trl.agents import a2c, sac


def sac_model(observation_size, action_size):
    """`agents.sac.default_model` with an actor that reads raw observations."""
    model = sac.default_model(observation_size, action_size)
    model.actor.network.encoder = models.ObservationEncoder(None)
    return model


def ppo_model(observation_size, action_size):
    """`agents.a2c.default_model` (PPO's) with an actor that reads raw observations."""
    model = a2c.default_model(observation_size, action_size)
    model.actor.network.encoder = models.ObservationEncoder(None)
    return model
