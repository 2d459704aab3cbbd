"""The agents' optimizers and the one gradient step they all take."""

import torch


def adam(lr):
    """The agents' default optimizer factory: parameters -> Adam(parameters, lr), fused."""
    return lambda parameters: torch.optim.Adam(parameters, lr=lr, fused=True)


def step(output, *optimizers):
    """One gradient step: back-propagates the sum of the loss_* entries of `output` (a loss's
    mapping or TensorDict) into the optimizers' parameters and steps each of them; returns
    the entries detached (the metrics to log)."""
    for optimizer in optimizers:
        optimizer.zero_grad(set_to_none=True)
    terms = [value for key, value in output.items() if key.startswith("loss_")]
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    total.backward()
    for optimizer in optimizers:
        optimizer.step()
    return {key: value.detach() for key, value in output.items()}
