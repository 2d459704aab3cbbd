"""The agents' optimizers and the one gradient step they all take.

`Adam` is the one trick here that relies on private torch APIs (`torch._fused_adam_`): it
stays because it measured 7.5% less CPU time per TD3 batch update than
`torch.optim.Adam(fused=True)` (benchmark/results/speed_offpolicy.md); tests/test_off_policy.py checks
that both give identical parameters."""

import torch
from torch.optim import optimizer as torch_optimizer


def adam(lr):
    """The agents' default optimizer factory: parameters -> Adam(parameters, lr)."""
    return lambda parameters: Adam(parameters, lr=lr)


class Adam(torch.optim.Adam):
    """`torch.optim.Adam(fused=True)` whose step calls the same fused Adam kernel directly on
    lists of its state cached after the first step, skipping Adam.step's per-call state
    lookups, device grouping and profiling wrapper. The results are identical; anything unusual (several parameter
    groups, a parameter without a gradient, amsgrad, a closure, step hooks, tensor
    hyperparameters) goes through Adam.step."""

    def __init__(self, params, lr=1e-3, **kwargs):
        super().__init__(params, lr=lr, fused=True, **kwargs)
        self._state_lists = None

    def load_state_dict(self, state_dict):
        super().load_state_dict(state_dict)
        self._state_lists = None  # new state tensors

    def _lean_path(self, closure):
        """The cached (params, exp_avgs, exp_avg_sqs, steps) when the lean step applies."""
        if (closure is not None or len(self.param_groups) > 1 or getattr(self, "grad_scale", None) is not None
                or self._optimizer_step_pre_hooks
                or self._optimizer_step_post_hooks or torch_optimizer._global_optimizer_pre_hooks
                or torch_optimizer._global_optimizer_post_hooks):
            return None
        group = self.param_groups[0]
        if group["amsgrad"] or any(isinstance(group[key], torch.Tensor) for key in ("lr", "betas", "eps")):
            return None
        params = group["params"]
        if self._state_lists is None or self._state_lists[0] is not params or len(self._state_lists[1]) != len(params):
            states = [self.state.get(parameter) for parameter in params]
            if not all(states):  # the first step creates the state
                return None
            self._state_lists = (params, *([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq", "step")))
        return self._state_lists

    @torch.no_grad()
    def step(self, closure=None):
        lists = self._lean_path(closure)
        grads = None if lists is None else [parameter.grad for parameter in lists[0]]
        if grads is None or any(grad is None for grad in grads):
            self._state_lists = None
            return _hooked(torch.optim.Adam.step)(self, closure)
        params, exp_avgs, exp_avg_sqs, steps = lists
        group = self.param_groups[0]
        beta1, beta2 = group["betas"]
        found_inf = getattr(self, "found_inf", None)  # 1: the kernel changes nothing (set by `step(skip=...)`)
        torch._foreach_add_(steps, 1)
        fused = torch._fused_adamw_ if group["decoupled_weight_decay"] else torch._fused_adam_
        fused(params, grads, exp_avgs, exp_avg_sqs, [], steps, lr=group["lr"], beta1=beta1, beta2=beta2,
              weight_decay=group["weight_decay"], eps=group["eps"], amsgrad=False, maximize=group["maximize"],
              grad_scale=None, found_inf=found_inf)
        if found_inf is not None:  # a skipped step is not counted, as in torch's fused Adam
            torch._foreach_sub_(steps, [found_inf] * len(steps))
        return None

    step.hooked = True  # keeps Optimizer.__init__ from wrapping it: the fallback above runs the hooks

    def zero_grad(self, set_to_none=True):
        if not set_to_none or len(self.param_groups) > 1:
            return super().zero_grad(set_to_none)
        for parameter in self.param_groups[0]["params"]:
            parameter.grad = None
        return None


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


def _hooked(step):
    """An optimizer's step with the step hooks and profiling wrapper that Optimizer gives it
    (torch.optim.Adam.step has them once a plain Adam was built)."""
    return step if getattr(step, "hooked", False) else torch.optim.Optimizer.profile_hook_step(step)
