"""Ctrl-C during a long run: stop at the next checkpoint, say how to resume, no traceback.

The MJX trainer runs chunks of decisions inside one jitted call; a ``KeyboardInterrupt`` raised
in the middle of one surfaces from JAX's host callbacks as a wall of tracebacks. So, inside
:func:`stop_requests`, the first Ctrl-C only asks the training loop to stop after the chunk it
is in (which it checkpoints), and a second one stops at once. The serial trainer checkpoints
every 50 trials; a Ctrl-C stops it at once and ``--resume`` continues from that checkpoint, bit
for bit as if never stopped. Either way the command line prints one line naming the
``--resume`` command and exits with :data:`EXIT_CODE`.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator

EXIT_CODE = 130  # 128 + SIGINT, as a shell reports a command stopped by Ctrl-C


class Interrupted(Exception):
    """A run stopped by Ctrl-C at a checkpoint it has written; the message says where."""


@contextlib.contextmanager
def stop_requests() -> Iterator[Callable[[], bool]]:
    """Inside, the first SIGINT (Ctrl-C) is noted, not raised: the function yielded returns
    True from then on. The second raises ``KeyboardInterrupt`` as usual. The previous handler
    is restored on leaving. Outside the main thread, where Python cannot catch signals, the
    function always returns False and Ctrl-C behaves as usual."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    requested = threading.Event()
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        if requested.is_set():
            raise KeyboardInterrupt
        requested.set()
        print(
            "Ctrl-C: stopping after this chunk, at a checkpoint (Ctrl-C again to stop now)",
            file=sys.stderr,
            flush=True,
        )

    signal.signal(signal.SIGINT, handler)
    try:
        yield requested.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def report(module: str, out: object | None, stop: BaseException | None = None) -> int:
    """After a Ctrl-C in ``python -m module``: one line on stderr, what happened (``stop``'s
    message, else "interrupted") and the ``--resume`` command that continues the run in
    ``out``; nothing when ``out`` is None (nothing was written to resume). Returns
    :data:`EXIT_CODE`."""
    if out is not None:
        what = str(stop or "") or "interrupted"
        print(f"{what}; continue with: python -m {module} --resume {out}", file=sys.stderr)
        sys.stderr.flush()
    return EXIT_CODE
