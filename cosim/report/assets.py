"""The JavaScript and CSS of the pages this package writes (the 3D animation, the study
report): plain files in static/, shipped in the wheel as package data and read each time a
page is written, so that they are read, linted and edited as what they are.

Each file is written inline, inside a <script> or <style> element of the page: the text
must not end that element early, which `inline` checks.
"""

from __future__ import annotations

from importlib import resources

STATIC = "static"

# The element each kind of file is written in, by suffix.
_ELEMENT = {".js": "script", ".css": "style"}


def static_text(name: str) -> str:
    """The text of static/<name> (UTF-8), from the installed package or the source tree."""
    return resources.files(__package__).joinpath(STATIC).joinpath(name).read_text(
        encoding="utf-8")


def inline(name: str) -> str:
    """static/<name> to be written inside its element (<script> for .js, <style> for .css).
    Raises ValueError where the text holds the element's end tag (or, in a script, "<!--"
    which changes how the browser looks for it): the rest of the file would become page."""
    suffix = name[name.rfind("."):]
    element = _ELEMENT.get(suffix)
    if element is None:
        raise ValueError(f"static/{name}: only {', '.join(_ELEMENT)} files are inlined")
    text = static_text(name)
    low = text.lower()
    if f"</{element}" in low or (element == "script" and "<!--" in low):
        raise ValueError(f"static/{name} holds '</{element}' or '<!--': written inside "
                         f"<{element}>, it would end the element early")
    return text
