"""Sphinx extension of the book, for the docstrings autodoc renders on the API page (book/api.md):

- ``rolnn``'s docstrings write norms as ``|x|`` (plain text, as a reader of the source expects), which
  reStructuredText reads as substitution references: they are escaped outside literals;
- a ``rolnn`` name written as inline code anywhere in the book (``rolnn.core.model.ROLNN``) becomes a link to its
  entry on the API page (a Python cross-reference; one the page does not document stays plain code);
- a paper label after its kind (``eq. loss_RO_LNN``, ``Sec. method_part1``) becomes the number the paper prints,
  linked to the paper map, as in the chapters (``tools/make_paper_map.py``, whose table ``book/paper_labels.json``
  this reads).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

LITERAL = re.compile(r"(``.+?``|`[^`]+`)")
KIND_WORD = r"(?:eqs?\.|Eqs?\.|Sec\.|Secs\.|App\.|Figs?\.|Thm\.|Cor\.|Lemma|Prop\.|Conj\.|Remark)"
LABELS_FILE = Path(__file__).resolve().parents[1] / "paper_labels.json"


def _labels() -> dict[str, dict[str, str]]:
    return json.loads(LABELS_FILE.read_text()) if LABELS_FILE.is_file() else {}


def _target(label: str) -> str:
    return "pm-" + re.sub(r"[^a-z0-9_-]", "-", label.lower())


def _rewrite(line: str, labels: dict[str, dict[str, str]], pattern: re.Pattern | None,
             one: re.Pattern | None) -> str:
    def link_one(m: re.Match) -> str:
        label = m.group(1)
        return f":ref:`{labels[label]['number'] or label} <{_target(label)}>`"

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
    labels = _labels()
    names = "|".join(re.escape(k) for k in sorted(labels, key=len, reverse=True))
    label = rf"\*?(?:{names})\*?(?![\w-]|:\w)"
    pattern = re.compile(rf"{KIND_WORD}\s*\(?{label}(?:(?:,\s*|\s+and\s+){label})*") if labels else None
    one = re.compile(rf"(?<![\w:-])\*?({names})\*?(?![\w-]|:\w)") if labels else None

    def process(app, what, name, obj, options, lines: list[str]) -> None:  # noqa: ANN001 - Sphinx's hook
        lines[:] = [_rewrite(line, labels, pattern, one) for line in lines]

    app.connect("autodoc-process-docstring", process)
    app.connect("doctree-read", link_names)
    return {"parallel_read_safe": True}
