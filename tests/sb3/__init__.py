"""Tests of the Stable-Baselines3 algorithms (a package, so module names do not clash)."""
