"""DDPG (Lillicrap et al., 2015, https://arxiv.org/abs/1509.02971), as in Tonic: the base of
the off-policy agents (TD3, D4PG, TD4, SAC, MPO)."""

import functools

import torch
from torch import nn

from tonic_trl import explorations, losses, models, normalizers, optimizers, replays, seeding
from tonic_trl.agents.agent import Agent, continuous_action_size


def default_model(observation_size, action_size):
    normalizer = normalizers.mean_std(observation_size)
    return models.ActorCritic(actor(observation_size, action_size, normalizer),
                              critics(observation_size, action_size, normalizer), normalizer)


def actor(observation_size, action_size, normalizer, sizes=(256, 256)):
    """The deterministic actor: observation -> MLP (ReLU) -> tanh(Linear), writes "action"."""
    encoder = models.ObservationEncoder(normalizer, models.observation_keys(observation_size))
    return models.DeterministicActor(models.Network(
        encoder, models.MLP(models.flat_size(observation_size), sizes, nn.ReLU),
        models.DeterministicPolicyHead(sizes[-1], action_size)))


def critics(observation_size, action_size, normalizer, number=1, head=models.ValueHead, sizes=(256, 256)):
    """`number` critics (observation, action) -> MLP (ReLU) -> head, each with its own initial
    weights, evaluated as one `models.Ensemble` ([number, *batch, out]) in a `models.EnsembleValue`."""
    keys, in_size = models.observation_keys(observation_size), models.flat_size(observation_size) + action_size
    networks = [models.Network(models.ObservationActionEncoder(normalizer, keys),
                               models.MLP(in_size, sizes, nn.ReLU), head(sizes[-1]))
                for _ in range(number)]
    return models.EnsembleValue(models.Ensemble(networks), in_keys=["observation", "action"])


def build(model, observation_size, action_size, **options):
    """An agent's model: an `ActorCritic` given as such, or built by `model(obs_size, action_size, **options)`."""
    model = model if isinstance(model, nn.Module) else model(observation_size, action_size, **options)
    if not isinstance(model, models.ActorCritic):
        raise TypeError(f"model must be a models.ActorCritic or build one, not {type(model).__name__}")
    return model


class DDPG(Agent):
    """Deterministic actor, Q critic, target networks; Gaussian exploration noise.

    `model`: a `models.ActorCritic` of TorchRL modules (the actor writes "action", the
    critics read ("observation", "action")), or `model(observation_size, action_size)`
    building one; `loss(actor, critic)` a `losses.DDPGLoss`-like module. Every
    `delay_steps`-th batch of an update phase (counted in the phase) also updates the
    actor and then the targets; DDPG does it every batch."""

    def __init__(self, model=None, replay=None, exploration=None, loss=None, actor_optimizer=None,
                 critic_optimizer=None, delay_steps=1, **options):
        super().__init__(**options)
        self.model = model or default_model
        self.replay = replay if replay is not None else replays.Buffer()
        self.exploration = exploration if exploration is not None else explorations.NormalActionNoise()
        self.loss_fn = loss or losses.DDPGLoss
        self.actor_optimizer_fn = actor_optimizer or optimizers.adam(1e-3)  # Tonic's Adam
        self.critic_optimizer_fn = critic_optimizer or optimizers.adam(1e-3)
        self.delay_steps = delay_steps

    def initialize(self, observation_spec, action_spec, seed=None):
        seed = 0 if seed is None else seed
        action_size = self.action_size_of(action_spec)
        with self.building(seeding.derive(seed, 0)):
            self.model = build(self.model, models.observation_size(observation_spec), action_size)
            self.loss = self.loss_fn(self.model.actor, self.model.critic)
        if hasattr(self.loss, "writes_priority"):  # TD errors only for a replay that reads them
            self.loss.writes_priority = getattr(self.replay, "prioritized", True)
        self.place(self.model, self.loss)
        self.compile_calls(self.loss, "critic_loss", "actor_loss")
        self.normalizer = self.model.observation_normalizer
        self.actor_optimizer = self.actor_optimizer_fn(self._actor_parameters())
        self.critic_optimizer = self.critic_optimizer_fn(self._critic_parameters())
        self.replay.initialize(seeding.derive(seed, 1), self.device)
        self.test_policy, self.policy = self._policies(action_size, seed)

    def action_size_of(self, action_spec):
        """The model's action size; refuses a spec the agent cannot act on (here: discrete)."""
        return continuous_action_size(self, action_spec)

    def _actor_parameters(self):
        return list(self.loss.actor_network.parameters())

    def _critic_parameters(self):
        return list(self.loss.qvalue_network.parameters())

    def _policies(self, action_size, seed):
        """(test policy, training policy): the actor, and the exploration around it."""
        test_policy = self.model.actor
        return test_policy, self.exploration.initialize(test_policy, action_size, seeding.derive(seed, 2))

    def update(self, batch, steps):
        self.replay.extend(batch)
        if self.normalizer is not None:
            self.normalizer.record(batch.get("observation"))
        metrics = {}
        for counter in self.replay.phases(steps, batch):
            for key, values in self._update_phase().items():
                metrics.setdefault(key, []).extend(values)
            if self.normalizer is not None:
                self.normalizer.update()
        self.exploration.steps = steps
        return {key: torch.stack(values) for key, values in metrics.items()}

    def _update_phase(self):
        """One Tonic update phase: metrics as lists of 0-d tensors (no host sync here)."""
        metrics = {}
        for index, batch in enumerate(self.replay.batches()):
            infos = {"critic": self._critic_step(batch)}
            self.replay.update_priority(batch)  # the critic loss wrote the TD errors
            if (index + 1) % self.delay_steps == 0:
                infos["actor"] = self._actor_step(batch)
                self.loss.update_targets()
            for group, values in infos.items():
                for key, value in values.items():
                    metrics.setdefault(_metric_name(group, key), []).append(value)
        return metrics

    def _critic_step(self, batch):
        return optimizers.step(self.loss.critic_loss(batch), self.critic_optimizer)

    def _actor_step(self, batch):
        return optimizers.step(self.loss.actor_loss(batch), self.actor_optimizer)

    def stateful(self):
        parts = {"model": self.model, "loss": self.loss, "actor_optimizer": self.actor_optimizer,
                 "critic_optimizer": self.critic_optimizer, "replay": self.replay, "exploration": self.exploration}
        if self.test_policy is not self.model.actor:
            parts["policy"] = self.test_policy
        return parts


_MAIN = {"critic": "qvalue", "actor": "actor"}  # the loss_* entry logged as each group's "loss"


@functools.lru_cache(maxsize=None)
def _metric_name(group, key):
    return f"{group}/{'loss' if key == f'loss_{_MAIN[group]}' else key}"
