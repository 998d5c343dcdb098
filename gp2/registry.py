"""Name -> builder registries for models, datasets, losses and metrics.

A miss lists every known name and the closest one, so a typo in a config is a one-line fix.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    """A named table of builders filled by the ``@REGISTRY.register(name)`` decorator."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str | None = None) -> Callable[[T], T]:
        """Decorator adding ``obj`` under ``name`` (default: ``obj.__name__``)."""

        def decorator(obj: T) -> T:
            key = name or getattr(obj, "__name__", None)
            if not key:
                raise ValueError(f"cannot register an unnamed {self.kind}; pass name=")
            if key in self._entries and self._entries[key] is not obj:
                raise KeyError(f"{self.kind} {key!r} is already registered")
            self._entries[key] = obj
            return obj

        return decorator

    def get(self, name: str) -> T:
        """The entry registered as ``name``; ``KeyError`` listing the known names otherwise."""
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(self._miss_message(name)) from None

    def build(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Call the builder registered as ``name`` with the given arguments."""
        return self.get(name)(*args, **kwargs)  # type: ignore[operator]

    def names(self) -> list[str]:
        """All registered names, sorted."""
        return sorted(self._entries)

    def _miss_message(self, name: str) -> str:
        close = difflib.get_close_matches(str(name), self._entries, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        known = ", ".join(self.names()) or "(none registered)"
        return f"unknown {self.kind} {name!r}.{hint} Known {self.kind}s: {known}"

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self._entries)


MODELS: Registry[Callable[..., Any]] = Registry("model")
DATASETS: Registry[Any] = Registry("dataset")
LOSSES: Registry[Callable[..., Any]] = Registry("loss")
METRICS: Registry[Callable[..., Any]] = Registry("metric")
