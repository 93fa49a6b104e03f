"""The facial-action library and activation timelines that drive the face model.

The paper (§3) tracks "a fixed, relatively small set of control knobs" sequenced over time:
"the lip movements associated with speech plus a few eye motions plus eyeblinks and eyebrow
raises". :data:`LIBRARY` holds those predefined facial actions as activation mappings over
the muscle names; a :class:`Timeline` sequences them with smooth onset–apex–offset ramps and
gives the activation vector a(t) (columns in muscle-name order) for any times.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import GAZE_NAME as GAZE
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.limits import check_json_depth, read_text, shown

_INDEX = {name: i for i, name in enumerate(MUSCLE_NAMES)}
_LOW = np.where(np.array(MUSCLE_NAMES) == GAZE, -1.0, 0.0)
_HIGH = np.ones(len(MUSCLE_NAMES))


def _both(stem: str, value: float) -> dict[str, float]:
    return {f"{stem}_l": value, f"{stem}_r": value}


LIBRARY: dict[str, dict[str, float]] = {
    "neutral": {},
    # AU12 lip-corner puller with AU6 cheek raiser (a felt, "Duchenne" smile).
    "smile": {
        **_both("zygomatic_major", 1.0),
        **_both("levator_labii", 0.3),
        **_both("orbicularis_oculi", 0.2),
    },
    # AU1+2 brows up, AU26 jaw drop.
    "surprise": {**_both("frontalis_inner", 1.0), **_both("frontalis_outer", 1.0), "jaw_open": 0.6},
    "brow_raise": {**_both("frontalis_inner", 1.0), **_both("frontalis_outer", 0.8)},
    # AU4 brow lowerer with AU15 lip-corner depressor.
    "frown": {**_both("corrugator", 1.0), **_both("depressor_anguli", 0.7)},
    "blink_l": {"orbicularis_oculi_l": 1.0},
    "blink_r": {"orbicularis_oculi_r": 1.0},
    "eyes_closed": _both("orbicularis_oculi", 1.0),
    # Toward the subject's own left = +x = the image right (contract: gaze_x = +1).
    "gaze_left": {GAZE: 1.0},
    "gaze_right": {GAZE: -1.0},
    "mouth_open": {"jaw_open": 1.0},
    "lip_purse": {"orbicularis_oris": 1.0},
    # Speech visemes: open vowel, spread vowel, rounded vowels, bilabial closure.
    "viseme_aa": {"jaw_open": 0.8, **_both("levator_labii", 0.2)},
    "viseme_ee": {"jaw_open": 0.2, **_both("zygomatic_major", 0.5), **_both("levator_labii", 0.3)},
    "viseme_oo": {"jaw_open": 0.2, "orbicularis_oris": 0.9},
    "viseme_oh": {"jaw_open": 0.55, "orbicularis_oris": 0.5},
    "viseme_mm": {"orbicularis_oris": 0.4},
}
"""Facial actions: name → {muscle: activation}; muscles not named are 0."""

VISEMES: tuple[str, ...] = tuple(name for name in LIBRARY if name.startswith("viseme_"))
BUILTIN_TIMELINES: tuple[str, ...] = ("default", "speech", "blinks", "random")


def _problem(mapping: Mapping[str, Any]) -> str | None:
    """Why ``mapping`` is not a valid activation mapping, or None."""
    for name, value in mapping.items():
        if name not in _INDEX:
            return f"unknown muscle {name!r}"
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            return f"{name}: value {shown(value)} is not a number"
        low = _LOW[_INDEX[name]]
        try:
            number = float(value)
        except OverflowError:  # an integer beyond a float's range: outside either way
            number = math.inf
        if not low <= number <= 1.0:  # also refuses NaN
            return f"{name}: value {shown(value)} outside [{low:g}, 1]"
    return None


def activation_vector(mapping: Mapping[str, float]) -> np.ndarray:
    """The activation vector of a mapping {muscle: value}; muscles not named are 0.

    Parameters
    ----------
    mapping : mapping of str to float
        Activations in [0, 1] (``gaze_x`` in [−1, 1]) keyed by ``MUSCLE_NAMES`` entries.

    Returns
    -------
    (17,) float64 array
        In ``MUSCLE_NAMES`` order.

    Examples
    --------
    >>> a = activation_vector(LIBRARY["gaze_right"])
    >>> a.shape, float(a[MUSCLE_NAMES.index("gaze_x")])
    ((17,), -1.0)
    """
    problem = _problem(mapping)
    if problem:
        raise ValueError(problem)
    a = np.zeros(len(MUSCLE_NAMES))
    for name, value in mapping.items():
        a[_INDEX[name]] = value
    return a


@dataclass(frozen=True)
class Track:
    """Keyframes of activation vectors with raised-cosine easing between them.

    Between keyframes i and i+1, with s = (t − tᵢ)/(tᵢ₊₁ − tᵢ),
    a(t) = vᵢ + (1 − cos πs)/2 · (vᵢ₊₁ − vᵢ): continuous, with zero slope at every keyframe
    (so a keyframe held twice is an apex plateau) and a peak slope of π/2 · |Δv|/Δt.
    Before the first and after the last keyframe the value is held.

    Attributes
    ----------
    times : (K,) array
        Strictly increasing keyframe times, s.
    values : (K, 17) array
        Activation vectors at those times.
    """

    times: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        t, v = self.times, self.values
        if t.ndim != 1 or t.size == 0 or v.shape != (t.size, len(MUSCLE_NAMES)):
            raise ValueError(
                f"keyframes need times (K,) and values (K, {len(MUSCLE_NAMES)}), "
                f"got {t.shape} and {v.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("keyframes are not finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError("keyframe times must be strictly increasing")

    @classmethod
    def from_keyframes(cls, keyframes: Iterable[tuple[float, np.ndarray]]) -> Track:
        """A track from (time, vector) pairs; a repeated time with an equal vector is merged."""
        times: list[float] = []
        values: list[np.ndarray] = []
        for t, v in keyframes:
            if times and t == times[-1] and np.array_equal(v, values[-1]):
                continue
            times.append(float(t))
            values.append(np.asarray(v, dtype=np.float64))
        return cls(np.array(times), np.array(values).reshape(len(times), len(MUSCLE_NAMES)))

    def evaluate(self, times: np.ndarray) -> np.ndarray:
        """a(t) at ``times`` (N,) → (N, 17), unclipped."""
        t, v = self.times, self.values
        if t.size == 1:
            return np.repeat(v, len(times), axis=0)
        i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.size - 2)
        s = np.clip((times - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
        w = (0.5 - 0.5 * np.cos(np.pi * s))[:, None]
        return v[i] + w * (v[i + 1] - v[i])

    def peak_slope(self) -> np.ndarray:
        """Largest |da/dt| of each control over the track, (17,) in 1/s."""
        if self.times.size == 1:
            return np.zeros(len(MUSCLE_NAMES))
        rates = np.abs(np.diff(self.values, axis=0)) / np.diff(self.times)[:, None]
        return 0.5 * np.pi * rates.max(axis=0)


@dataclass(frozen=True)
class Timeline:
    """Activations over time: the clipped sum of independent tracks (e.g. face, mouth, lids).

    Attributes
    ----------
    tracks : tuple of Track
        Summed, then clipped to [0, 1] (``gaze_x`` to [−1, 1]).
    duration : float
        Length of the timeline, s; after the last keyframe every track holds its value.
    """

    tracks: tuple[Track, ...]
    duration: float

    def __post_init__(self) -> None:
        if not self.tracks:
            raise ValueError("a timeline needs at least one track")
        if not (np.isfinite(self.duration) and self.duration >= 0):
            raise ValueError(f"duration must be >= 0, got {self.duration}")

    @property
    def names(self) -> tuple[str, ...]:
        """Column names of :meth:`activations` (``MUSCLE_NAMES``)."""
        return MUSCLE_NAMES

    def activations(self, times: np.ndarray) -> np.ndarray:
        """The activation vectors a(t).

        Parameters
        ----------
        times : (N,) array
            Times, s.

        Returns
        -------
        (N, 17) float64 array
            Columns in ``MUSCLE_NAMES`` order, in [0, 1] (``gaze_x`` in [−1, 1]).
        """
        t = np.asarray(times, dtype=np.float64)
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise ValueError(f"times must be a finite (N,) array, got shape {t.shape}")
        total = sum(track.evaluate(t) for track in self.tracks)
        return np.clip(total, _LOW, _HIGH)


# ---------------------------------------------------------------- builtin timelines


def _vector(action: str, intensity: float = 1.0) -> np.ndarray:
    return intensity * activation_vector(LIBRARY[action])


def _ramp(
    start: float, vector: np.ndarray, onset: float, apex: float, offset: float
) -> list[tuple[float, np.ndarray]]:
    """Keyframes of one event: neutral → vector (onset) → held (apex) → neutral (offset)."""
    rest = np.zeros(len(MUSCLE_NAMES))
    return [
        (start, rest),
        (start + onset, vector),
        (start + onset + apex, vector),
        (start + onset + apex + offset, rest),
    ]


def _actions_track(start: float, end: float) -> Track:
    """Every non-neutral action of the library once, each alone with its own ramps."""
    actions = [name for name in LIBRARY if name != "neutral"]
    slot = (end - start) / len(actions)
    keyframes = []
    for j, action in enumerate(actions):
        t0 = start + j * slot + 0.1 * slot
        keyframes += _ramp(t0, _vector(action), 0.25 * slot, 0.3 * slot, 0.25 * slot)
    return Track.from_keyframes(keyframes)


def _speech_track(start: float, end: float, rng: np.random.Generator) -> Track:
    """Syllables (~5/s, random visemes and stress) grouped in words, closing between words."""
    rest = np.zeros(len(MUSCLE_NAMES))
    keyframes = [(start, rest)]
    t = start + rng.uniform(0.1, 0.3)
    while True:
        syllables = int(rng.integers(1, 5))
        word = []
        for _ in range(syllables):
            t += rng.uniform(0.15, 0.25)
            viseme = VISEMES[int(rng.integers(len(VISEMES)))]
            word.append((t, _vector(viseme, rng.uniform(0.6, 1.0))))
        t += rng.uniform(0.15, 0.25)
        if t > end:
            break
        keyframes += [*word, (t, rest)]
        t += rng.uniform(0.1, 0.4)  # pause between words
    if len(keyframes) == 1:  # too short for a word: one syllable
        mid = 0.5 * (start + end)
        keyframes += [(mid, _vector("viseme_aa", 0.8)), (end, rest)]
    return Track.from_keyframes(keyframes)


_BLINK = (0.08, 0.04, 0.15)  # close, closed, reopen (s): a spontaneous blink lasts ~0.3 s


def _blink_track(start: float, end: float, rng: np.random.Generator) -> Track:
    """Spontaneous blinks every 1–3.5 s (mostly both eyes, sometimes one), at least one."""
    length = sum(_BLINK)
    rest = np.zeros(len(MUSCLE_NAMES))
    keyframes = [(start, rest)]
    t = start + rng.uniform(0.3, 1.0)
    while t + length <= end:
        kind = rng.choice(["eyes_closed", "blink_l", "blink_r"], p=[0.85, 0.075, 0.075])
        keyframes += _ramp(t, _vector(str(kind)), *_BLINK)
        t += length + rng.uniform(1.0, 3.5)
    if len(keyframes) == 1:
        # strictly inside [start, end], so the keyframe times stay increasing
        blink = min(length, 0.9 * (end - start))
        t0 = 0.5 * (start + end - blink)
        keyframes += _ramp(t0, _vector("eyes_closed"), *(blink * np.array(_BLINK) / length))
    return Track.from_keyframes(keyframes)


def random_mixture(rng: np.random.Generator) -> np.ndarray:
    """One mixture of facial actions as the ``random`` timeline draws them.

    With probability 0.8, 1–3 distinct non-neutral actions of :data:`LIBRARY` at intensities
    uniform in [0.4, 1], summed and clipped to the controls' range; otherwise neutral. Speech
    with a smile, a frown while talking, a blink during a brow raise: the combinations real
    faces make, which apex frames of single actions never show.

    Returns
    -------
    (17,) float64 array
        Activations in ``MUSCLE_NAMES`` order.

    Examples
    --------
    >>> a = random_mixture(np.random.default_rng(3))
    >>> a.shape, bool(((a >= -1) & (a <= 1)).all())
    ((17,), True)
    """
    actions = [name for name in LIBRARY if name != "neutral"]
    mix = np.zeros(len(MUSCLE_NAMES))
    if rng.uniform() > 0.2:
        for j in rng.choice(len(actions), size=int(rng.integers(1, 4)), replace=False):
            mix += _vector(actions[int(j)], rng.uniform(0.4, 1.0))
    return np.clip(mix, _LOW, _HIGH)


def _random_track(duration: float, rng: np.random.Generator) -> Track:
    """Seeded random mixtures of 1–3 actions (or neutral), each held for a while."""
    rest = np.zeros(len(MUSCLE_NAMES))
    keyframes = [(0.0, rest)]
    t = 0.0
    while True:
        t += rng.uniform(0.4, 1.2)
        if t >= duration:
            break
        mix = random_mixture(rng)
        hold = rng.uniform(0.1, 0.6)
        if t + hold + 0.3 >= duration:  # leave time to relax to neutral at the end
            break
        keyframes += [(t, mix), (t + hold, mix)]
        t += hold
    keyframes.append((duration, rest))
    return Track.from_keyframes(keyframes)


def builtin_timeline(name: str, duration: float, rng: np.random.Generator) -> Timeline:
    """A built-in timeline scaled to ``duration``.

    - ``default``: every facial action of :data:`LIBRARY` once, alone, with onset–apex–offset
      ramps (the first 65 % of the time), then speech-like mouth motion with blinks.
    - ``speech``: words of random visemes (~5 syllables/s) with pauses.
    - ``blinks``: spontaneous blinks every 1–3.5 s.
    - ``random``: random mixtures of actions, smoothly interpolated and held.

    Parameters
    ----------
    name : str
        One of :data:`BUILTIN_TIMELINES`.
    duration : float
        Length, s (> 0).
    rng : numpy.random.Generator
        Source of every random choice (same seed, same timeline).

    Returns
    -------
    Timeline
    """
    if name not in BUILTIN_TIMELINES:
        raise ValueError(f"unknown timeline {name!r}; choose from {', '.join(BUILTIN_TIMELINES)}")
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s, got {duration}")
    T = float(duration)
    tracks: tuple[Track, ...]
    if name == "default":
        split = 0.65 * T
        tracks = (_actions_track(0.0, split), _speech_track(split, T, rng),
                  _blink_track(split, T, rng))  # fmt: skip
    elif name == "speech":
        tracks = (_speech_track(0.0, T, rng),)
    elif name == "blinks":
        tracks = (_blink_track(0.0, T, rng),)
    else:
        tracks = (_random_track(T, rng),)
    return Timeline(tracks=tracks, duration=T)


# ---------------------------------------------------------------- timeline files

#: Most bytes of a keyframe file (8 MiB: 100,000 keyframes of an action, or 50,000 of all
#: the muscles' activations). JSON is held parsed while it is checked, at up to 25 times
#: its bytes.
MAX_TIMELINE_BYTES = 8 << 20
#: Most keyframes of a timeline file: one every 36 ms through the longest take.
MAX_KEYFRAMES = 100_000
#: Latest time a keyframe may have, in seconds: the longest take ``synth`` renders (its
#: ``MAX_DURATION``), after which a keyframe would never be shown.
MAX_KEYFRAME_TIME = 3600.0


def _csv_number(text: str) -> float | None:
    """A finite float from a CSV cell, or None."""
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def _json_number(value: Any) -> float | None:
    """A finite JSON number (not a string or a boolean), or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer beyond float's range
        return None
    return number if math.isfinite(number) else None


