"""PPO: A2C with the clipped-ratio actor loss, trained for many iterations per segment."""

from tonic_trl import losses
from tonic_trl.agents.a2c import A2C, _stack, default_model  # noqa: F401 (PPO uses A2C's model)


class PPO(A2C):
    """Proximal Policy Optimization, https://arxiv.org/abs/1707.06347.

    What differs from A2C: the loss is ClippedRatioLoss (ratio clip 0.2), and each of the
    segment's 80 iterations takes an actor step then a critic step. The approximate KL is
    checked after each actor step; once it is above 0.015 the actor stops (that step is
    kept) and the critic goes on to 80.
    """

    def __init__(self, model=None, replay=None, loss=None, actor_optimizer=None, critic_optimizer=None,
                 **options):
        super().__init__(model=model, replay=replay, loss=loss or losses.ClippedRatioLoss,
                         actor_optimizer=actor_optimizer, critic_optimizer=critic_optimizer, **options)

    def _update_actor_critic(self):
        actor, critic = [], []
        train_actor = True
        for batch in self.replay.get(*self.loss.in_keys):
            if train_actor:
                actor.append(self._actor_step(batch))
                train_actor = not actor[-1]["stop"]  # the one host read per iteration
            critic.append(self._critic_step(batch))
        return {**_stack("actor", actor), "actor/iterations": len(actor),
                **_stack("critic", critic), "critic/iterations": len(critic)}
