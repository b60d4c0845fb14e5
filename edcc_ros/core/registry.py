"""A name -> item registry with a decorator and a clear error for unknown names.

The core keeps several such tables (environments, plants, passivation methods, scenarios).
:class:`Registry` is one of them: a ``dict`` (so ``tuple(REGISTRY)``, ``in`` and ``items()``
work as before), filled by :meth:`Registry.register` (a class decorator that refuses a name
registered twice) or :meth:`Registry.add`, and read by :meth:`Registry.lookup`, which names
the choices when the key is unknown.
"""

from __future__ import annotations

from typing import Callable, Generic, Hashable, Iterable, TypeVar

from edcc_ros.core.validation import ParameterError

K = TypeVar('K', bound=Hashable)
V = TypeVar('V')
_C = TypeVar('_C')


class Registry(dict[K, V], Generic[K, V]):
    """Items by key, in registration order.

    :param what: what an item is, for the error messages (``'Cartesian environment'``).
    :param key: the key of a class registered with :meth:`register` (for example its
        ``kind``); None if items are only added with :meth:`add`.
    """

    def __init__(self, what: str, key: Callable[[V], K] | None = None,
                 items: Iterable[tuple[K, V]] = ()) -> None:
        super().__init__()
        self.what = what
        self._key = key
        for k, v in items:
            self.add(k, v)

    def add(self, key: K, item: V) -> V:
        """Register ``item`` under ``key``; a key registered twice is a programming error."""
        if key in self:
            raise ValueError(f'{self.what} {key!r} registered twice')
        self[key] = item
        return item

    def register(self, cls: _C) -> _C:
        """Class decorator: register ``cls`` under its key."""
        if self._key is None:
            raise TypeError(f'the {self.what} registry has no key function')
        self.add(self._key(cls), cls)  # type: ignore[arg-type]
        return cls

    def lookup(self, key: K) -> V:
        """The item registered under ``key``, or a one-line :class:`ParameterError` that
        lists the choices."""
        try:
            return self[key]
        except KeyError:
            raise ParameterError(f'unknown {self.what} {key!r}; expected one of '
                                 f'{", ".join(str(k) for k in self)}') from None
