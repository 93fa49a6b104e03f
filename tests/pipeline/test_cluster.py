"""Reaching a Dask scheduler (facetrack_cli.pipeline.cluster.connect)."""

from __future__ import annotations

from typing import Any

import distributed
import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.pipeline import cluster
from facetrack_cli.pipeline.cluster import CONNECT_TIMEOUT, WORKER_TIMEOUT, connect


def test_the_client_is_asked_to_give_up_within_ten_seconds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What ``connect`` asks of Dask, read from a stand-in client that records it."""
    asked: dict[str, Any] = {}

    class Refused:
        def __init__(self, address: str, **options: Any) -> None:
            asked.update(options, address=address)
            raise OSError(f"Timed out trying to connect to {address}")

    monkeypatch.setattr(distributed, "Client", Refused)
    with pytest.raises(FacetrackError) as info, connect(scheduler="tcp://faces:8786"):
        pass
    assert asked == {"address": "tcp://faces:8786", "timeout": CONNECT_TIMEOUT}
    assert 0 < CONNECT_TIMEOUT <= 10 and WORKER_TIMEOUT >= CONNECT_TIMEOUT
    assert str(info.value).startswith(
        f"--scheduler tcp://faces:8786: cannot connect within {CONNECT_TIMEOUT} s")


def test_a_worker_that_never_joins_is_waited_for_as_stated(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    waited: list[float] = []

    class Lonely:
        def __init__(self, address: str, **options: Any) -> None:
            pass

        def __enter__(self) -> Lonely:
            return self

        def __exit__(self, *exc: object) -> None:
            pass

        def wait_for_workers(self, n: int, timeout: float) -> None:
            waited.append(timeout)
            raise TimeoutError

    monkeypatch.setattr(distributed, "Client", Lonely)
    with pytest.raises(FacetrackError, match=f"no worker joined within {WORKER_TIMEOUT} s"), \
            connect(scheduler="tcp://faces:8786"):
        pass
    assert waited == [cluster.WORKER_TIMEOUT]
