"""Batched zero-mean normalized correlation (torch/kornia), template bank, windows and peaks."""
