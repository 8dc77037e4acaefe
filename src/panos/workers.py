"""Pool workers that end with their parent.

A killed long command (``panos evaluate``, ``panos ingest``, ``panos sim collect --jobs``; SIGKILL,
or a session that ends) leaves its spawn-pool workers running their jobs as orphans for as long as
a job takes, and a simulation or a bag can take minutes. Every process pool of the package passes
:func:`exit_with_parent` as its initializer.
"""

from __future__ import annotations

import os
import threading
import time


def exit_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
    """Pool-worker initializer: end this worker within ``poll_s`` of ``parent_pid``'s death.

    Args:
        parent_pid: the pool owner's pid (``os.getpid()`` where the pool is made).
        poll_s: how often a daemon thread looks at the worker's parent.
    """

    # A forkserver's workers are the server's children, not the owner's: watch both the owner and
    # whoever started this worker.
    started_by = os.getppid()

    def owner_alive() -> bool:
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def watch() -> None:
        while os.getppid() == started_by and owner_alive():
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
