"""The fast env step: `LeanTonicEnv` and `LeanTransformedEnv`, the readable `TonicEnv` and
`TonicTransformedEnv` with a cheaper step and the same outputs.

- `LeanTonicEnv` builds its TensorDicts with `TensorDict._new_unsafe`, which skips the
  per-entry validation (the entries are tensors of the env's batch by construction).
- `LeanTransformedEnv`, over a `TonicEnv` (which always writes all its entries), runs
  `step` and `step_and_maybe_reset` as TorchRL's `TransformedEnv` does (the inverse calls in
  reverse order, the base step, the step calls, the next root as `step_mdp` gives it, a reset
  through `maybe_reset` where a worker is done) without EnvBase's generic completion and
  checks, on the transforms read once, and on the root's plain dict; tonic_trl's own
  transforms run cheaper equivalents of their step: `ActionRescale`'s clip and affine map in
  two torch calls, `Timeouts`' count and limit checks in numpy on the tensors' memory, which
  skip the flags' arithmetic on the usual step (no limit, no truncation: no flag changes).
  Where the action goes straight to the numpy core, the core's own flag arrays serve those
  checks and the test for a reset, without reading the flags' tensors back.
  Any other transform is called as TorchRL calls it; over any other base env, or for a root
  with partial steps ("_step") or preset outputs ("next"), every call is TorchRL's own.
Resets are TorchRL's own. `tests/test_env_identity.py` checks the outputs against the
readable classes, step by step.
"""

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, Transform

from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.transforms import ActionRescale, TimeFeature, Timeouts
from tonic_trl.envs.wrap import TonicTransformedEnv

_NOT_CARRIED = ("next", "reward")  # (what step_mdp leaves out of the next root)


class LeanTonicEnv(TonicEnv):
    """`TonicEnv` whose TensorDicts skip the per-entry validation."""

    def _tensordict(self, entries):
        return TensorDict._new_unsafe(entries, batch_size=self._shape)


def _root(tensordict):
    """The {key: value} dict of a plain TensorDict's root (do not modify it)."""
    return tensordict._tensordict if type(tensordict) is TensorDict else dict(tensordict.items())


def _set(tensordict, key, value):
    """tensordict.set(key, value) for a `value` of the tensordict's batch and device by
    construction, without the checks of `set`."""
    if type(tensordict) is TensorDict and not tensordict.is_locked:
        tensordict._set_str(key, value, validated=True, inplace=False)
    else:
        tensordict.set(key, value)


def _numpy(tensor):
    """The numpy view of a CPU tensor that needs no grad, else None."""
    try:
        return tensor.numpy()
    except (RuntimeError, TypeError):
        return None


def _any(flags):
    """flags.any(), in numpy for a CPU tensor (count_nonzero is numpy's cheapest test)."""
    return bool(np.count_nonzero(flags.numpy())) if flags.is_cpu else bool(flags.any())


class _Rescale:
    """`ActionRescale`'s inverse call: clip to [-1, 1], then `clipped * scale + loc` (ActionScaling's
    formula); on unit bounds `clipped + loc`, which equals it bit for bit (x * 1 is x) in one call.
    `array` runs the same float operations in numpy, on a CPU action that needs no grad."""

    def __init__(self, transform):
        scaling = transform[0]  # (its bounds are read with the env's specs, which _Parts reads first)
        self.key, self.loc, self.scale = transform.action_key, scaling.loc, scaling.scale
        self.unit = bool((self.scale == 1).all())
        self.loc_array, self.scale_array = _numpy(self.loc), _numpy(self.scale)

    def array(self, action):
        """The env's action as a numpy array, or None where `action` has no numpy view."""
        array = _numpy(action)
        if array is None or self.loc_array is None:
            return None
        array = np.minimum(np.maximum(array, -1.0), 1.0)
        return array + self.loc_array if self.unit else array * self.scale_array + self.loc_array

    def __call__(self, tensordict):
        action = _root(tensordict)[self.key].clamp(-1.0, 1.0)
        if self.unit:
            action = action + self.loc
        else:
            scale, loc = self.scale, self.loc
            if scale.device != action.device:
                scale, loc = scale.to(action.device), loc.to(action.device)
            action = action * scale + loc
        _set(tensordict, self.key, action)
        return tensordict


