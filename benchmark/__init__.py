"""Benchmarks of tonic_trl: the seed sweep (`python -m benchmark.sweep`) and speed measurements.

Run from the repository root. (Not to be confused with `benchmarks`, plural, a
namespace package that the torchrl wheel installs.)
"""
