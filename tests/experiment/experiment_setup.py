"""Experiment test constants that test modules import by name (not from conftest)."""

CORRIDOR = ("corridor-main",)
