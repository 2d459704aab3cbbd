"""`LeanCollector`: TorchRL's synchronous `Collector` with a lean per-step loop (the trainer's
collector with the fast layer on, `fast.lean(Collector)`).

On the path the trainer uses (policy and env on one device, no replay buffer, no
trajectory ids, no random frames, no compiled policy, no interruptor), `rollout` runs
the same steps as TorchRL's: the policy on the carrier, `env.step_and_maybe_reset`, the
step kept, the next root as the new carrier, then one stack into the collector's
preallocated batch (entry by entry, `stack_into`, where the steps' layout allows). It
leaves out the per-step checks of the cases that are off, and runs the steps under
`torch.inference_mode()` instead of `no_grad` (torch ops on small tensors cost less there;
the batch is stacked outside it, so the batch holds normal tensors).
A policy with a `rollout_call()` (the trainer's check around the agent's policy)
gives a function equivalent to calling it for this rollout, which skips nn.Module's call
machinery on the acting path (`fast.calls`); any other policy is called as a module.
Python's cyclic garbage collector is paused during the steps: the collector keeps every
step's TensorDicts alive until the stack, so the collections it triggers rescan them (and
every few batches the whole heap) without finding garbage; a rollout leaves no cycles, and
the garbage collector's previous state is restored after it.
Every other configuration runs TorchRL's own `rollout`. tests/test_collectors.py checks the
batches against TorchRL's `Collector`; what it gains: benchmark/results/speed_ppo.md.
"""

import gc

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import set_exploration_type


class LeanCollector(Collector):
    """A `torchrl.collectors.Collector` whose `rollout` is lean on the simple path (see the
    module docstring); the batches are the same."""

    def _lean(self):
        return (self.replay_buffer is None and not self.reset_at_each_iter and self.pre_collect_hook is None
                and not self._cast_to_policy_device and not self._cast_to_env_device
                and not self.compiled_policy and not self.cudagraphed_policy and not self.track_traj_ids
                and self.interruptor is None and not self.init_random_frames and not self._compact_next_keys
                and self.storing_device is None and self._use_buffers)

    @torch.no_grad()
    def rollout(self):
        if not self._lean():
            return super().rollout()
        policy, step_and_maybe_reset = self._wrapped_policy, self.env.step_and_maybe_reset
        lean_policy = getattr(policy, "rollout_call", None)  # an equivalent function for this rollout
        if lean_policy is not None:
            policy = lean_policy()
        output_keys, clear_device = self._policy_output_keys, self._carrier_has_no_device
        carrier, steps = self._carrier, []
        collecting = gc.isenabled()
        gc.disable()
        try:
            with set_exploration_type(self.exploration_type), torch.inference_mode():
                for _ in range(self.frames_per_batch):
                    output = policy(carrier)
                    if output is not carrier:
                        carrier.update(output, keys_to_update=output_keys)
                    output, following = step_and_maybe_reset(carrier)
                    if output is not carrier:
                        next_tensordict = output.get("next")
                        if clear_device:
                            next_tensordict.clear_device_()
                        carrier.set("next", next_tensordict)
                    steps.append(carrier)
                    carrier = following
                    if clear_device:
                        carrier.clear_device_()
        finally:
            self._carrier = carrier
            if collecting:
                gc.enable()
        batch = self._final_rollout
        if not stack_into(steps, batch.ndim - 1, batch):
            try:
                torch.stack(steps, batch.ndim - 1, out=batch)
            except RuntimeError:
                with batch.unlock_():
                    torch.stack(steps, batch.ndim - 1, out=batch)
        return self._maybe_set_truncated(batch)


def stack_into(tensordicts, dim, out):
    """torch.stack(tensordicts, dim, out=out), one torch.stack per entry of `out`, for plain
    TensorDicts that all hold their keys in one order, the keys of `out` (checked at every
    level; TensorDict's own stack spends more on its per-step key checks than on the copies).
    Returns False, possibly after writing some entries, where that does not hold: the caller
    then runs torch.stack, which writes them all."""
    keys = tuple(tensordicts[0].keys()) if tensordicts else ()
    if not keys or set(keys) != set(out.keys()):
        return False
    for tensordict in tensordicts:
        if type(tensordict) is not TensorDict or tuple(tensordict.keys()) != keys:
            return False
    for key, values in zip(keys, zip(*[tensordict.values() for tensordict in tensordicts])):
        target = out.get(key)
        if type(target) is TensorDict:
            if not stack_into(values, dim, target):
                return False
        elif isinstance(target, torch.Tensor) and all(isinstance(value, torch.Tensor) for value in values):
            torch.stack(values, dim, out=target)
        else:
            return False
    return True


LEAN = {Collector: LeanCollector}
