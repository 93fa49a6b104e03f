"""Orchestration of synth, train, track and evaluate: no click, no numerics of their own."""
