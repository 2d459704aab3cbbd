"""tonic_trl: Tonic's continuous-control agents on TorchRL and TensorDict."""

__version__ = "0.1.0"

from tonic_trl.threads import passive_wait as _passive_wait  # noqa: E402

_passive_wait()  # before anything loads torch, whose OpenMP reads its wait policy once (tonic_trl/threads.py)


def __getattr__(name):
    # Lazy, so that `import tonic_trl` stays cheap and `tonic_trl.Trainer` still works.
    if name == "Trainer":
        from tonic_trl.trainer import Trainer
        return Trainer
    if name in ("agents", "envs", "checkpoint", "seeding", "logger", "trainer", "replays", "losses",
                "models", "normalizers", "explorations"):
        import importlib
        return importlib.import_module(f"tonic_trl.{name}")
    raise AttributeError(f"module 'tonic_trl' has no attribute {name!r}")
