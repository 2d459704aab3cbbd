"""DDPG (Lillicrap et al., 2015, https://arxiv.org/abs/1509.02971), as in Tonic."""

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn

from tonic_trl import explorations, losses, models, normalizers, optimizers, replays, seeding
from tonic_trl.agents.agent import Agent


def default_model(observation_size, action_size):
    normalizer = normalizers.MeanStd(shape=observation_size)
    return dict(actor=actor(observation_size, action_size, normalizer),
                critics=[critic(observation_size, action_size, normalizer)], normalizer=normalizer)


def actor(observation_size, action_size, normalizer, sizes=(256, 256)):
    return models.Network(models.ObservationEncoder(normalizer), models.MLP(observation_size, sizes, nn.ReLU),
                          models.DeterministicPolicyHead(sizes[-1], action_size))


def critic(observation_size, action_size, normalizer, head=models.ValueHead, sizes=(256, 256)):
    return models.Network(models.ObservationActionEncoder(normalizer),
                          models.MLP(observation_size + action_size, sizes, nn.ReLU), head(sizes[-1]))


class DeterministicPolicy(TensorDictModuleBase):
    """Writes "action" = actor(observation); the actor is held by reference. (A
    TensorDictModule does the same at about twice the cost per env step.)"""

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self, actor):
        super().__init__()
        object.__setattr__(self, "actor", actor)

    @torch.no_grad()
    def forward(self, tensordict):
        tensordict.set("action", self.actor(tensordict.get("observation")))
        return tensordict


class DDPG(Agent):
    """Deterministic actor, Q critic, target networks; Gaussian exploration noise.

    `model(observation_size, action_size)` returns the actor, the critics and the shared
    observation normalizer; `loss(actor, critics)` a `losses.DDPGLoss`-like module. Every
    `delay_steps`-th batch of an update phase (counted in the phase) also updates the
    actor and then the targets; DDPG does it every batch."""

    def __init__(self, model=None, replay=None, exploration=None, loss=None, actor_optimizer=None,
                 critic_optimizer=None, delay_steps=1):
        self.model = model or default_model
        self.replay = replay if replay is not None else replays.Buffer()
        self.exploration = exploration if exploration is not None else explorations.NormalActionNoise()
        self.loss_fn = loss or losses.DDPGLoss
        self.actor_optimizer_fn = actor_optimizer or optimizers.adam(1e-3)  # Tonic's Adam
        self.critic_optimizer_fn = critic_optimizer or optimizers.adam(1e-3)
        self.delay_steps = delay_steps

    def initialize(self, observation_spec, action_spec, seed=None):
        seed = 0 if seed is None else seed
        with torch.random.fork_rng(devices=[]):  # initial weights from the seed, global stream untouched
            torch.manual_seed(seeding.derive(seed, 0))
            model = self.model(observation_spec["observation"].shape[-1], action_spec.shape[-1])
            self.loss = self.loss_fn(model["actor"], model["critics"])
        self.normalizer = model.get("normalizer")
        self.actor_optimizer = self.actor_optimizer_fn(self._actor_parameters())
        self.critic_optimizer = self.critic_optimizer_fn(self.loss.qvalue_network.parameters())
        self.replay.initialize(seeding.derive(seed, 1))
        self.test_policy, self.policy = self._policies(action_spec.shape[-1], seed)

    def _actor_parameters(self):
        return list(self.loss.actor_network.parameters())

    def _policies(self, action_size, seed):
        """(test policy, training policy): the actor's action, and the exploration around it."""
        test_policy = DeterministicPolicy(self.loss.actor_network)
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
        phase = self.replay.phase()
        if self.normalizer is not None:  # fixed during the phase: each batch is a slice of this
            self.normalizer.cache(phase.get("observation"), phase.get(("next", "observation")))
        for index, batch in enumerate(phase.unbind(0)):
            infos = {"critic": self._step(self.critic_optimizer, self.loss.critic_loss(batch))}
            if (index + 1) % self.delay_steps == 0:
                infos["actor"] = self._step(self.actor_optimizer, self.loss.actor_loss(batch))
                self.loss.update_targets()
            for group, values in infos.items():
                for key, value in values.items():
                    metrics.setdefault(f"{group}/{key}", []).append(value)
        return metrics

    @staticmethod
    def _step(optimizer, loss_and_metrics):
        loss, metrics = loss_and_metrics
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return metrics

    def stateful(self):
        parts = {"loss": self.loss, "actor_optimizer": self.actor_optimizer,
                 "critic_optimizer": self.critic_optimizer, "replay": self.replay, "exploration": self.exploration}
        if self.normalizer is not None:
            parts["normalizer"] = self.normalizer
        return parts
