"""TD4 (Pardo, 2020, https://arxiv.org/abs/2011.07537): TD3 with D4PG's categorical
critics and 5-step returns. Tonic has it in TensorFlow only; this follows that code."""

from tonic_trl import losses, normalizers, replays
from tonic_trl.agents import d4pg, ddpg, td3


def default_model(observation_size, action_size):
    normalizer = normalizers.MeanStd(shape=observation_size)
    return dict(actor=ddpg.actor(observation_size, action_size, normalizer),
                critics=[ddpg.critic(observation_size, action_size, normalizer, d4pg.critic_head)
                         for _ in range(2)], normalizer=normalizer)


def default_loss(actor, critics):
    return losses.TD4Loss(actor, critics, support=critics[0].head.support)


class TD4(td3.TD3):
    """Per sample, the target distribution of the target critic with the lower mean trains
    both critics; the actor maximizes critic 1's mean; delay 2 as TD3."""

    def __init__(self, model=None, replay=None, exploration=None, loss=None, actor_optimizer=None,
                 critic_optimizer=None, delay_steps=2):
        replay = replays.Buffer(return_steps=5) if replay is None else replay  # 5-step returns
        super().__init__(model=model or default_model, replay=replay,
                         exploration=exploration, loss=loss or default_loss, actor_optimizer=actor_optimizer,
                         critic_optimizer=critic_optimizer, delay_steps=delay_steps)