class _Count:
    """`Timeouts`' step call, in numpy on CPU tensors; the flags change only where a count reaches
    the limit or the env truncated (then the readable formula runs and sets new flag tensors).
    `truncated`: the core's numpy flags behind next_tensordict's, where the caller has them."""

    def __init__(self, transform):
        self.transform = transform
        self.last, self.last_array = None, None  # the counts written last, and their numpy view

    def __call__(self, tensordict, next_tensordict, truncated=None):
        transform = self.transform
        count = _root(tensordict)["step_count"]
        array = self.last_array if count is self.last else _numpy(count)
        if array is None:
            return transform._step(tensordict, next_tensordict)
        array = array + 1
        count = torch.from_numpy(array)
        _set(next_tensordict, "step_count", count)
        transform.__dict__["_last"] = self.last = count  # (without nn.Module's __setattr__)
        self.last_array = array
        limit = transform.max_steps
        if limit is None:
            return next_tensordict
        if truncated is None:
            truncated = _numpy(_root(next_tensordict)["truncated"])
        if truncated is not None:
            if array.size == 1:  # one env: Python scalars (a numpy reduction costs more)
                usual = array.item() < limit and not truncated.item()
            else:
                usual = not (np.count_nonzero(array >= limit) or np.count_nonzero(truncated))
            if usual:
                return next_tensordict
        timeout = count >= limit
        terminated = next_tensordict.get("terminated")
        if transform.terminal:
            terminated = terminated | timeout
        truncated = (next_tensordict.get("truncated") | timeout) & ~terminated
        next_tensordict.set("terminated", terminated)
        next_tensordict.set("truncated", truncated)
        next_tensordict.set("done", terminated | truncated)
        return next_tensordict


def _inverse_call(transform):
    """The inverse call of one transform, or None where it does nothing."""
    if type(transform) is ActionRescale and transform[0].initialized:
        return _Rescale(transform)
    if not transform.in_keys_inv and type(transform)._inv_call is Transform._inv_call:
        return None  # (e.g. Timeouts')
    return transform._inv_call


def _step_call(transform):
    """The step call of one transform, or None where it does nothing."""
    if type(transform) is Timeouts:
        return _Count(transform)
    if type(transform) is ActionRescale:
        return None  # (its parts have no in_keys: nothing on the way out)
    return transform._step


def _written(transform):
    """The keys a transform's inverse call writes (those of the transforms of a Compose)."""
    if isinstance(transform, Compose):
        return [key for part in transform for key in _written(part)]
    return [*transform.in_keys_inv, *transform.out_keys_inv]


class _Parts:
    """What the lean step reads, once: the base env, the inverse calls in TorchRL's (reverse)
    order, the step calls, the batch size, the keys of a root, the keys the inverse calls write."""

    def __init__(self, env):
        self.base, self.batch_size = env.base_env, env.batch_size
        env.full_action_spec  # noqa: B018  (computes the specs, with which ActionScaling reads its bounds)
        transform = env.transform
        transforms = tuple(transform) if isinstance(transform, Compose) else (transform,)
        self.keys = tuple(env.observation_spec.keys()) + tuple(env.full_done_spec.keys())
        self.written = tuple({key for t in transforms for key in _written(t)})
        self.inverse = tuple(filter(None, map(_inverse_call, reversed(transforms))))
        self.outward = tuple(filter(None, map(_step_call, transforms)))
        self.usable = all(isinstance(key, str) for key in self.written)
        # Where the one inverse call is ActionRescale's and no transform reads the env's action
        # (tonic_trl's own only), the action goes to the numpy core without a tensor of it.
        ours = all(type(t) in (Timeouts, ActionRescale, TimeFeature) for t in transforms)
        self.rescale = self.inverse[0] if ours and len(self.inverse) == 1 else None


