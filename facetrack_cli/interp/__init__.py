"""Radial-basis interpolation from correlation scores V(t) to motor observations Y(t)."""
