"""Child processes of the Ctrl-C tests: interrupted at a moment the test chose, and never
left running when a test fails."""

from __future__ import annotations

import contextlib
import signal
import subprocess
from collections.abc import Iterator


def interrupt_stopped(process: subprocess.Popen[str], timeout: float = 120) -> tuple[str, str]:
    """SIGINT to ``process``, stopped (SIGSTOP) where the test wanted it, then SIGCONT: the
    signal is pending until it runs again, so a loaded machine cannot move it. Returns its
    stdout and stderr once it has ended."""
    process.send_signal(signal.SIGINT)
    process.send_signal(signal.SIGCONT)
    return process.communicate(timeout=timeout)


@contextlib.contextmanager
def killed_on_exit(process: subprocess.Popen[str]) -> Iterator[subprocess.Popen[str]]:
    """``process``, killed and reaped when the block ends with it still running."""
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
