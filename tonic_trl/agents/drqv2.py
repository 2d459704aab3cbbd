"""DrQ-v2 (Yarats et al. 2021, "Mastering Visual Continuous Control: Improved Data-Augmented
Reinforcement Learning", https://arxiv.org/abs/2107.09645): DDPG from pixels, written by
difference from `agents.DDPG`.

    python -m tonic_trl.train --agent 'tonic_trl.agents.DrQv2()' \\
        --environment 'tonic_trl.envs.ControlSuite("cartpole-swingup", from_pixels=True)'

What it adds to DDPG, each default as in the paper (section 3 and its appendix's hyperparameter
table; their code, github.com/facebookresearch/drqv2, for what the paper leaves out):
- the observations: `envs.ControlSuite(..., from_pixels=True)`'s 3 stacked 84 x 84 RGB frames,
  action repeat 2, stored once per frame (`replays.FrameBuffer(frames=3)`);
- the random shift (`random_shift`, pad 4) of each sampled batch's observations and next
  observations, before the encoder;
- one encoder (`models.encoders.drqv2_convs`, pixels scaled to [-0.5, 0.5]) that the critic
  loss alone trains: the actor reads its features detached, and the target critic reads the
  online encoder's (there is no target encoder);
- actor and critic trunks Linear(50) -> LayerNorm -> tanh, then MLPs of (1024, 1024), twin
  critics over one critic trunk; their code's orthogonal init (`orthogonal_init`);
- the loss `losses.DrQv2Loss` (TD3 without a target actor, the actor through min(Q1, Q2));
- 3-step returns, discount 0.99, a replay of 1e6 transitions, batches of 256, Adam 1e-4 for
  all networks, target critic tau 0.01, one batch every 2 agent steps after 2000 (their 4000
  seed frames), uniform actions up to agent step 2000 (their num_expl_steps);
- the exploration std sigma, linear from 1.0 to 0.1 over 500k agent steps (their easy and
  medium tasks; `LinearSchedule`, counted in agent steps as their code's `global_step`, so
  1M frames at action repeat 2), the same sigma for the exploration noise and, clipped to
  0.3, for the target and actor actions of the loss.
"""

import torch
from torch import nn

from tonic_trl import explorations, losses, models, optimizers, replays
from tonic_trl.agents import ddpg
from tonic_trl.models.encoders import ImageEncoder, drqv2_convs


def random_shift(images, pad=4, generator=None):
    """DrQ's random shift: each image of `images` [..., C, H, W] padded by `pad` pixels (its edge
    pixels repeated), then cropped back to H x W at an offset (row, column) drawn uniformly in
    [0, 2 pad]^2 per image (`torch.randint(0, 2 pad + 1, (images, 2))` from `generator`).
    Integer offsets, as in DrQ (Kostrikov et al. 2020); DrQ-v2's bilinear `grid_sample` samples
    the padded image at pixel centres moved by whole pixels, which is the same crop up to float
    rounding. Here the pad is an index clamp, so uint8 stays uint8 and exact."""
    shape = images.shape
    flat = images.reshape(-1, *shape[-3:])
    count, _, height, width = flat.shape
    device = images.device if generator is None else generator.device
    offsets = torch.randint(0, 2 * pad + 1, (count, 2), generator=generator, device=device).to(images.device) - pad
    rows = (offsets[:, :1] + torch.arange(height, device=images.device)).clamp(0, height - 1)  # [B, H]
    columns = (offsets[:, 1:] + torch.arange(width, device=images.device)).clamp(0, width - 1)  # [B, W]
    crops = flat[torch.arange(count, device=images.device)[:, None, None], :, rows[:, :, None], columns[:, None, :]]
    return crops.permute(0, 3, 1, 2).reshape(shape)  # (advanced indices first: [B, H, W, C])


class LinearSchedule:
    """start + (end - start) min(step / steps, 1): their `linear(1.0, 0.1, 500000)`."""

    def __init__(self, start=1.0, end=0.1, steps=500_000):
        self.start, self.end, self.steps = float(start), float(end), int(steps)

    def __call__(self, step):
        return self.start + (self.end - self.start) * min(step / self.steps, 1.0)


class ScheduledNormalActionNoise(explorations.NormalActionNoise):
    """`NormalActionNoise` whose scale is `schedule(step)` at each step (the noise unclipped)."""

    def __init__(self, schedule, start_steps=2000, action_spec=None):
        super().__init__(schedule(0), start_steps, action_spec)
        self.schedule = schedule

    def explore(self, actions, tensordict, steps):
        self.scale = self.schedule(steps)
        return super().explore(actions, tensordict, steps)


class SharedTrunkEnsemble(models.Ensemble):
    """An `Ensemble` of critics after one `trunk` they share (features -> trunk -> each critic)."""

    def __init__(self, trunk, networks):
        super().__init__(networks)
        self.trunk = trunk

    def forward(self, features, action):
        return super().forward(self.trunk(features), action)


