"""The lean Adam step: `torch.optim.Adam(fused=True)`'s kernel called directly.

`LeanAdam` calls the fused Adam kernel (`torch._fused_adam_`, private) on lists of its state
cached after the first step, skipping Adam.step's per-call state lookups, device grouping
and profiling wrapper; its zero_grad sets the gradients to None without Optimizer's
bookkeeping. The numbers are identical (tests/test_off_policy.py). Anything unusual
(several parameter groups, a parameter without a gradient, amsgrad, a closure, step hooks,
tensor hyperparameters, a grad scaler) goes through Adam.step.
"""

import torch
from torch.optim import optimizer as torch_optimizer

from tonic_trl.optimizers import Adam


class LeanAdam(Adam):
    """`optimizers.Adam` (fused) with the lean step of the module docstring."""

    def __init__(self, params, lr=1e-3, **kwargs):
        super().__init__(params, lr=lr, **kwargs)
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
        if (not group["fused"] or group["amsgrad"]
                or any(isinstance(group[key], torch.Tensor) for key in ("lr", "betas", "eps"))):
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


def _hooked(step):
    """An optimizer's step with the step hooks and profiling wrapper that Optimizer gives it
    (torch.optim.Adam.step has them once a plain Adam was built)."""
    return step if getattr(step, "hooked", False) else torch.optim.Optimizer.profile_hook_step(step)
