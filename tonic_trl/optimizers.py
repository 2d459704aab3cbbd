"""The agents' optimizers and the one gradient step they all take."""

import torch

from tonic_trl import fast


def adam(lr):
    """The agents' default optimizer factory: parameters -> Adam(parameters, lr), fused; with the
    fast layer, its lean step (`fast.adam.LeanAdam`, the same numbers)."""
    def build(parameters):
        if fast.uses("adam"):
            from tonic_trl.fast.adam import LeanAdam
            return LeanAdam(parameters, lr=lr)
        return Adam(parameters, lr=lr)
    return build


class Adam(torch.optim.Adam):
    """`torch.optim.Adam` with `fused=True` (one kernel for all parameters) by default."""

    def __init__(self, params, lr=1e-3, **kwargs):
        kwargs.setdefault("fused", True)
        super().__init__(params, lr=lr, **kwargs)


def step(output, *optimizers, max_grad_norm=None, skip=None):
    """One gradient step: back-propagates the sum of the loss_* entries of `output` (a loss's
    mapping or TensorDict) into the optimizers' parameters and steps each of them; returns
    the entries detached (the metrics to log). With `max_grad_norm`, the gradients of all
    those parameters are first scaled down to that total norm at most. With `skip`, a 0-d
    float tensor on the parameters' device, the step is undone where it is 1: parameters and
    optimizer state are left as they were, decided on the device without a host read."""
    for optimizer in optimizers:
        optimizer.zero_grad(set_to_none=True)
    terms = [value for key, value in output.items() if key.startswith("loss_")]
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    total.backward()
    if max_grad_norm is not None:
        torch.nn.utils.clip_grad_norm_([parameter for optimizer in optimizers for group in optimizer.param_groups
                                        for parameter in group["params"]], max_grad_norm, foreach=True)
    for optimizer in optimizers:
        if skip is None:
            optimizer.step()
        else:
            _step_unless(optimizer, skip)
    return {key: value.detach() for key, value in output.items()}


def _step_unless(optimizer, skip):
    """optimizer.step() with the fused kernels' found_inf flag (how AMP's GradScaler skips a
    step on inf gradients without a host read): where it is 1 the kernel returns at once and
    the step count is taken back. Only fused optimizers have it."""
    if not all(group.get("fused") for group in optimizer.param_groups):
        raise TypeError(f"a step skipped on the device needs a fused optimizer (tonic_trl.optimizers.Adam or "
                        f"torch.optim.Adam(fused=True)), not {type(optimizer).__name__} without fused=True")
    optimizer.found_inf = skip
    try:
        optimizer.step()
    finally:
        del optimizer.found_inf

