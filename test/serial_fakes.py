"""A serial port in memory, for the backend's tests: what `SerialBackend` calls on a port."""

from __future__ import annotations


class FakePort:
    """``in_waiting``, ``reset_input_buffer``, ``read``, ``write`` and ``close`` over a receive
    buffer ``rx`` (device to host). A subclass says what the device does with the bytes it is
    sent (:meth:`_receive`) and, if it streams on its own, how ``rx`` fills (:meth:`_refill`).
    """

    def __init__(self) -> None:
        self.rx = bytearray()
        self.closed = False

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def write(self, data: bytes) -> int:
        self._receive(bytes(data))
        return len(data)

    def read(self, n: int) -> bytes:
        if not self.rx:
            self._refill()
        out = bytes(self.rx[:n])
        del self.rx[:n]
        return out

    def close(self) -> None:
        self.closed = True

    def _receive(self, data: bytes) -> None:
        raise NotImplementedError

    def _refill(self) -> None:
        """Nothing arrives unless the device side puts it in ``rx``."""
