"""Typestores of bags: the definitions a bag embeds first, the shipped ones for the rest, cached.

Building a typestore generates a (de)serialiser class per type, which is most of the cost of
opening a small bag; :func:`build_typestore` reuses the store of a bag with the same definitions and
:func:`shipped_typestore` builds the shipped one (:func:`panos.data.msgs.make_typestore`) once per
process.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from panos.data.msgs import make_typestore


@dataclass
class Connection:
    """A connection as rosbags' readers and this package's scanners describe it."""

    key: Any
    topic: str
    msgtype: str
    msgdef: MessageDefinition


def normalize_msgtype(name: str) -> str:
    """``pkg/Name`` (ROS 1) → ``pkg/msg/Name`` (rosbags' internal name)."""
    parts = name.split("/")
    return name if len(parts) != 2 else f"{parts[0]}/msg/{parts[1]}"


def build_typestore(
    conns: Collection[Connection],
    fallback: Callable[[], Typestore],
    warnings: list[str],
    embedded: Typestore | None = None,
    shipped_key: object = None,
) -> Typestore:
    """Types embedded in the bag first, then the shipped ones for every type still unknown.

    Args:
        conns: the bag's connections (their definitions are parsed unless ``embedded`` is given).
        fallback: builds the shipped typestore; only called when a connection's type is not embedded
            (building a typestore generates a class per type, which is most of opening a small bag).
        warnings: receives a line per unusable definition.
        embedded: a typestore already built from the bag's definitions (``AnyReader``'s).
        shipped_key: identifies ``fallback``; when given, the store is cached by it and the bag's
            definitions, and a later bag with the same definitions gets the same store.
    """
    key = (shipped_key, tuple(sorted({(c.msgtype, str(c.msgdef.format), c.msgdef.data) for c in conns})))
    cached = _STORES.get(key) if shipped_key is not None else None
    if cached is not None:
        # Same definitions as a bag read before: reuse its typestore, whose (de)serialisers are
        # already generated (generating them is most of the cost of opening a small bag).
        return cached
    warned = len(warnings)
    if embedded is not None:
        store = embedded
    else:
        typs: dict[str, Any] = {}
        for conn in conns:
            fmt, data = conn.msgdef.format, conn.msgdef.data
            if fmt == MessageDefinitionFormat.NONE or not data:
                continue
            try:
                if fmt == MessageDefinitionFormat.MSG:
                    typs.update(get_types_from_msg(data, conn.msgtype))
                else:
                    sep = "=" * 80 + "\n"
                    if data.startswith(f"{sep}IDL: "):
                        for part in data.split(sep)[1:]:
                            typs.update(get_types_from_idl(part.split("\n", 1)[1]))
                    else:
                        typs.update(get_types_from_idl(data))
            except Exception as exc:  # a broken embedded definition: the shipped one may still do
                warnings.append(
                    f"embedded definition of {conn.msgtype} unusable ({exc}); using the shipped one"
                )
        store = get_typestore(Stores.EMPTY)
        try:
            store.register(typs)
        except Exception as exc:
            warnings.append(f"embedded definitions inconsistent ({exc}); using the shipped ones")
            store = get_typestore(Stores.EMPTY)
    if any(c.msgtype not in store.fielddefs for c in conns):
        shipped = fallback()
        store.register({k: v for k, v in shipped.fielddefs.items() if k not in store.fielddefs})
    if shipped_key is not None and len(warnings) == warned:  # only stores built without trouble
        if len(_STORES) >= 16:
            _STORES.pop(next(iter(_STORES)))
        _STORES[key] = store
    return store


#: Typestores by (shipped fallback, the definitions they were built from); see :func:`build_typestore`.
_STORES: dict[tuple[object, tuple[tuple[str, str, str], ...]], Typestore] = {}


@functools.lru_cache(maxsize=8)
def shipped_typestore(ros2: bool, flavour: str | None) -> Typestore:
    """The shipped typestore, built once per process (bags of one run share it)."""
    return make_typestore(ros2, flavour)  # type: ignore[arg-type]
