"""Helpers shared by several test modules (importable as ``support``: see pytest's pythonpath)."""
