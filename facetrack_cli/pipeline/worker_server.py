"""The first module the fork server of facetrack's worker processes imports
(:func:`~facetrack_cli.pipeline.segment_pool.worker_context`), for one effect there:
SIGINT ignored, before the server imports the workers' modules, and so in every worker
forked from it.

A terminal's Ctrl-C reaches the whole process group. It is the parent's to handle (it
ends the workers); the server, importing torch for a second or two, would otherwise print
a KeyboardInterrupt's traceback. The parent marks the server's start with
:data:`SERVER_VARIABLE` in the environment the server inherits, so that importing this
module anywhere else (a doctest run, say) changes nothing.
"""

from __future__ import annotations

import os
import signal

#: Set to "1" in the environment of the worker server's start, and only there.
SERVER_VARIABLE = "FACETRACK_WORKER_SERVER"

if os.environ.pop(SERVER_VARIABLE, None) == "1":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
