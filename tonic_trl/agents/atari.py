"""Atari presets: DQN and PPO on `envs.Atari`'s 4 x 84 x 84 uint8 stacks with the Nature-DQN
conv encoder (`models.encoders`), at the settings of CleanRL's Atari scripts.

    python -m tonic_trl.train --agent 'tonic_trl.agents.atari.DQN()' \\
        --environment 'tonic_trl.envs.Atari("Pong")' \\
        --test_environment 'tonic_trl.envs.Atari("Pong", episodic_life=False, clip_rewards=False)'

`DQN()`: CleanRL's dqn_atari.py (Mnih et al. 2015's DQN): Adam 1e-4, batch 32, gamma 0.99, a
gradient step every 4 env steps after 80,000, the target network copied every 1000 env steps
(250 gradient steps), epsilon from 1 to 0.01 over the first 1M steps (10% of 10M), the squared
TD error, not double, no gradient clipping. The replay holds 1e5 transitions (CleanRL's 1e6 would
take 7 GB even stored as single frames, `replays.FrameBuffer`), 1-step returns.

`PPO()`: CleanRL's ppo_atari.py where Tonic's PPO has the same setting: segments of 128 steps
per worker (run it with 8 workers: `--parallel 8` or `--sequential 8`), gamma 0.99, lambda 0.95,
4 epochs of 4 minibatches (256 of 1024), ratio clip 0.1, entropy bonus 0.01, Adam 2.5e-4 for
both networks, no KL stop. What differs from CleanRL: Tonic's PPO steps the actor's loss and the
critic's with one optimizer each (CleanRL: one step on policy + 0.5 value - 0.01 entropy, with
the value loss clipped and gradients clipped to 0.5), and the learning rate stays constant
(CleanRL anneals it to 0). The encoders are separate by default; `shared_encoder=True` gives
actor and critic one encoder and torso (CleanRL's shape), which both losses then train.
"""

from torch import nn
from torchrl.modules import ValueOperator

from tonic_trl import explorations, models, optimizers, replays
from tonic_trl.agents import dqn, ppo
from tonic_trl.agents.agent import ActionSpecError
from tonic_trl.models.encoders import ImageEncoder, nature_convs


def _images(observation_size):
    if not (isinstance(observation_size, tuple) and len(observation_size) == 3):
        raise models.ObservationSpecError(f"the Atari presets need image observations (C, H, W), "
                                          f"not of size {observation_size}")
    return observation_size


def nature_network(observation_size, head):
    """Mnih et al. 2015's network: the Nature conv body, a 512-unit ReLU torso, `head(512)`."""
    encoder = ImageEncoder(_images(observation_size), nature_convs)
    return models.Network(encoder, models.MLP(encoder.size, (512,), nn.ReLU), head(512))


def q_model(observation_size, action_count):
    """The Nature DQN, read as the critic and as the greedy actor; no normalizer (pixels are scaled)."""
    network = nature_network(observation_size, lambda size: models.QValueHead(size, (action_count,)))
    return models.ActorCritic(models.GreedyActor(network),
                              ValueOperator(network, in_keys=["observation"], out_keys=["action_value"]), None)


def actor_critic(observation_size, action_count, discrete=True, shared_encoder=False):
    """A categorical actor and a critic on Nature networks; with `shared_encoder`, one conv body
    and torso under both heads (CleanRL's ppo_atari.py)."""
    if not discrete:
        raise ActionSpecError("the Atari actor-critic needs discrete actions (a Categorical action spec)")
    if shared_encoder:
        body = nature_network(observation_size, lambda size: nn.Identity())
        actor_network = nn.Sequential(body, models.CategoricalPolicyHead(512, action_count))
        critic_network = nn.Sequential(body, models.ValueHead(512))
    else:
        actor_network = nature_network(observation_size, lambda size: models.CategoricalPolicyHead(size, action_count))
        critic_network = nature_network(observation_size, models.ValueHead)
    return models.ActorCritic(actor=models.CategoricalActor(actor_network),
                              critic=ValueOperator(critic_network, in_keys=["observation"]),
                              observation_normalizer=None)


def DQN(**options):
    """`agents.DQN` with CleanRL's dqn_atari.py settings (see the module docstring); `options`
    override any of them (e.g. `replay=`, `exploration=`)."""
    settings = dict(
        model=q_model,
        replay=replays.FrameBuffer(frames=4, size=int(1e5), batch_iterations=1, batch_size=32,
                                   steps_before_batches=80_000, steps_between_batches=4),
        exploration=explorations.EpsilonGreedy(epsilon_start=1.0, epsilon_end=0.01, annealing_steps=1_000_000,
                                               start_steps=0),
        optimizer=optimizers.adam(1e-4), double=False, target_update_interval=250, loss_function="l2",
        max_grad_norm=None)
    settings.update(options)
    return dqn.DQN(**settings)


def PPO(shared_encoder=False, **options):
    """`agents.PPO` with CleanRL's ppo_atari.py settings where Tonic's PPO has them (see the
    module docstring); `options` override any of them."""
    from tonic_trl import losses
    settings = dict(
        model=lambda size, count, discrete=True: actor_critic(size, count, discrete, shared_encoder),
        replay=replays.Segment(size=128, batch_iterations=4, batch_size=256, discount_factor=0.99,
                               trace_decay=0.95),
        loss=lambda actor, critic: losses.ClippedRatioLoss(actor, critic, ratio_clip=0.1, kl_threshold=float("inf"),
                                                           entropy_coeff=0.01),
        actor_optimizer=optimizers.adam(2.5e-4), critic_optimizer=optimizers.adam(2.5e-4))
    settings.update(options)
    return ppo.PPO(**settings)
