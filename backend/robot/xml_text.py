"""Number and element formatting shared by the MJCF and URDF writers (plain strings, no MuJoCo)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable


def num(x: float) -> str:
    """Shortest text that reads back as the same float64 (full precision, no ``-0.0``)."""
    return repr(float(x) + 0.0)


def vec(xs: Iterable[float]) -> str:
    """Space-separated numbers, each at full precision."""
    return " ".join(num(x) for x in xs)


def sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    """Append a child element; a trailing underscore in a name escapes a keyword (``class_``)."""
    return ET.SubElement(parent, tag, {k.rstrip("_"): v for k, v in attrs.items()})


def to_text(root: ET.Element) -> str:
    """Indented XML text ending with a newline (stable, so exported files diff cleanly)."""
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"