def _action_keyframe(action: Any, intensity: float | None, raw: Any) -> np.ndarray | str:
    """The vector of ``intensity`` × ``action``, or the problem with them."""
    if not isinstance(action, str) or action not in LIBRARY:
        return f"unknown action {shown(action)}"
    if intensity is None or not 0.0 <= intensity <= 1.0:
        return f"intensity {shown(raw)} is not a number in [0, 1]"
    return _vector(action, intensity)


def _activations_keyframe(mapping: Mapping[str, Any]) -> np.ndarray | str:
    problem = _problem(mapping)
    return problem if problem else activation_vector(mapping)


Keyframe = tuple[str, float | None, Any, np.ndarray | str]
"""(where, time or None, the time as written, vector or the problem with it)."""


def _timeline(path: Path, keyframes: Sequence[Keyframe]) -> Timeline:
    """Check parsed keyframes in order and build a one-track timeline."""
    if not keyframes:
        raise FacetrackError(f"{path}: no keyframes")
    times: list[float] = []
    for where, t, raw, vector in keyframes:
        if t is None or t < 0:
            raise FacetrackError(f"{path}: {where}: time {shown(raw)} is not a number >= 0")
        if t > MAX_KEYFRAME_TIME:
            raise FacetrackError(f"{path}: {where}: time {t:g} s is after "
                                 f"{MAX_KEYFRAME_TIME:g} s, the end of the longest take")
        if times and t <= times[-1]:
            raise FacetrackError(f"{path}: {where}: time {t:g} is not after {times[-1]:g}")
        if isinstance(vector, str):
            raise FacetrackError(f"{path}: {where}: {vector}")
        times.append(t)
    values = np.array([vector for *_, vector in keyframes])
    return Timeline(tracks=(Track(np.array(times), values),), duration=times[-1])


