"""Robustness: fuzzing, load and fault injection against the service."""
