"""What fuzz targets share: an example budget, and strategies for loaders of YAML documents.

:func:`budget` caps examples under the dev and CI hypothesis profiles and leaves the count to a
long ``fuzz`` profile (``make fuzz``). For loaders (configs, scenarios, specs): arbitrary values reach the first checks only; a valid document with a few nodes replaced reaches
the checks deep inside it. :func:`yaml_values` draws YAML-like values, :func:`mutated_documents`
replaces random nodes of given documents with them, and :func:`damaged_texts` flips, cuts and
inserts bytes in given file texts.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from hypothesis import settings
from hypothesis import strategies as st

__all__ = [
    "budget",
    "damaged_texts",
    "document_paths",
    "mutated_documents",
    "replaced",
    "yaml_values",
]


def budget(examples: int) -> settings:
    """``examples`` under the dev and ci profiles; the profile's own count under ``fuzz``."""
    if os.environ.get("HYPOTHESIS_PROFILE") == "fuzz":
        return settings(deadline=None)
    return settings(max_examples=min(examples, settings().max_examples), deadline=None)


def yaml_values(words: Sequence[str] = ()) -> st.SearchStrategy[Any]:
    """Scalars (huge integers and NaN included, and ``words`` the loader knows) in small lists
    and mappings."""
    scalars = (
        st.none()
        | st.booleans()
        | st.integers()
        | st.integers(min_value=-(10**400), max_value=10**400)
        | st.floats()
        | st.text(max_size=12)
    )
    if words:
        scalars = scalars | st.sampled_from(list(words))
    return st.recursive(
        scalars,
        lambda children: (
            st.lists(children, max_size=4)
            | st.dictionaries(
                scalars.filter(lambda v: not isinstance(v, float)), children, max_size=4
            )
        ),
        max_leaves=12,
    )


def document_paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path to a node of a document (the root is ``()``)."""
    found = [prefix]
    if isinstance(node, dict):
        for key, child in node.items():
            found += document_paths(child, (*prefix, key))
    elif isinstance(node, list):
        for index, child in enumerate(node):
            found += document_paths(child, (*prefix, index))
    return found


def replaced(document: Any, path: tuple[Any, ...], value: Any) -> Any:
    """A copy of ``document`` with the node at ``path`` replaced by ``value``."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(document, dict):
        return {k: replaced(v, rest, value) if k == head else v for k, v in document.items()}
    return [replaced(v, rest, value) if i == head else v for i, v in enumerate(document)]


def mutated_documents(
    documents: Sequence[Any], values: st.SearchStrategy[Any]
) -> st.SearchStrategy[Any]:
    """One of ``documents`` with one to three nodes replaced by ``values``."""

    @st.composite
    def mutated(draw: st.DrawFn) -> Any:
        document = draw(st.sampled_from(list(documents)))
        for _ in range(draw(st.integers(1, 3))):
            path = draw(st.sampled_from(document_paths(document)))
            document = replaced(document, path, draw(values))
        return document

    return mutated()


def damaged_texts(texts: Sequence[bytes]) -> st.SearchStrategy[bytes]:
    """Arbitrary bytes, or one of ``texts`` with bytes flipped, cut or inserted (YAML syntax
    among the insertions, anchors and aliases included)."""

    @st.composite
    def damaged(draw: st.DrawFn) -> bytes:
        if draw(st.booleans()):
            return draw(st.binary(max_size=200))
        raw = bytearray(draw(st.sampled_from(list(texts))))
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(0, len(raw)))
            action = draw(st.sampled_from(["flip", "cut", "insert"]))
            if action == "flip" and at < len(raw):
                raw[at] ^= 1 << draw(st.integers(0, 7))
            elif action == "cut":
                del raw[at : at + draw(st.integers(1, 40))]
            else:
                raw[at:at] = draw(
                    st.binary(max_size=6)
                    | st.sampled_from([b": ", b"\n  ", b"[", b"{", b"&a ", b"*a"])
                )
        return bytes(raw)

    return damaged()
