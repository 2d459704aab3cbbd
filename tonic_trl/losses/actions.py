"""The action bounds and sizes a loss reads from a TorchRL action spec, a given (low, high),
or its actor's spec."""

import torch
from torchrl.data import Bounded, Composite


def action_spec_leaf(action_spec=None, actor=None, action_key="action"):
    """(the action's spec, the dims of the Composite holding it): from `action_spec`, else
    the actor's `spec` (TorchRL's `Actor(spec=...)`); (None, 0) where neither has one."""
    spec = action_spec if action_spec is not None else getattr(actor, "spec", None)
    if isinstance(spec, Composite):
        return (spec[action_key], spec.ndim) if action_key in spec.keys(True) else (None, 0)
    return spec, 0


def action_bounds(action_spec=None, bounds=None, actor=None, action_key="action"):
    """(low, high) of the actions: `bounds`, else `action_spec` (TorchRL's: a Bounded spec, or
    a Composite holding one at `action_key`), else the actor's `spec` where it is Bounded;
    None where none is given (Tonic's stack: [-1, 1])."""
    if bounds is not None and action_spec is not None:
        raise ValueError("give the action bounds as bounds or as action_spec, not both")
    if bounds is not None:
        low, high = bounds
        return low, high
    spec, _ = action_spec_leaf(action_spec, actor, action_key)
    if isinstance(spec, Bounded):
        return spec.space.low, spec.space.high
    if action_spec is not None:
        raise ValueError(f"action_spec must be a Bounded spec (or a Composite holding one at {action_key!r}), "
                         f"not {type(spec).__name__}")
    return None


def register_action_bounds(loss, bounds):
    """`loss.action_low` / `loss.action_high`: `bounds` (from `action_bounds`), else Tonic's [-1, 1].
    Tensors become buffers, so they move with the loss; they are not saved (they come from the spec)."""
    low, high = (-1.0, 1.0) if bounds is None else bounds
    for name, value in (("action_low", low), ("action_high", high)):
        if isinstance(value, torch.Tensor):
            loss.register_buffer(name, value.detach().clone().to(torch.float32), persistent=False)
        else:
            setattr(loss, name, float(value))


def action_size(action_spec=None, actor=None, action_key="action"):
    """The number of action entries per sample from the action's spec (see `action_spec_leaf`), or None."""
    spec, container_dims = action_spec_leaf(action_spec, actor, action_key)
    return None if spec is None else spec.shape[container_dims:].numel()
