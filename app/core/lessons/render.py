"""A lesson's text as HTML: Markdown, with ``$...$`` (inline) and ``$$...$$`` (display)
equations turned into MathML, which the browser renders natively (no script or font
assets)."""

from __future__ import annotations

import re

_MATH = re.compile(r"\$\$(.+?)\$\$|\$([^$\n]+?)\$", re.S)


def render(text: str) -> str:
    """Markdown to HTML, with $...$ and $$...$$ turned into MathML."""
    from latex2mathml.converter import convert
    from markdown_it import MarkdownIt

    maths: list[str] = []

    def keep(m: re.Match[str]) -> str:
        display = m.group(1) is not None
        src = (m.group(1) or m.group(2)).strip()
        try:
            html = convert(src, display="block" if display else "inline")
        except Exception:  # a formula latex2mathml cannot read: show its source
            html = f"<code>{src}</code>"
        maths.append(html)
        return f"MATHxx{len(maths) - 1}xxMATH"

    protected = _MATH.sub(keep, text)
    html = MarkdownIt("commonmark", {"html": False}).enable("table").render(protected)
    html = re.sub(r"<p>MATHxx(\d+)xxMATH</p>", lambda m: maths[int(m.group(1))], html)
    return re.sub(r"MATHxx(\d+)xxMATH", lambda m: maths[int(m.group(1))], html)
