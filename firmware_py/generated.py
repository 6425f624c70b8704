"""Generated code made readable where it runs: one compiler for every generated source.

`compile_source` compiles a generated module's source under a readable file name such as
``<torquecomp-generated decode ENG_1>``, puts the source into `linecache` (so a traceback, pdb
or a profiler shows the generated line) and records it in a registry that `sources` lists and
``torquecomp dbc show-code`` prints. The name is only the code object's file name: the generated
functions are exactly what ``exec`` of the source makes, with no wrapper around them.

The cache entry has no modification time, which `linecache.checkcache` leaves alone. A second
source under a name already taken gets ``#2``, ``#3`` … appended; compiling the same source
under the same kind and name again reuses the entry, so a codec rebuilt on every reload does
not grow the registry.
"""

from __future__ import annotations

import linecache
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

_PREFIX = "<torquecomp-generated"


@dataclass(frozen=True, slots=True)
class GeneratedSource:
    """One registered source: what generated it (`kind`, e.g. ``decode``), for what (`name`,
    e.g. a message), its file name in tracebacks and `linecache`, and the text."""

    kind: str
    name: str
    filename: str
    source: str


#: File name -> registered source, in registration order.
_REGISTRY: dict[str, GeneratedSource] = {}
#: (kind, name, source) -> file name (the same source is registered once).
_BY_SOURCE: dict[tuple[str, str, str], str] = {}


def _filename(kind: str, name: str, source: str) -> str:
    known = _BY_SOURCE.get((kind, name, source))
    if known is not None:
        return known
    base = f"{_PREFIX} {kind} {name}" if name else f"{_PREFIX} {kind}"
    filename = f"{base}>"
    n = 1
    while filename in _REGISTRY:
        n += 1
        filename = f"{base} #{n}>"
    _REGISTRY[filename] = GeneratedSource(kind, name, filename, source)
    _BY_SOURCE[(kind, name, source)] = filename
    return filename


def compile_source(source: str, kind: str, name: str, namespace: dict[str, Any]) -> dict[str, Any]:
    """Compile `source`, register it (file name ``<torquecomp-generated KIND NAME>``), run it in
    `namespace` (its constants) and return the namespace, which now holds what it defined."""
    filename = _filename(kind, name, source)
    # (size, mtime, lines, fullname); mtime None: checkcache keeps the entry
    linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
    exec(compile(source, filename, "exec"), namespace)
    return namespace


def sources(kind: str | None = None, name: str | None = None) -> list[GeneratedSource]:
    """The registered sources (of one `kind` and/or `name`), in registration order."""
    return [
        s for s in _REGISTRY.values() if (kind is None or s.kind == kind) and (name is None or s.name == name)
    ]


def source_of(function: Callable[..., Any]) -> GeneratedSource | None:
    """The registered source `function` was compiled from (by its code's file name), or None."""
    code = getattr(function, "__code__", None)
    return _REGISTRY.get(code.co_filename) if code is not None else None
