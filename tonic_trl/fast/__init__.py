"""The fast layer: every speed trick that bypasses a public torch, TorchRL or TensorDict API,
or that flattens a forward, lives in this package and is applied from here.

With the layer off, tonic_trl is the readable reference: stock TorchRL and torch (module
calls, `TensorDictModule` forwards, `Collector.rollout`, `torch.optim.Adam(fused=True)`,
TensorDict's public API). With it on (the default), the same runs give the same numbers
faster; `tests/` proves each trick equal to the reference, and CI runs the identity logs
both ways. Each trick stays only while `benchmark/` shows it gains at least 3% end to end.

The switch: the environment variable `TONIC_TRL_FAST=0` (read at import), or
`tonic_trl.fast.enabled(False)`, which sets it for the process and also works as a
`with` block that restores the previous setting. The layer is consulted when objects are
built (a collector, an env, an optimizer, an agent's update), so switch it before building them.
"""

import os

_OFF = ("0", "false", "off", "no")
_state = {"enabled": os.environ.get("TONIC_TRL_FAST", "1").strip().lower() not in _OFF}


def is_enabled():
    """Whether the fast layer is on."""
    return _state["enabled"]


class enabled:  # noqa: N801 (used like torch.set_grad_enabled: a call and a context manager)
    """`enabled(flag)` turns the fast layer on or off now; `with enabled(flag):` does so for
    the block and then restores the previous setting."""

    def __init__(self, flag):
        if not isinstance(flag, bool):
            raise TypeError(f"tonic_trl.fast.enabled takes True or False, not {flag!r}")
        self.previous = _state["enabled"]
        _state["enabled"] = flag

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        _state["enabled"] = self.previous
        return False


# --- Which tricks: each module of the layer can be left out, for the benchmarks' A/B ----------
_TRICKS = ("calls", "adam", "collector", "env")  # what TONIC_TRL_FAST_WITHOUT may name
_without = {name.strip() for name in os.environ.get("TONIC_TRL_FAST_WITHOUT", "").split(",") if name.strip()}
if _without - set(_TRICKS):
    raise ValueError(f"TONIC_TRL_FAST_WITHOUT names {', '.join(sorted(_without - set(_TRICKS)))}: "
                     f"the tricks it can turn off are {', '.join(_TRICKS)}")


def uses(trick):
    """Whether the fast layer is on and uses `trick` ("calls": flattened module calls in acting
    and in the agents' updates; "adam": the lean fused Adam step; "collector": the lean rollout;
    "env": the lean env step). `TONIC_TRL_FAST_WITHOUT=calls,adam,...` (read at import) or a
    `with without("adam"):` block leaves the named ones out."""
    return _state["enabled"] and trick not in _without


class without:  # noqa: N801 (a context manager, like `enabled`)
    """`with without(*tricks):` leaves those tricks out for the block (see `uses`)."""

    def __init__(self, *tricks):
        unknown = set(tricks) - set(_TRICKS)
        if unknown:
            raise ValueError(f"unknown fast-layer trick(s) {', '.join(sorted(unknown))}: choose from {', '.join(_TRICKS)}")
        self.tricks, self.previous = set(tricks), None

    def __enter__(self):
        self.previous = set(_without)
        _without.update(self.tricks)
        return self

    def __exit__(self, *exc):
        _without.clear()
        _without.update(self.previous)
        return False


# --- The collector and the env step (fast/collector.py, fast/env.py) -----------------------------
def lean(cls):
    """The class to build for `cls` (tonic_trl's env classes, TorchRL's `Collector`): `cls`
    itself with the layer off; with it on, the fast layer's subclass of it where there is one
    (a cheaper step, the same outputs), else `cls` (`uses("env")`, `uses("collector")`)."""
    if not is_enabled():
        return cls
    from tonic_trl.fast import collector, env
    lean_classes = {}
    for name, module in (("env", env), ("collector", collector)):
        if uses(name):
            lean_classes.update(module.LEAN)
    return lean_classes.get(cls, cls)


def readable(cls):
    """The readable class that `lean` gave `cls` for (an env's kind in its saved state is the
    same with the layer on and off), else `cls`."""
    while cls.__module__.startswith(__name__ + "."):
        cls = cls.__bases__[0]
    return cls
