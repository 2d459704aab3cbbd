"""tonic_trl: Tonic's continuous-control agents on TorchRL and TensorDict."""

__version__ = "0.1.0"
