"""facetrack: facial motion tracking after Essa, Darrell & Pentland (1994).

Templates give peak normalized correlation scores V(t); radial-basis networks map
them to muscle observations Y(t); a Kalman filter over a finite-element face model
turns those into muscle state estimates X̂(t).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facetrack")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
