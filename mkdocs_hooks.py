"""mkdocs hooks of the documentation site (mkdocs.yml ``hooks:``).

The docstrings name other objects with Sphinx roles (``:class:`Arm```, ``:meth:`~x.y```),
which pydoc and IDEs show as they are; on the site each becomes plain code, the text a
reader expects: the role is dropped, and a name with a leading ``~`` shows its last part,
as Sphinx renders it.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|data|mod|attr|exc|obj|const):"
                   r"<code>(~?)([^<]*)</code>")


def _code(m: re.Match) -> str:
    name = m.group(2)
    if m.group(1):
        name = name.rsplit(".", 1)[-1]
    return f"<code>{name}</code>"


def on_page_content(html: str, **kwargs) -> str:
    """The page's HTML with every Sphinx role shown as code."""
    return _ROLE.sub(_code, html)