def trunk(in_size, feature_size):
    return nn.Sequential(nn.Linear(in_size, feature_size), nn.LayerNorm(feature_size), nn.Tanh())


def orthogonal_init(module):
    """Their code's init: orthogonal weights (gain sqrt(2) for the convs, ahead of ReLUs), zero biases."""
    if isinstance(module, (nn.Linear, nn.Conv2d)):
        nn.init.orthogonal_(module.weight, nn.init.calculate_gain("relu") if isinstance(module, nn.Conv2d) else 1.0)
        nn.init.zeros_(module.bias)


def default_model(observation_size, action_size, feature_size=50, sizes=(1024, 1024), orthogonal=True):
    """The pixel actor (encoder -> trunk -> MLP -> tanh head, reading "observation") and twin
    critics on the encoder's features (reading "features" and "action"); no normalizer. With
    `orthogonal`, `orthogonal_init`, else PyTorch's default init."""
    if not (isinstance(observation_size, tuple) and len(observation_size) == 3):
        raise models.ObservationSpecError(f"DrQv2 needs image observations (C, H, W), not of size {observation_size}")
    encoder = ImageEncoder(observation_size, drqv2_convs, offset=-0.5)
    torso = nn.Sequential(trunk(encoder.size, feature_size), models.MLP(feature_size, sizes, nn.ReLU))
    actor = models.DeterministicActor(models.Network(encoder, torso, models.DeterministicPolicyHead(sizes[-1],
                                                                                                     action_size)))
    critics = [models.Network(models.ObservationActionEncoder(None), models.MLP(feature_size + action_size, sizes,
                                                                                nn.ReLU), models.ValueHead(sizes[-1]))
               for _ in range(2)]
    critic_trunk = trunk(encoder.size, feature_size)
    if orthogonal:
        for network in (actor, critic_trunk, *critics):  # (the critics before the Ensemble stacks their weights)
            network.apply(orthogonal_init)
    critic = models.EnsembleValue(SharedTrunkEnsemble(critic_trunk, critics), in_keys=["features", "action"])
    return models.ActorCritic(actor, critic, None)


def feature_actor(actor):
    """The pixel actor's torso and head, on encoded observations ("features"), for the loss."""
    network = actor.module
    return models.DeterministicActor(nn.Sequential(network.torso, network.head), in_keys=["features"])


class DrQv2(ddpg.DDPG):
    """DDPG with DrQ-v2's augmentation, encoder, loss, n-step replay and scheduled exploration
    (the module docstring). `model`: a `default_model`-like builder (a pixel actor whose
    `module.encoder` is the encoder, critics on "features"); `loss(actor, critic)` gets the
    actor on features (`feature_actor`). `std_schedule(step)` gives sigma, `pad` the shift."""

    def __init__(self, model=None, replay=None, exploration=None, loss=None, actor_optimizer=None,
                 critic_optimizer=None, delay_steps=1, std_schedule=None, pad=4, **options):
        self.std_schedule = std_schedule or LinearSchedule(1.0, 0.1, 500_000)
        replay = replay if replay is not None else replays.FrameBuffer(
            frames=3, size=int(1e6), return_steps=3, batch_iterations=1, batch_size=256, discount_factor=0.99,
            steps_before_batches=2000, steps_between_batches=2)
        exploration = exploration if exploration is not None else ScheduledNormalActionNoise(self.std_schedule, 2000)
        loss = loss or losses.DrQv2Loss
        super().__init__(model=model or default_model, replay=replay, exploration=exploration,
                         loss=lambda actor, critic: loss(feature_actor(actor), critic),
                         actor_optimizer=actor_optimizer or optimizers.adam(1e-4),
                         critic_optimizer=critic_optimizer or optimizers.adam(1e-4), delay_steps=delay_steps, **options)
        self.pad = pad

    @property
    def encoder(self):
        return self.model.actor.module.encoder

    def _critic_parameters(self):
        return [*super()._critic_parameters(), *self.encoder.parameters()]  # the critic loss trains the encoder

    def update(self, batch, steps):
        self.loss.target_action_noise.fill_(self.std_schedule(steps))
        return super().update(batch, steps)

    def _critic_step(self, batch):
        """Encodes the shifted observations (with gradients) and next observations (without)."""
        batch.set("features", self.encoder(random_shift(batch.get("observation"), self.pad)))
        with torch.no_grad():
            batch.set(("next", "features"), self.encoder(random_shift(batch.get(("next", "observation")), self.pad)))
        return super()._critic_step(batch)

    def _actor_step(self, batch):
        batch.set("features", batch.get("features").detach())  # the encoder is the critic's to train
        return super()._actor_step(batch)
