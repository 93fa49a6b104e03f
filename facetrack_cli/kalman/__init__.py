"""Continuous-time Kalman filtering over the reduced FEM dynamics (paper §4)."""
