"""The fast layer's scope of one agent update: the loss evaluates its networks through
their flattened modules (`fast.calls.flattened`), built at each network's first use in the
update, with the same torch calls as the loss's own `evaluate`.

The Trainer opens it around every `agent.update`; an agent's own code knows nothing of it.
A compiled agent (`compile=`) is left alone: its loss has no module calls to skip, and a
new scope would retrace it. tests/test_direct.py checks that a loss gives the same values
and gradients in the scope and outside.
"""

import contextlib

from tensordict.nn import TensorDictModule

from tonic_trl import fast
from tonic_trl.fast.calls import flattened
from tonic_trl.losses.common import ActorCriticLoss
from tonic_trl.losses.reading import evaluate, stacked
from tonic_trl.models.policies import DeterministicActor

_CALLS_ITS_MODULE = (TensorDictModule.forward, DeterministicActor.forward)


def calls_its_module(network):
    """Whether calling the TensorDict module `network` only calls its module on its in_keys'
    entries, in order, and writes its output under its one out_key (TensorDictModule's forward
    without keyword inputs or a method)."""
    return (isinstance(network, TensorDictModule) and type(network).forward in _CALLS_ITS_MODULE
            and network._kwargs is None and network.method is None and not network.method_kwargs
            and len(network.out_keys) == 1)


class Evaluation:
    """`loss.evaluate` within the scope: per network object, its flattened module called on the
    entries, where the network only calls its module or is a stacked critic (which `evaluate`
    calls on its module); the loss's `evaluate` otherwise."""

    def __init__(self):
        self.calls = {}

    def __call__(self, network, tensordict, out_key, replaced_key=None, replaced=None):
        known = self.calls.get(id(network))
        if known is None or known[0] is not network:
            call = flattened(network.module) if calls_its_module(network) or stacked(network) else None
            known = self.calls[id(network)] = (network, tuple(network.in_keys), call)
        _, in_keys, call = known
        if call is None:
            return evaluate(network, tensordict, out_key, replaced_key, replaced)
        arguments = [replaced if key == replaced_key else tensordict.get(key) for key in in_keys]
        try:
            return call(*arguments)
        except Exception:  # a missing entry fails in the network: the loss's own message instead
            if any(argument is None for argument in arguments):
                return evaluate(network, tensordict, out_key, replaced_key, replaced)
            raise


@contextlib.contextmanager
def scope(agent):
    """One update of `agent` (see the module docstring); nothing where the layer's calls are
    off, the agent is compiled or has no `ActorCriticLoss` as `loss`."""
    loss = getattr(agent, "loss", None)
    if (not fast.uses("calls") or getattr(agent, "compile", False) or not isinstance(loss, ActorCriticLoss)
            or "evaluate" in vars(loss)):
        yield
        return
    loss.__dict__["evaluate"] = Evaluation()  # shadows the method for this update
    try:
        yield
    finally:
        loss.__dict__.pop("evaluate", None)
