"""Campaigns: one engine (engine.py, on Dask) that every study runs on, and the user-defined
campaigns of ``pkm campaign`` (spec.py: the YAML of what to vary; runs.py: one scenario's
runs; report.py: distributions, worst cases and the commands that reproduce them).

This package imports nothing here, so that importing one module costs only that module."""
