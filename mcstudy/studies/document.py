"""Typed results that are their JSON documents: :class:`Document`.

A study's result is a frozen dataclass deriving from :class:`Document` whose fields mirror
its document: one field per key, in the document's order, named as the key (or with the
key in the field's ``metadata["key"]`` where it is not an identifier), holding the
document's values (document units, in the field names). The report, the plots and the
command line read the fields; :meth:`Document.to_dict` builds the document where it is
written or printed, and :meth:`Document.from_dict` rebuilds the result from it (the
report's cache), losslessly: ``from_dict(json.loads(json.dumps(r.to_dict()))) == r``.
A study's figures class is what the report's step holds and reads by attribute, what
``--json`` prints and what the report's cache rebuilds.

Field types say how a value is stored: a :class:`Document` (a nested object), ``tuple``
(a JSON array, a tuple in the result; ``tuple[X, ...]`` holds each item as ``X``, e.g. a
tuple of documents or of tuples), ``dict`` (an object with free keys, e.g. group names;
``dict[str, X]`` holds each value as ``X``), or a plain JSON scalar. A field whose default
is None is an optional key: absent from the document while None (a field without a default
is always written, as null when None). :class:`Cases` holds the two cases of a comparison
(uncalibrated and calibrated).
"""

import dataclasses
import typing
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


def _key(f):
    return f.metadata.get("key", f.name)


def _dump(value):
    if isinstance(value, Document):
        return value.to_dict()
    if isinstance(value, tuple):
        return [_dump(v) for v in value]
    if isinstance(value, dict):
        return {k: _dump(v) for k, v in value.items()}
    return value


def _load(hint, value, typevars):
    """``value`` (parsed JSON) as the field type ``hint`` stores it."""
    hint = typevars.get(hint, hint)
    if value is None:
        return None
    args = typing.get_args(hint)
    if type(None) in args:                          # X | None
        (hint,) = [a for a in args if a is not type(None)]
        args = typing.get_args(hint)
    origin = typing.get_origin(hint) or hint
    if isinstance(origin, type) and issubclass(origin, Document):
        return origin._from_dict(value, dict(zip(origin.__parameters__, args)))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:         # tuple[X, ...]
            return tuple(_load(args[0], v, typevars) for v in value)
        return tuple(value)
    if origin is dict:
        if args:                                           # dict[str, X]
            return {k: _load(args[1], v, typevars) for k, v in value.items()}
        return dict(value)
    return value


@dataclass(frozen=True)
class Document:
    """Base of the typed results: :meth:`to_dict` and :meth:`from_dict` from the fields."""

    __parameters__ = ()

    def to_dict(self) -> dict:
        """The JSON-ready document: each field under its key, in field order (an
        optional field only when set)."""
        doc = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.default is None:
                continue
            doc[_key(f)] = _dump(value)
        return doc

    @classmethod
    def from_dict(cls, doc):
        """The result of a :meth:`to_dict` document (as parsed from its JSON)."""
        return cls._from_dict(doc, {})

    @classmethod
    def _from_dict(cls, doc, typevars):
        hints = typing.get_type_hints(cls)
        values = {f.name: _load(hints[f.name], doc[_key(f)], typevars)
                  for f in dataclasses.fields(cls) if f.init and _key(f) in doc}
        return cls(**values)


@dataclass(frozen=True)
class Cases(Document, Generic[T]):
    """One figure of the two cases of a comparison, uncalibrated and calibrated (a
    document's ``{"uncalibrated": ..., "calibrated": ...}``)."""

    uncalibrated: T
    calibrated: T

    #: the case names, in document order
    NAMES: typing.ClassVar[tuple] = ("uncalibrated", "calibrated")

    def case(self, name):
        """The figure of the case ``name`` (``uncalibrated`` or ``calibrated``)."""
        if name not in self.NAMES:
            raise KeyError(name)
        return getattr(self, name)