class LeanTransformedEnv(TonicTransformedEnv):
    """`TonicTransformedEnv` with the lean step over a `TonicEnv` (see the module docstring)."""

    def _parts(self):
        """The lean step's `_Parts` over a TonicEnv, else None (read once: TransformedEnv's
        `transform`, `base_env` and `batch_size` are properties, each rebuilt at each read)."""
        parts = self.__dict__.get("_lean_parts", False)
        if parts is False:
            parts = _Parts(self) if isinstance(self.base_env, TonicEnv) else None
            if parts is not None and not parts.usable:
                parts = None
            self.__dict__["_lean_parts"] = parts
        return parts

    def empty_cache(self):
        self.__dict__.pop("_lean_parts", None)  # transforms were added or replaced
        super().empty_cache()

    def _lean_step(self, parts, tensordict):
        """TransformedEnv._step's calls: (next root, its "done" as a numpy array where the lean
        step has it, else None). Instead of TransformedEnv's shallow copy of the root, the entries
        that the inverse calls write (their `in_keys_inv`) are put back afterwards."""
        root = _root(tensordict)
        if parts.rescale is not None:
            action = parts.rescale.array(root[parts.rescale.key])
            if action is not None:
                result = parts.base.workers.step(action)  # (observations, rewards, terminated, truncated, done)
                next_tensordict = parts.base._outputs(result)
                done = _root(next_tensordict)["done"]
                for outward in parts.outward:
                    if type(outward) is _Count:
                        next_tensordict = outward(tensordict, next_tensordict, result[3])
                    else:
                        next_tensordict = outward(tensordict, next_tensordict)
                # Our transforms set new flag tensors where they change flags: the core's array
                # is the done flag while its tensor is still the one written.
                return next_tensordict, result[4] if _root(next_tensordict)["done"] is done else None
        saved = [(key, root.get(key)) for key in parts.written]
        try:
            for inverse in parts.inverse:
                tensordict = inverse(tensordict)
            next_tensordict = parts.base._step(tensordict)
            for outward in parts.outward:
                next_tensordict = outward(tensordict, next_tensordict)
        finally:
            for key, value in saved:
                if value is None:
                    tensordict.pop(key, None)
                else:
                    _set(tensordict, key, value)
        return next_tensordict, None

    def _lean(self, tensordict):
        """The parts where the lean step applies to this root, else None."""
        parts = self._parts()
        if parts is None:
            return None
        root = _root(tensordict)
        return None if "_step" in root or "next" in root else parts

    def _step(self, tensordict):
        parts = self._lean(tensordict)
        return super()._step(tensordict) if parts is None else self._lean_step(parts, tensordict)[0]

    def step(self, tensordict):
        parts = self._lean(tensordict)
        if parts is None:
            return super().step(tensordict)
        _set(tensordict, "next", self._lean_step(parts, tensordict)[0])
        return tensordict

    def _step_and_maybe_reset(self, tensordict):
        parts = self._lean(tensordict)
        if parts is None:
            return super()._step_and_maybe_reset(tensordict)
        next_tensordict, done = self._lean_step(parts, tensordict)
        _set(tensordict, "next", next_tensordict)
        following = {key: value for key, value in _root(tensordict).items() if key not in _NOT_CARRIED}
        outputs = _root(next_tensordict)
        for key in parts.keys:  # (a nested one, a dict observation, as a copy: a reset updates it in place)
            value = outputs[key]
            following[key] = value if isinstance(value, torch.Tensor) else value.copy()
        following = TensorDict._new_unsafe(following, batch_size=parts.batch_size)
        if np.count_nonzero(done) if done is not None else _any(outputs["done"]):
            following = self.maybe_reset(following)
        return tensordict, following


LEAN = {TonicEnv: LeanTonicEnv, TonicTransformedEnv: LeanTransformedEnv}
