"""A stop request set by a signal handler and read by a loop: safe when signals nest."""

from __future__ import annotations


class StopFlag:
    """Set by a signal handler, read by the loop it stops: a plain attribute, no lock.

    ``threading.Event.set`` takes a lock, and a second signal arriving inside it re-enters
    the handler and deadlocks the process on that lock. Seen: a runner killed by SIGKILL,
    whose exiting threads each sent its recorder the parent-death SIGTERM; a double Ctrl-C
    does the same. Use ``signal.signal(SIGINT, flag.set)``.
    """

    def __init__(self) -> None:
        self._set = False

    def set(self, *_: object) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set
