"""Loss modules: one short TorchRL `LossModule` per idea, importable without the rest of tonic_trl.

Each agent issue appends its imports here."""
