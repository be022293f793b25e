"""Sphinx extension of the book, for the docstrings autodoc renders on the API page (book/api.md):

- ``rolnn``'s docstrings write norms as ``|x|`` (plain text, as a reader of the source expects), which
  reStructuredText reads as substitution references: they are escaped outside literals;
- a ``rolnn`` name written as inline code anywhere in the book (``rolnn.core.model.ROLNN``) becomes a link to its
  entry on the API page (a Python cross-reference; one the page does not document stays plain code);
- a paper label after its kind (``eq. loss_RO_LNN``, ``Sec. method_part1``) becomes the number the paper prints,
  linked to the paper map, as in the chapters (with the label table, kind words and link targets of
  ``tools/make_paper_map.py``).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
from make_paper_map import KIND_WORD, paper_labels, target  # noqa: E402 - the map's own definitions

sys.path.pop(0)

LITERAL = re.compile(r"(``.+?``|`[^`]+`)")


def _rewrite(line: str, labels: dict[str, dict[str, str]], pattern: re.Pattern | None,
             one: re.Pattern | None) -> str:
    def link_one(m: re.Match) -> str:
        label = m.group(1)
        return f":ref:`{labels[label]['number'] or label} <{target(label)}>`"

    def link_run(m: re.Match) -> str:  # "eq. a", "Secs. a, b and c": every label of the run
        return one.sub(link_one, m.group(0))

    parts = LITERAL.split(line)
    out = []
    for i, part in enumerate(parts):
        if i % 2:
            out.append(part)
            continue
        part = part.replace("|", r"\|")
        out.append(pattern.sub(link_run, part) if pattern else part)
    return "".join(out)


NAME = re.compile(r"rolnn(?:\.\w+)+")


def link_names(app, doctree) -> None:  # noqa: ANN001 - Sphinx's hook
    """Every inline literal that is a ``rolnn`` name becomes a cross-reference to its API entry."""
    from docutils import nodes
    from sphinx import addnodes

    for lit in list(doctree.findall(nodes.literal)):
        text = lit.astext()
        if not NAME.fullmatch(text) or isinstance(lit.parent, (addnodes.pending_xref, nodes.reference)):
            continue
        ref = addnodes.pending_xref("", refdomain="py", reftype="obj", reftarget=text, refexplicit=True,
                                    refwarn=False, refdoc=app.env.docname)
        lit.replace_self(ref)
        ref += lit


def setup(app):  # noqa: ANN001, ANN201 - Sphinx's entry point
    labels = paper_labels(refresh=False)
    names = "|".join(re.escape(k) for k in sorted(labels, key=len, reverse=True))
    label = rf"\*?(?:{names})\*?(?![\w-]|:\w)"
    pattern = re.compile(rf"{KIND_WORD}\s*\(?{label}(?:(?:,\s*|\s+and\s+){label})*") if labels else None
    one = re.compile(rf"(?<![\w:-])\*?({names})\*?(?![\w-]|:\w)") if labels else None

    def process(app, what, name, obj, options, lines: list[str]) -> None:  # noqa: ANN001 - Sphinx's hook
        lines[:] = [_rewrite(line, labels, pattern, one) for line in lines]

    app.connect("autodoc-process-docstring", process)
    app.connect("doctree-read", link_names)
    return {"parallel_read_safe": True}
