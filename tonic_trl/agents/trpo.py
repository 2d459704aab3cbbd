"""TRPO: A2C with one natural-gradient actor step per segment."""

from tonic_trl import losses
from tonic_trl.agents.a2c import A2C, _stack, default_model  # noqa: F401 (TRPO uses A2C's model)


class TRPO(A2C):
    """Trust Region Policy Optimization, https://arxiv.org/abs/1502.05477.

    What differs from A2C: the actor takes one conjugate-gradient step on TRPOLoss with a
    KL limit of 0.01 and backtracking (losses.ConjugateGradient), instead of an Adam step;
    the critic still takes 80 steps. `actor_optimizer(params)` returns the ConjugateGradient,
    e.g. `lambda params: tonic_trl.losses.ConjugateGradient(params, constraint_threshold=0.02)`;
    `loss=lambda actor, critic: tonic_trl.losses.TRPOLoss(actor, critic, kl_reduction="sum")` sums
    the KL over action dims as Tonic's TensorFlow version did (the default averages, as its torch one).
    On CUDA the ConjugateGradient searches on the device (its `on_device` option).
    """

    def __init__(self, model=None, replay=None, loss=None, actor_optimizer=None, critic_optimizer=None,
                 **options):
        super().__init__(model=model, replay=replay, loss=loss or losses.TRPOLoss,
                         actor_optimizer=actor_optimizer or losses.ConjugateGradient,
                         critic_optimizer=critic_optimizer, **options)

    def _zero_advantage_skip(self, advantage):
        return False  # no read: the step's own test is Tonic's skip (all advantages 0: g = 0, no step)

    def _update_actor_critic(self):
        actor = self.actor_optimizer.step(self.loss, self.replay.get_full(*self.loss.in_keys))
        return {**_stack("actor", [actor]), **self._update_critic()}
