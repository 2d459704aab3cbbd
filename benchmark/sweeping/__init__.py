"""The parts of `benchmark/sweep.py`, by concern."""
