"""A2C, the base of the on-policy agents (Tonic §1.3)."""

import torch
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import ValueOperator
from torchrl.envs.utils import ExplorationType

from tonic_trl import devices, losses, models, normalizers, optimizers, replays, seeding
from tonic_trl.agents.agent import Agent
from tonic_trl.agents.ddpg import build


def default_model(observation_size, action_size, discrete=False):
    """Tonic's on-policy actor-critic: MLP(64, 64, tanh) torsos, a state-independent Gaussian
    scale, and one MeanStd observation normalizer shared by actor and critic. With
    `discrete`, `action_size` actions and a categorical head instead of the Gaussian."""
    normalizer = normalizers.mean_std(observation_size)

    def network(head):
        torso = models.MLP(models.flat_size(observation_size), (64, 64), nn.Tanh)
        return models.Network(models.ObservationEncoder(normalizer), torso, head)

    actor = (models.CategoricalActor(network(models.CategoricalPolicyHead(64, action_size))) if discrete else
             models.GaussianActor(network(models.DetachedScaleGaussianPolicyHead(64, action_size))))
    return models.ActorCritic(
        actor=actor, critic=ValueOperator(network(models.ValueHead(64)), in_keys=["observation"]),
        observation_normalizer=normalizer)


def _stack(prefix, outputs):
    """Per-iteration metrics, stacked (the logger averages them over the epoch, as Tonic's
    one store per iteration did); a loss_* entry is logged as "loss"."""
    keys = outputs[0].keys()
    return {f"{prefix}/{'loss' if key.startswith('loss') else key}":
            torch.stack([output[key] for output in outputs]) for key in keys}


class A2C(Agent):
    """Advantage Actor Critic (aka Vanilla Policy Gradient), https://arxiv.org/abs/1602.01783.

    Each segment: one actor step on the full batch, then `batch_iterations` (80) critic steps.
    Overrides, as in Tonic: `model` is a `models.ActorCritic` (a ProbabilisticActor over a
    Gaussian, or a Categorical on a discrete spec, and a ValueOperator writing "state_value")
    or `model(observation_size, action_size)` builds one (on a discrete spec
    `model(observation_size, action_count, discrete=True)`); `loss(actor, critic)` returns a
    `losses.OnPolicyLoss`, whose `actor_loss` and `critic_loss` the agent steps;
    `actor_optimizer(params)` / `critic_optimizer(params)` return optimizers; `replay` is a Segment.
    `skip_on_device` (None: on CUDA with a fused actor optimizer, see `devices.on_device`)
    decides Tonic's skip of a segment whose advantages are all 0 on the device, by undoing
    its actor steps (`optimizers.step(skip=)`), instead of reading it on the host.
    """

    test_exploration = ExplorationType.RANDOM  # Tonic tests on-policy agents with sampled actions
    _actor_skip = False  # this segment's zero-advantage skip (`_zero_advantage_skip`)

    def __init__(self, model=None, replay=None, loss=None, actor_optimizer=None, critic_optimizer=None,
                 skip_on_device=None, **options):
        super().__init__(**options)
        self.skip_on_device = skip_on_device
        self.model = model or default_model
        self.replay = replay or replays.Segment()
        self.loss_fn = loss or losses.StochasticPolicyGradientLoss
        self.actor_optimizer_fn = actor_optimizer or optimizers.adam(3e-4)
        self.critic_optimizer_fn = critic_optimizer or optimizers.adam(1e-3)

    @property
    def steps_between_updates(self):
        return self.replay.size

    def initialize(self, observation_spec, action_spec, seed=None):
        seed = 0 if seed is None else seed
        discrete = isinstance(action_spec, Categorical)
        options = {"discrete": True} if discrete else {}  # default_model picks its head from the spec
        with self.building(seeding.derive(seed, 0)):  # the initial weights depend on the seed only
            self.model = build(self.model, models.observation_size(observation_spec),
                               action_spec.space.n if discrete else action_spec.shape[-1], **options)
            self.loss = self.loss_fn(self.model.actor, self.model.critic)
        self.place(self.model, self.loss)
        self.compile_calls(self.loss, "critic_loss", "actor_loss")
        actor = self.model.actor
        own = isinstance(actor, models.SamplingActor)  # which acts through samplers with their own generators
        self.policy = actor.acting(seeding.derive(seed, 1)) if own else actor
        self.test_policy = actor.acting(seeding.derive(seed, 2)) if own else actor
        self.replay.initialize(seeding.derive(seed, 3), self.device)
        self.actor_optimizer = self.actor_optimizer_fn(self.model.actor.parameters())
        self.critic_optimizer = self.critic_optimizer_fn(self.model.critic.parameters())

    def update(self, batch, steps):
        normalizer = self.model.observation_normalizer
        if normalizer is not None:
            normalizer.record(batch.get("observation"))  # the acted-on observations
        with torch.no_grad():  # the networks and normalizer as they were during collection
            self.loss.record_old_policy(batch)
            values, next_values = self.loss.values(batch), self.loss.values(batch.get("next"))
        self.replay.store(batch)
        self.replay.compute_returns(values, next_values)
        self._actor_skip = self._zero_advantage_skip(batch.get("advantage"))
        metrics = self._update_actor_critic()
        if normalizer is not None:
            normalizer.update()  # after all gradient steps, so the first segment uses the identity
        return metrics

    def _update_actor_critic(self):
        actor = self._actor_step(self.replay.get_full(*self.loss.in_keys))
        return {**_stack("actor", [actor]), **self._update_critic()}

    def _update_critic(self):
        critic = [self._critic_step(batch) for batch in self.replay.get(*self.loss.in_keys)]
        return {**_stack("critic", critic), "critic/iterations": len(critic)}

    def _zero_advantage_skip(self, advantage):
        """Tonic skips the actor's steps when every advantage is 0 (an Adam step is not a
        no-op then): True or False read on the host, or with `skip_on_device` a 0-d flag
        that the actor's steps apply on the device."""
        zero = ~advantage.any()
        if devices.on_device(self.skip_on_device, self.device, self.actor_optimizer):
            return zero.float()
        return bool(zero)

    def _actor_step(self, batch, skip=None):
        """A gradient step of the actor (undone on the device where `skip` or the segment's
        skip flag is 1, see `optimizers.step`); in a skipped segment whose skip was read on
        the host, just its loss's metrics."""
        if self._actor_skip is True:
            with torch.no_grad():
                return self.loss.actor_loss(batch)
        if self._actor_skip is not False:  # the flag on the device
            skip = self._actor_skip if skip is None else torch.maximum(skip, self._actor_skip)
        return optimizers.step(self.loss.actor_loss(batch), self.actor_optimizer, skip=skip)

    def _critic_step(self, batch):
        return optimizers.step(self.loss.critic_loss(batch), self.critic_optimizer)

    def stateful(self):
        return {"model": self.model, "actor_optimizer": self.actor_optimizer,
                "critic_optimizer": self.critic_optimizer, "policy": self.policy,
                "test_policy": self.test_policy, "replay": self.replay}
