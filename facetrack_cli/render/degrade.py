"""Camera degradations of a rendered frame: optical blur and sensor noise."""

from __future__ import annotations

import cv2
import numpy as np


def degrade(image: np.ndarray, noise_sigma: float, blur_px: float,
            rng: np.random.Generator) -> np.ndarray:
    """Blur, then add noise, as a camera would.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8
        The frame.
    noise_sigma : float
        Standard deviation of additive white Gaussian noise, grey levels (0: none).
    blur_px : float
        Standard deviation of the Gaussian blur, pixels (0: none).
    rng : numpy.random.Generator
        Source of the noise.

    Returns
    -------
    ndarray, same shape, uint8
        The degraded frame, rounded and clipped to [0, 255].

    Examples
    --------
    >>> img = np.full((4, 4, 3), 100, np.uint8)
    >>> bool((degrade(img, 0.0, 0.0, np.random.default_rng(0)) == img).all())
    True
    """
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"image: expected (H, W[, 3]) uint8, got {image.shape} {image.dtype}")
    if noise_sigma < 0 or blur_px < 0:
        raise ValueError(f"noise_sigma and blur_px must be >= 0, got {noise_sigma}, {blur_px}")
    out = image
    if blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), sigmaX=blur_px, sigmaY=blur_px,
                               borderType=cv2.BORDER_REFLECT)
    if noise_sigma > 0:
        noisy = out.astype(np.float32) + rng.normal(0.0, noise_sigma, out.shape).astype(np.float32)
        out = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return out.copy() if out is image else out
