"""`compile=True`: the compiled loss evaluations give eager's losses on a fixed batch.

Each case builds the agent twice from the same seed, eager and compiled, and takes the same
gradient steps on the same batch (same global random stream: compiled code draws from eager's
generators): the losses and parameters after them agree within 1e-5. With an empty inductor
cache the three cost about 105 s on the shared 2-core host (TD3 59 s, most of it inductor's
first start, SAC 27 s, PPO 18 s); a warm cache (a rerun) takes a third of that.
"""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from tonic_trl import agents, replays

from helpers import one_thread  # noqa: F401 (fixture)

BATCH, OBSERVATION, ACTION = 32, 3, 2


def specs():
    return (Composite(observation=Unbounded((OBSERVATION,)), step_count=Unbounded((1,), dtype=torch.int64)),
            Bounded(-torch.ones(ACTION), torch.ones(ACTION), shape=(ACTION,)))


def transitions(generator, shape):
    randn = lambda *size: torch.randn(*shape, *size, generator=generator)  # noqa: E731
    return TensorDict({"observation": randn(OBSERVATION), "action": randn(ACTION).clamp(-1, 1),
                       "next": {"observation": randn(OBSERVATION), "reward": randn(1),
                                "discount": torch.full((*shape, 1), 0.99),
                                "terminated": torch.zeros(*shape, 1, dtype=torch.bool),
                                "truncated": torch.zeros(*shape, 1, dtype=torch.bool),
                                "done": torch.zeros(*shape, 1, dtype=torch.bool)}}, batch_size=shape)


def off_policy_losses(agent):
    """Two critic steps and two actor steps on one batch: their losses."""
    batch = transitions(torch.Generator().manual_seed(0), (BATCH,))
    torch.manual_seed(1)
    values = []
    for _ in range(2):
        values.append(agent._critic_step(batch.clone())["loss_qvalue"])
        values.append(agent._actor_step(batch.clone())["loss_actor"])
    return torch.stack(values)


def on_policy_losses(agent):
    """One PPO update (its iterations) on a fixed segment: the actor and critic losses."""
    batch = transitions(torch.Generator().manual_seed(0), (1, 20))
    metrics = agent.update(batch, 20)
    return torch.cat([metrics["actor/loss"], metrics["critic/loss"]])


CASES = {
    "TD3": (lambda compile: agents.TD3(compile=compile), off_policy_losses),
    "SAC": (lambda compile: agents.SAC(compile=compile), off_policy_losses),
    "PPO": (lambda compile: agents.PPO(replay=replays.Segment(size=20, batch_iterations=3), compile=compile),
            on_policy_losses),
}


def check_compiled_matches_eager(name):
    make, losses = CASES[name]
    results = {}
    for compile in (False, True):
        agent = make(compile)
        agent.initialize(*specs(), seed=0)
        results[compile] = (losses(agent), [parameter.detach().clone() for parameter in agent.model.parameters()])
    (eager, eager_parameters), (compiled, compiled_parameters) = results[False], results[True]
    assert eager.shape == compiled.shape and eager.numel() >= 4
    torch.testing.assert_close(compiled, eager, rtol=0, atol=1e-5)
    for after_eager, after_compiled in zip(eager_parameters, compiled_parameters):
        torch.testing.assert_close(after_compiled, after_eager, rtol=0, atol=1e-5)
    return agent


@pytest.mark.parametrize("name", CASES)
def test_compiled_matches_eager(name):
    agent = check_compiled_matches_eager(name)
    assert {"critic_loss", "actor_loss"} <= set(vars(agent.loss))


def test_eager_is_the_default():
    agent = agents.TD3()
    agent.initialize(*specs(), seed=0)
    assert agent.compile is False and "critic_loss" not in vars(agent.loss)