def _read_csv(path: Path, text: str) -> Timeline:
    rows = csv.reader(text.splitlines())
    try:
        return _csv_timeline(path, rows)
    except csv.Error as exc:
        raise FacetrackError(f"{path}: line {rows.line_num}: malformed CSV ({exc})") from None


def _csv_timeline(path: Path, rows: Iterator[list[str]]) -> Timeline:
    first = next(rows, None)
    if first is None or not any(cell.strip() for cell in first):
        raise FacetrackError(f"{path}: empty file")
    header = [cell.strip() for cell in first]
    if len(set(header)) != len(header):
        raise FacetrackError(f"{path}: repeated column names in the header")
    muscles = [c for c in header if c.startswith("a.")]
    allowed = {"time", "action", "intensity", *muscles}
    unknown = [c for c in header if c not in allowed]
    if unknown:
        raise FacetrackError(f"{path}: unknown column {unknown[0]!r}")
    for column in muscles:
        if column[2:] not in _INDEX:
            raise FacetrackError(f"{path}: column {column!r}: unknown muscle {column[2:]!r}")
    if "time" not in header:
        raise FacetrackError(f"{path}: no 'time' column")
    if ("action" in header) == bool(muscles):
        raise FacetrackError(f"{path}: need either an 'action' column or 'a.<muscle>' columns")
    if "intensity" in header and "action" not in header:
        raise FacetrackError(f"{path}: 'intensity' needs an 'action' column")
    keyframes: list[Keyframe] = []
    for number, row in enumerate(rows, start=1):
        if not any(cell.strip() for cell in row):
            continue
        where = f"row {number}"
        if len(keyframes) == MAX_KEYFRAMES:
            raise FacetrackError(f"{path}: {where}: more than {MAX_KEYFRAMES:,} keyframes")
        if len(row) != len(header):
            raise FacetrackError(f"{path}: {where}: {len(row)} fields, expected {len(header)}")
        cells = dict(zip(header, (cell.strip() for cell in row), strict=True))
        vector: np.ndarray | str
        if "action" in cells:
            raw = cells.get("intensity", "1")
            vector = _action_keyframe(cells["action"], _csv_number(raw), raw)
        else:
            values = {c[2:]: _csv_number(cells[c]) for c in muscles}
            bad = [c for c in muscles if values[c[2:]] is None]
            vector = (
                f"{bad[0]}: value {cells[bad[0]]!r} is not a number"
                if bad
                else _activations_keyframe(values)
            )
        keyframes.append((where, _csv_number(cells["time"]), cells["time"], vector))
    return _timeline(path, keyframes)


