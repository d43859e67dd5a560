"""A MkDocs hook: the docstrings' reStructuredText roles read as plain code in the API pages.

The package's docstrings cross-reference with Sphinx roles (``:class:`Study```,
``:func:`~vprsearch.study.trial_seed```). mkdocstrings renders them as Markdown, where a
role shows as literal text before the code span (":class: Study"). This hook, run on
each page's HTML, drops the role and, as Sphinx does for a leading ``~``, keeps only the
last dotted component. Only text directly before a ``<code>`` element is touched.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const|ref):(?=<code>)")
_TILDE = re.compile(r"<code>~(?:[\w]+\.)*([\w]+)</code>")


def on_page_content(html: str, **kwargs: object) -> str:
    """The page's HTML with the roles taken out (``:class:<code>X</code>`` -> ``<code>X</code>``)."""
    return _TILDE.sub(r"<code>\1</code>", _ROLE.sub("", html))
