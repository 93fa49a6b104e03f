"""Accuracy of tracked states against a take's truth, for the tests' thresholds."""

from __future__ import annotations

import numpy as np
import pandas as pd

from facetrack_cli.fem.muscles import MUSCLE_NAMES


def mean_r(states: pd.DataFrame, truth: pd.DataFrame) -> float:
    """Mean Pearson r of x.<m> against a.<m> over the muscles whose truth moves."""
    moving = [m for m in MUSCLE_NAMES if truth[f"a.{m}"].std() > 0.01]
    assert len(moving) >= 10
    return float(np.mean([np.corrcoef(states[f"x.{m}"], truth[f"a.{m}"])[0, 1] for m in moving]))
