"""Thin click commands: parse, load, call one pipeline function, write."""
