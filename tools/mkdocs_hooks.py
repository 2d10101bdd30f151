"""MkDocs hooks for the documentation site (``mkdocs.yml``, ``hooks:``).

The docstrings cross-reference in Sphinx's roles (``:class:`Shield```, ``:func:`...```), which
mkdocstrings renders as Markdown: the role's name stays in the text before the code span. This hook
drops it, leaving the code span.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|obj|exc|const):(?=<code>)")


def on_post_page(output: str, page, config) -> str:
    return _ROLE.sub("", output)