def _read_json(path: Path, text: str) -> Timeline:
    if not text.strip():
        raise FacetrackError(f"{path}: empty file")
    check_json_depth(text, path)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FacetrackError(f"{path}: bad JSON: {exc.msg} (line {exc.lineno})") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise FacetrackError(f"{path}: bad JSON: {exc}") from None
    if not isinstance(document, dict) or not isinstance(document.get("keyframes"), list):
        raise FacetrackError(f"{path}: expected an object with a 'keyframes' list")
    if len(document["keyframes"]) > MAX_KEYFRAMES:
        raise FacetrackError(f"{path}: {len(document['keyframes']):,} keyframes, more than "
                             f"{MAX_KEYFRAMES:,}")
    keyframes: list[Keyframe] = []
    for number, entry in enumerate(document["keyframes"], start=1):
        where = f"keyframe {number}"
        if not isinstance(entry, dict):
            raise FacetrackError(f"{path}: {where}: not an object")
        keys = set(entry)
        vector: np.ndarray | str
        if keys in ({"time", "action"}, {"time", "action", "intensity"}):
            raw = entry.get("intensity", 1.0)
            vector = _action_keyframe(entry["action"], _json_number(raw), raw)
        elif keys == {"time", "activations"} and isinstance(entry["activations"], dict):
            vector = _activations_keyframe(entry["activations"])
        else:
            raise FacetrackError(
                f"{path}: {where}: expected keys time + action [+ intensity] or "
                f"time + activations (an object), got {sorted(keys)}"
            )
        keyframes.append((where, _json_number(entry["time"]), entry["time"], vector))
    return _timeline(path, keyframes)


