"""The 3D lab's page: viser's client page with the lab's script and stylesheet added.

``static/lab.js`` makes number boxes apply whole values (Enter or blur), keeps the plots'
time axis on their data, and reads the view mode from the address (``?view=projector``);
``static/lab.css`` sizes the boxes and the projector's type. Both load before viser's own
bundle, so their event listeners run first.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import viser

VISER_PAGE = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
ADDITIONS = ('<link rel="stylesheet" href="/static/lab.css">'
             '<script src="/static/lab.js"></script>')


@lru_cache(maxsize=1)
def lab_page_html() -> str:
    """The page served at /lab/ (read once)."""
    html = VISER_PAGE.read_text(encoding="utf-8")
    if "<head>" not in html:
        raise RuntimeError(f"{VISER_PAGE} has no <head>: cannot add the lab's script")
    return html.replace("<head>", "<head>" + ADDITIONS, 1)
