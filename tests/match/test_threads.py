"""The thread counts matching runs under (:func:`facetrack_cli.match.tracker.one_thread`)."""

from __future__ import annotations

import cv2
import pytest
import torch

from facetrack_cli.match.tracker import one_thread


@pytest.fixture
def two_threads():
    """torch and OpenCV on two threads each, whatever the machine, restored afterwards."""
    before = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(2)
    cv2.setNumThreads(2)
    yield
    torch.set_num_threads(before[0])
    cv2.setNumThreads(before[1])


def test_matching_runs_on_one_torch_and_one_opencv_thread_then_restores_both(two_threads):
    with one_thread():
        assert (torch.get_num_threads(), cv2.getNumThreads()) == (1, 1)
    assert (torch.get_num_threads(), cv2.getNumThreads()) == (2, 2)


def test_the_thread_counts_are_restored_when_the_block_raises(two_threads):
    with pytest.raises(RuntimeError, match="boom"), one_thread():
        raise RuntimeError("boom")
    assert (torch.get_num_threads(), cv2.getNumThreads()) == (2, 2)
