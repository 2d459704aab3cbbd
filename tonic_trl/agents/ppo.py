"""PPO: A2C with the clipped-ratio actor loss, trained for many iterations per segment."""

import torch

from tonic_trl import devices, losses
from tonic_trl.agents.a2c import A2C, _stack, default_model  # noqa: F401 (PPO uses A2C's model)


class PPO(A2C):
    """Proximal Policy Optimization, https://arxiv.org/abs/1707.06347.

    What differs from A2C: the loss is ClippedRatioLoss (ratio clip 0.2), and each of the
    segment's 80 iterations takes an actor step then a critic step. The approximate KL is
    checked after each actor step; once it is above 0.015 the actor stops (that step is
    kept) and the critic goes on to 80.

    Reading that stop on the host waits for the device at every actor iteration. With
    `stop_on_device` (None, the default: on CUDA with a fused actor optimizer, see
    `devices.on_device`; on the CPU the host read is cheaper) no iteration reads it: every one
    evaluates the actor loss, and once stopped its step is skipped on the device (parameters
    and Adam state unchanged; True needs a fused actor optimizer, as the default Adam); the
    stopped iterations' metrics are dropped at the end of the update, one host read per
    segment. The learning is the same, at the cost of the evaluations after the stop.
    """

    def __init__(self, model=None, replay=None, loss=None, actor_optimizer=None, critic_optimizer=None,
                 stop_on_device=None, **options):
        super().__init__(model=model, replay=replay, loss=loss or losses.ClippedRatioLoss,
                         actor_optimizer=actor_optimizer, critic_optimizer=critic_optimizer, **options)
        self.stop_on_device = stop_on_device

    def _update_actor_critic(self):
        if devices.on_device(self.stop_on_device, self.device, self.actor_optimizer):
            return self._update_with_stop_on_device()
        actor, critic = [], []
        train_actor = True
        for batch in self.replay.get(*self.loss.in_keys):
            if train_actor:
                actor.append(self._actor_step(batch))
                train_actor = not actor[-1]["stop"]  # the one host read per iteration
            critic.append(self._critic_step(batch))
        return self._metrics(_stack("actor", actor), critic)

    def _update_with_stop_on_device(self):
        actor, critic, trained = [], [], []
        stopped = torch.zeros((), device=self.device)
        for batch in self.replay.get(*self.loss.in_keys):
            trained.append(stopped == 0)
            actor.append(self._actor_step(batch, skip=stopped))
            stopped = torch.maximum(stopped, actor[-1]["stop"])
            critic.append(self._critic_step(batch))
        kept = torch.stack(trained).nonzero()[:, 0]  # the segment's one host read: how many were trained
        return self._metrics({key: value[kept] for key, value in _stack("actor", actor).items()}, critic)

    @staticmethod
    def _metrics(actor, critic):
        return {**actor, "actor/iterations": len(actor["actor/loss"]),
                **_stack("critic", critic), "critic/iterations": len(critic)}
