"""Where an agent's tensors live: resolving a `device` argument, and the compiled update option.

Everything an agent builds (model, losses, normalizer, optimizer states, replay storage,
generators) lives on its device; the envs stay on the CPU and the collector moves their
outputs there (`Trainer`). Models are built on the CPU from the seed and then moved, so
the initial weights are the same on every device.
"""

import torch
from tensordict.nn import TensorDictModuleBase


class DeviceError(ValueError):
    """A device that does not exist or is not available here; the message says which."""


def resolve(device=None):
    """A `torch.device` from None (the CPU), 'auto' (CUDA when available), or any torch
    device string or object; refuses one that this machine does not have. A bare 'cuda'
    becomes 'cuda:<current>', so that device comparisons (the collector's) hold."""
    if device is None:
        return torch.device("cpu")
    if isinstance(device, str) and device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        raise DeviceError(f"unknown device {device!r}: use cpu, cuda, cuda:<index> or auto") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError(f"device {str(device)!r} asked for, but this machine has no CUDA device "
                              f"(torch {torch.__version__}): use --device cpu or auto")
        index = torch.cuda.current_device() if device.index is None else device.index
        if index >= torch.cuda.device_count():
            raise DeviceError(f"device {str(device)!r} asked for, but this machine has "
                              f"{torch.cuda.device_count()} CUDA device(s)")
        return torch.device("cuda", index)
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise DeviceError("device 'mps' asked for, but MPS is not available here")
    return device


def on_device(option, device, *optimizers):
    """Whether an agent takes one of its algorithm's decisions (PPO's KL stop, A2C's skip of
    a segment whose advantages are all 0, TRPO's line search) on the device instead of
    reading a value on the host: an explicit True/False wins; None means on the device
    exactly when `device` is CUDA (where each host read waits for the device; on the CPU a
    read is free and the device path only costs time) and every one of `optimizers`, whose
    steps it may skip, is a fused one (`optimizers.step(skip=)`)."""
    if option is not None:
        return bool(option)
    return torch.device(device).type == "cuda" and all(
        group.get("fused") for optimizer in optimizers for group in optimizer.param_groups)


def device_of(module, default="cpu"):
    """The device of a module's first parameter or buffer (`default` for one with neither)."""
    for tensor in (*module.parameters(), *module.buffers()):
        return tensor.device
    return torch.device(default)


def compiled(function, compile=True):
    """`torch.compile(function)` for an agent's `compile` option: True (torch.compile's
    default mode) or a torch.compile mode; "reduce-overhead" also captures CUDA graphs on
    CUDA (each step one graph launch), whose outputs the next call overwrites, so they are
    cloned. Random draws inside compiled code use eager's generators (inductor's
    `fallback_random`, a process-wide setting), so compiled and eager runs draw the same
    noise and their losses agree to float tolerance."""
    import torch._inductor.config
    torch._inductor.config.fallback_random = True  # only once compiling: compiled code draws eager's noise
    mode = None if compile is True else compile
    function = torch.compile(function, mode=mode)
    if mode not in ("reduce-overhead", "max-autotune"):
        return function
    return lambda *arguments: _cloned(function(*arguments))


def _cloned(output):
    return {key: value.clone() for key, value in output.items()}


class OnDevice(TensorDictModuleBase):
    """Runs `policy` (whose weights are on `device`) for an env on the CPU: the env's
    TensorDict goes to the device, the action comes back (a test episode, play). The
    collector does the same itself through its policy_device/env_device."""

    def __init__(self, policy, device, key="action"):
        super().__init__()
        self.policy, self.device, self.key = policy, torch.device(device), key
        self.in_keys, self.out_keys = list(policy.in_keys), [key]

    def forward(self, tensordict):
        if tensordict.device == self.device or (tensordict.device is None and self.device.type == "cpu"):
            return self.policy(tensordict)
        action = self.policy(tensordict.to(self.device)).get(self.key)
        tensordict.set(self.key, action.to(tensordict.device if tensordict.device is not None else "cpu"))
        return tensordict
