"""Registries: what users extend (model variants, samplers, metrics, baselines), declared once.

``REG = Registry("sampler")``; ``REG.register("name", fn, label="...", key=value, ...)``.
Everything else reads the registry:
CLI choices (``list(REG)``), ``result.json`` keys, tables, the report. An unknown name is a
``ValueError`` that lists the known ones.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from kagt_jax.errors import UserError


@dataclass(frozen=True)
class Entry:
    """One declaration: ``name``, ``fn`` (may be None for pure data), ``label`` (tables,
    help texts) and ``params`` (whatever the kind needs: defaults, flags)."""

    name: str
    fn: Callable | None
    label: str
    params: dict = field(default_factory=dict)

    def __getattr__(self, key: str) -> Any:
        try:
            return self.params[key]
        except KeyError:
            raise AttributeError(key) from None


_GENERATION = [0]  # bumped by every declaration or removal, in any registry


def generation() -> int:
    """A number that changes whenever any registry changes: part of the key of every cached
    compiled program that looks an entry up by name (``cached_by_declarations``), so that a
    sampler, metric, baseline or variant declared anew gets a program of its own."""
    return _GENERATION[0]


def cached_by_declarations(maxsize: int):
    """``functools.lru_cache(maxsize)`` whose key also holds ``generation()``."""

    def deco(fn):
        cached = functools.lru_cache(maxsize)(lambda gen, *args, **kw: fn(*args, **kw))

        @functools.wraps(fn)
        def call(*args, **kw):
            return cached(generation(), *args, **kw)

        call.cache_clear = cached.cache_clear
        call.cache_info = cached.cache_info
        return call

    return deco


class Registry(Mapping):
    """An ordered name -> ``Entry`` map; iteration yields the names in declaration order."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def register(self, name: str, fn: Callable | None = None, *, label: str = "",
                 **params):
        """Declare ``name``; returns ``fn``."""
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is declared twice")
        self._entries[name] = Entry(name, fn, label or name, dict(params))
        _GENERATION[0] += 1
        return fn

    def unregister(self, name: str) -> None:
        """Remove ``name`` (a plug-in's or a test's own declaration; unknown: ``ValueError``)."""
        self[name]  # noqa: B018  (raises the usual error for an unknown name)
        del self._entries[name]
        _GENERATION[0] += 1

    def __getitem__(self, name: str) -> Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise UserError(f"unknown {self.kind} {name!r}; expected one of "
                             f"{', '.join(self._entries)}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._entries)})"
