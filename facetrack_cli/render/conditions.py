"""Seeded, smooth-over-time viewing conditions: head pose and lighting per frame.

Every condition is a smooth random curve in [-1, 1] (a sum of a few slow sinusoids
with random frequencies and phases, normalized by its peak), scaled by the amplitude
the user asked for. All amplitudes default to zero: a still, evenly lit head.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: Frequencies of the component sinusoids (Hz): slow head and light drift.
_FREQ_RANGE = (0.05, 0.35)
_N_COMPONENTS = 3


@dataclass(frozen=True)
class Conditions:
    """Amplitudes of the viewing conditions (each varies as ± this amount over the take).

    Attributes
    ----------
    pose_scale : float
        Relative change of the face's size on screen (0.1 = ±10 %).
    pose_roll, pose_yaw, pose_pitch : float
        Head rotation amplitudes in degrees.
    pose_shift : float
        Translation amplitude as a fraction of the frame size.
    light_gain : float
        Relative change of the image gain (0.2 = ±20 %).
    light_bias : float
        Additive offset amplitude in grey levels.
    light_direction : float
        Amplitude of the light's azimuth swing in degrees.
    noise : float
        Standard deviation of additive sensor noise in grey levels (constant).
    blur : float
        Gaussian blur sigma in pixels (constant).
    """

    pose_scale: float = 0.0
    pose_roll: float = 0.0
    pose_yaw: float = 0.0
    pose_pitch: float = 0.0
    pose_shift: float = 0.0
    light_gain: float = 0.0
    light_bias: float = 0.0
    light_direction: float = 0.0
    noise: float = 0.0
    blur: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def smooth_curve(times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A smooth random curve over ``times`` (s), peak magnitude 1, starting anywhere in [-1, 1].

    Parameters
    ----------
    times : (N,) array of seconds.
    rng : the seeded generator to draw frequencies and phases from.

    Returns
    -------
    (N,) array in [-1, 1].

    >>> t = np.linspace(0, 10, 301)
    >>> c = smooth_curve(t, np.random.default_rng(0))
    >>> bool(np.abs(c).max() <= 1.0 + 1e-12), bool(np.abs(np.diff(c)).max() < 0.1)
    (True, True)
    """
    freqs = rng.uniform(*_FREQ_RANGE, size=_N_COMPONENTS)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=_N_COMPONENTS)
    weights = rng.uniform(0.5, 1.0, size=_N_COMPONENTS)
    t = np.asarray(times, dtype=np.float64)[:, None]
    curve = (weights * np.sin(2.0 * np.pi * freqs * t + phases)).sum(axis=1)
    peak = np.abs(curve).max() if curve.size else 0.0
    return curve / peak if peak > 0 else curve


@dataclass(frozen=True)
class ConditionTrack:
    """Per-frame pose and light values for a take (arrays of length N)."""

    scale: np.ndarray
    roll: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    tx: np.ndarray
    ty: np.ndarray
    gain: np.ndarray
    bias: np.ndarray
    azimuth: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """Truth columns ``pose.*`` and ``light.*``."""
        return {
            "pose.scale": self.scale,
            "pose.roll": self.roll,
            "pose.yaw": self.yaw,
            "pose.pitch": self.pitch,
            "pose.tx": self.tx,
            "pose.ty": self.ty,
            "light.gain": self.gain,
            "light.bias": self.bias,
            "light.azimuth": self.azimuth,
        }


def condition_track(
    conditions: Conditions, times: np.ndarray, rng: np.random.Generator
) -> ConditionTrack:
    """Draw the smooth pose/light curves for ``times`` from ``rng``.

    A curve is drawn for every condition whatever its amplitude, so that changing one
    amplitude does not change the others' curves for the same seed.
    """

    def curve(amplitude: float) -> np.ndarray:
        return amplitude * smooth_curve(times, rng)

    return ConditionTrack(
        scale=1.0 + curve(conditions.pose_scale),
        roll=curve(conditions.pose_roll),
        yaw=curve(conditions.pose_yaw),
        pitch=curve(conditions.pose_pitch),
        tx=curve(conditions.pose_shift),
        ty=curve(conditions.pose_shift),
        gain=1.0 + curve(conditions.light_gain),
        bias=curve(conditions.light_bias),
        azimuth=curve(conditions.light_direction),
    )
