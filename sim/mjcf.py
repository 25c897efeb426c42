"""Tiny MJCF writer: one element per call, numbers formatted once."""

from __future__ import annotations

from collections.abc import Iterable


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, Iterable) and not isinstance(v, str):
        return " ".join(_value(float(x) if not isinstance(x, str) else x) for x in v)
    return str(v)


def el(tag: str, *children: str, **attrs: object) -> str:
    """``<tag a="1" ...>children</tag>``; a trailing underscore in a name is dropped
    (``class_`` -> ``class``) and None values are left out."""
    text = " ".join(f'{k.rstrip("_")}="{_value(v)}"' for k, v in attrs.items() if v is not None)
    head = f"<{tag} {text}" if text else f"<{tag}"
    if not children:
        return head + "/>"
    return head + ">" + "".join(children) + f"</{tag}>"
