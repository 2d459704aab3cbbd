"""Optimizers for the update loops, where a step's bookkeeping shows in the timings."""

import torch
from torch.optim.adam import adam as functional_adam


def adam(lr):
    """The agents' default optimizer factory: parameters -> Adam(parameters, lr)."""
    return lambda parameters: Adam(parameters, lr=lr)


class Adam(torch.optim.Adam):
    """`torch.optim.Adam(fused=True)` whose step calls the same fused Adam kernel on lists
    of its state cached after the first step, skipping Adam.step's per-call state lookups,
    grouping and profiling hooks (about 4% of a TD3 update at batch 256 on one CPU thread).
    The results are identical; anything unusual (several parameter groups, a parameter
    without a gradient, amsgrad, a closure, step hooks) goes through Adam.step."""

    def __init__(self, params, lr=1e-3, **kwargs):
        super().__init__(params, lr=lr, fused=True, **kwargs)
        self._state_lists = None

    def load_state_dict(self, state_dict):
        super().load_state_dict(state_dict)
        self._state_lists = None  # new state tensors

    @torch.no_grad()
    def step(self, closure=None):
        group = self.param_groups[0]
        params = group["params"]
        grads = [parameter.grad for parameter in params]
        if (closure is not None or len(self.param_groups) > 1 or group["amsgrad"] or self._optimizer_step_pre_hooks
                or self._optimizer_step_post_hooks or any(grad is None for grad in grads)):
            self._state_lists = None
            return super().step(closure)
        if self._state_lists is None or len(self._state_lists[0]) != len(params):
            states = [self.state.get(parameter) for parameter in params]
            if not all(states):  # the first step creates the state
                return super().step()
            self._state_lists = tuple([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq", "step"))
        exp_avgs, exp_avg_sqs, steps = self._state_lists
        beta1, beta2 = group["betas"]
        functional_adam(params, grads, exp_avgs, exp_avg_sqs, [], steps, fused=True, amsgrad=False, has_complex=False,
                        beta1=beta1, beta2=beta2, lr=group["lr"], weight_decay=group["weight_decay"], eps=group["eps"],
                        maximize=group["maximize"], decoupled_weight_decay=group["decoupled_weight_decay"])
        return None