def load_timeline(path: str | os.PathLike[str]) -> Timeline:
    """Read a keyframe timeline from a CSV or JSON file.

    CSV: a ``time`` column (s, increasing) and either ``action`` (a :data:`LIBRARY` name) with
    an optional ``intensity`` (0–1, default 1), or ``a.<muscle>`` columns (missing muscles 0).
    JSON: ``{"keyframes": [{"time": t, "action": name, "intensity": x} |
    {"time": t, "activations": {muscle: value}}, ...]}``. Keyframes are eased as in
    :class:`Track`; the duration is the last keyframe's time.

    Parameters
    ----------
    path : str or path-like
        A ``.csv`` or ``.json`` file.

    Returns
    -------
    Timeline

    Raises
    ------
    FacetrackError
        ``"<path>: <problem>"`` (with the row or keyframe number) for an unreadable or
        malformed file: unknown action or muscle, a non-numeric, NaN or out-of-range value,
        times not increasing or after :data:`MAX_KEYFRAME_TIME`, no keyframes, bad JSON; or
        a file over :data:`MAX_TIMELINE_BYTES`, :data:`MAX_KEYFRAMES` or the JSON nesting
        limit (:data:`facetrack_cli.limits.MAX_JSON_DEPTH`).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise FacetrackError(f"{path}: unknown timeline format {suffix!r} (use .csv or .json)")
    try:
        text = read_text(path, MAX_TIMELINE_BYTES, "a keyframe file")
    except UnicodeDecodeError:
        raise FacetrackError(f"{path}: not UTF-8 text") from None
    except OSError as exc:
        raise FacetrackError(f"{path}: cannot read ({exc.strerror})") from None
    return _read_csv(path, text) if suffix == ".csv" else _read_json(path, text)
