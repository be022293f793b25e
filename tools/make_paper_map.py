"""Write book/paper_map.md: every label of the paper (``\\label{...}`` in its LaTeX source) that the book refers to,
with the code that implements it (found in the docstrings of ``rolnn/``) and the chapters that show it; and turn the
labels in the executed notebooks' text (written ``*label*``) into links to that page. Run at every book build.

``python tools/make_paper_map.py [executed notebooks ...]`` (default: book/executed/*.ipynb).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_DIR = ROOT.parent / "shared" / "paper"
PAPER = sorted(PAPER_DIR.glob("*.txt")) + sorted(PAPER_DIR.glob("*.tex"))
KIND_WORD = r"(?:eqs?\.|Eqs?\.|Sec\.|Secs\.|App\.|Figs?\.|Thm\.|Cor\.|Lemma|Prop\.|Conj\.|Remark|caption of)"


def target(label: str) -> str:
    """The book's target name of a paper label (Sphinx labels: lower case, no colons)."""
    return "pm-" + re.sub(r"[^a-z0-9_-]", "-", label.lower())


PREFIXES = {"eq": "eq.", "sec": "Sec.", "fig": "Fig.", "appendix": "App.", "thm": "Thm.", "cor": "Cor.",
            "prop": "Prop.", "conj": "Conj.", "remark": "Remark", "lem": "Lemma", "def": "Def.", "tab": "Table"}


LABELS_FILE = ROOT / "book" / "paper_labels.json"
"""The paper's labels with their printed numbers, committed: the map and the links work where the paper's source is
not next to the repository (a clean clone, CI). Refreshed from the source at every build where it is."""

ROMAN = ("", "I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X", "XI", "XII")
ALPHA = " ABCDEFGHIJKLMNOPQRSTUVWXYZ"
THEOREMS = {"theorem": "Thm.", "proposition": "Prop.", "corollary": "Cor.", "remark": "Remark", "conjecture": "Conj.",
            "lemma": "Lemma", "definition": "Def."}
EQUATIONS = ("equation", "align", "gather", "multline", "eqnarray")
TOKEN = re.compile(r"\\(?:(sub)?(sub)?section(\*?)\{|appendix\b|begin\{(\w+\*?)\}|end\{(\w+\*?)\}|label\{([^}]+)\}|"
                   r"caption\b|nonumber\b|notag\b|\\)")


def number_labels(tex: str) -> dict[str, dict[str, str]]:
    """Every ``\\label`` of an IEEEtran LaTeX source -> its kind (``eq.``, ``Fig.``, ``Sec.``, ``App.``, ``Thm.``, ...)
    and the number the compiled paper prints: equations numbered through the document, one per row of an
    ``align``-like environment (rows split by ``\\\\`` outside nested environments) unless ``\\nonumber``/``\\notag``;
    sections in Roman numerals with lettered subsections (II-A, II-A1); appendix subsections A, B, ...; figures and
    tables after their caption; each theorem-like environment its own counter (``\\newtheorem`` without a shared
    counter, as in the paper). Comments are ignored."""
    tex = re.sub(r"(?<!\\)%.*", "", tex)
    sec = [0, 0, 0]
    appendix = False
    eq = fig = tab = 0
    thm: dict[str, int] = {}
    stack: list[str] = []
    row_label: list[str] = []  # labels of the current numbered-environment row
    row_numbered = [True]
    current: tuple[str, str] | None = None  # (kind, number) a \label refers to
    out: dict[str, dict[str, str]] = {}

    def section_number(depth: int) -> str:
        if appendix:
            head = ALPHA[sec[1]] if sec[1] else "?"
            return head + (str(sec[2]) if depth == 2 else "")
        base = ROMAN[sec[0]] if sec[0] < len(ROMAN) else str(sec[0])
        return base + (f"-{ALPHA[sec[1]]}" if depth >= 1 else "") + (str(sec[2]) if depth == 2 else "")

    def close_row(last: bool = False) -> None:
        """End a row: a numbered one takes the next number with its labels; an unnumbered one passes its labels on
        to the next numbered row of the environment (as the authors mean: the label of a multi-row equation)."""
        nonlocal eq
        if row_numbered[0]:
            eq += 1
            for lab in row_label:
                out[lab] = {"kind": "eq.", "number": f"({eq})"}
            row_label.clear()
        elif last:
            row_label.clear()
        row_numbered[0] = True

    def equation_env() -> str | None:
        """The innermost equation-like environment open (numbered or starred), if any."""
        return next((e for e in reversed(stack) if e.rstrip("*") in EQUATIONS), None)

    for m in TOKEN.finditer(tex):
        text = m.group(0)
        if text.startswith("\\appendix"):
            appendix, sec = True, [0, 0, 0]
        elif m.group(3) is not None:
            if m.group(3) == "*":
                continue
            depth = (m.group(1) is not None) + (m.group(2) is not None)
            sec[depth] += 1
            sec[depth + 1:] = [0] * (2 - depth)
            current = ("App." if appendix else "Sec.", section_number(depth))
        elif m.group(4):
            env = m.group(4)
            if env in EQUATIONS and equation_env() is None:
                row_label.clear()
                row_numbered[0] = True
            elif env.rstrip("*") in ("figure", "table"):
                current = None
            elif env in THEOREMS:
                thm[env] = thm.get(env, 0) + 1
                current = (THEOREMS[env], str(thm[env]))
            stack.append(env)
        elif m.group(5):
            env = m.group(5)
            if stack and stack[-1] == env:
                stack.pop()
                if env in EQUATIONS and equation_env() is None:
                    close_row(last=True)
        elif m.group(6):
            label, env = m.group(6), equation_env()
            if env is not None:
                if env.endswith("*"):  # a label in an unnumbered display: the paper prints no number for it
                    out[label] = {"kind": "eq.", "number": ""}
                else:
                    row_label.append(label)
            elif current:
                out[label] = {"kind": current[0], "number": current[1]}
        elif text.startswith("\\caption"):
            env = next((e.rstrip("*") for e in reversed(stack) if e.rstrip("*") in ("figure", "table")), None)
            if env == "figure":
                fig += 1
                current = ("Fig.", str(fig))
            elif env == "table":
                tab += 1
                current = ("Table", ROMAN[tab] if tab < len(ROMAN) else str(tab))
        elif text in ("\\nonumber", "\\notag"):
            row_numbered[0] = False
        elif text == "\\\\" and stack and stack[-1] in ("align", "gather", "eqnarray"):
            close_row()  # a new row of a numbered multi-row environment (not inside a nested aligned or cases)
    order = {lab: i for i, lab in enumerate(re.findall(r"\\label\{([^}]+)\}", tex))}
    ranked = sorted(out.items(), key=lambda x: order.get(x[0], 0))
    return {lab: {**entry, "order": order.get(lab, 0)} for lab, entry in ranked}


def paper_labels(refresh: bool = True) -> dict[str, dict[str, str]]:
    """The paper's labels as the book writes them (without the ``eq:``, ``fig:``, ... prefix) -> their kind and
    number: from the LaTeX source next to the repository (``../shared/paper``), which also refreshes
    :data:`LABELS_FILE`, else from that committed file."""
    if PAPER:
        numbered: dict[str, dict[str, str]] = {}
        for path in PAPER:
            numbered.update(number_labels(path.read_text(errors="replace")))
        out = {}
        for full, entry in numbered.items():
            prefix, _, name = full.partition(":")
            key = name if name and prefix in PREFIXES else full
            out.setdefault(key, {**entry, "label": full})
        if refresh:
            LABELS_FILE.write_text(json.dumps(dict(sorted(out.items())), indent=1) + "\n")
        return out
    return json.loads(LABELS_FILE.read_text()) if LABELS_FILE.is_file() else {}


def _owner(module: str, lines: list[str], i: int) -> str:
    """The object line ``i`` of a module's source belongs to: its top-level function or class, or ``Class.method``
    for a method (a nested function counts as its top-level function); the module itself above any definition.
    A package's ``__init__`` is the package."""
    module = module.removesuffix(".__init__")
    method = None
    for j in range(i, -1, -1):
        m = re.match(r"(\s*)(def|class)\s+(\w+)", lines[j])
        if not m:
            continue
        if not m.group(1):
            if m.group(2) == "class" and method:
                return f"{module}.{m.group(3)}.{method}"
            return f"{module}.{m.group(3)}"
        if method is None and m.group(2) == "def" and len(m.group(1)) == 4:
            method = m.group(3)
    return module


def implementations(labels: set[str]) -> dict[str, list[str]]:
    """label -> the functions and classes of rolnn whose docstrings or comments name it."""
    found: dict[str, list[str]] = {}
    for path in sorted((ROOT / "rolnn").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        lines = path.read_text().split("\n")
        for i, line in enumerate(lines):
            for label in labels:
                if re.search(rf"{KIND_WORD}\s*\(?\*?{re.escape(label)}(?![\w-]|:\w)", line):
                    owner = _owner(module, lines, i)
                    found.setdefault(label, [])
                    if owner not in found[label]:
                        found[label].append(owner)
    return found


def chapters(labels: set[str], notebooks: list[Path]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for nb in notebooks:
        text = nb.read_text(errors="replace")
        for label in labels:
            if re.search(rf"\*{re.escape(label)}\*|{KIND_WORD}\s*\(?\*?{re.escape(label)}(?![\w-]|:\w)|"
                         rf"<{re.escape(target(label))}>`", text):  # already linked by an earlier run
                out.setdefault(label, []).append(nb.stem)
    return out


def reference(label: str, entry: dict[str, str]) -> str:
    """How the chapters' text shows a paper label: its printed number linked to the map (``(10)``, ``5``, ``V-A``),
    or the label itself where the paper prints none."""
    return f"{{ref}}`{entry['number'] or label} <{target(label)}>`"


LABEL = r"(?<![\w*])\*([A-Za-z][\w:\-]*)\*(?![\w*])"
_ONE = r"\*[A-Za-z][\w:\-]*\*"
LABEL_IN_TEXT = re.compile(KIND_WORD + r"[\s(~]*" + _ONE + r"(?:(?:,\s*|\s+and\s+|\s+to\s+)" + _ONE + r")*(?![\w*])")
"""A paper label as the chapters write it: ``*label*`` after its kind (``eq.``, ``Fig.``, ``Sec.``, ...), or a list
of them (``eqs. *a*, *b* and *c*``); an emphasised word elsewhere is left alone."""


def link_labels(nb_path: Path, labels: dict[str, dict[str, str]]) -> int:
    """Replace ``*label*`` in the markdown cells, the Markdown outputs and the figure captions
    (``mystnb.figure.caption``) of an executed notebook by its number, linked to the paper map. Returns the number
    of references linked."""
    nb = json.loads(nb_path.read_text())
    n = 0

    def one(m: re.Match) -> str:
        nonlocal n
        label = m.group(1)
        if label not in labels:
            return m.group(0)
        n += 1
        return reference(label, labels[label])

    def repl(m: re.Match) -> str:
        return re.sub(LABEL, one, m.group(0))

    for cell in nb["cells"]:
        if cell["cell_type"] == "markdown":
            cell["source"] = LABEL_IN_TEXT.sub(repl, "".join(cell["source"]))
        for out in cell.get("outputs", []):  # tables and text the library writes (display(Markdown(...)))
            md = out.get("data", {}).get("text/markdown")
            if md is not None:
                out["data"]["text/markdown"] = LABEL_IN_TEXT.sub(repl, "".join(md))
        figure = cell.get("metadata", {}).get("mystnb", {}).get("figure", {})
        if figure.get("caption"):
            figure["caption"] = LABEL_IN_TEXT.sub(repl, figure["caption"])
    nb_path.write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n")
    return n


GROUPS = (("Sections and appendices", ("Sec.", "App.")), ("Equations", ("eq.",)),
          ("Figures and tables", ("Fig.", "Table")),
          ("Propositions, theorems, corollaries, remarks, conjectures",
           ("Prop.", "Thm.", "Cor.", "Remark", "Conj.", "Lemma", "Def.")))


def map_page(labels: dict[str, dict[str, str]], impl: dict[str, list[str]], shown: dict[str, list[str]]) -> str:
    """book/paper_map.md: every label of the paper, grouped by kind in the paper's order, with its printed number, the
    code of ``rolnn`` that implements it and the chapters that show it (each entry the target of the links)."""
    lines = ["# Paper map", "",
             "Every label of the paper, with the number the paper prints, the code of `rolnn` that implements it (the",
             "functions and classes whose docstrings name it, each linked to its documentation and source in",
             "{doc}`api`) and the chapters that show it. The paper's numbers in the chapters' text and figure",
             "captions link here.", ""]
    if not labels:
        return "\n".join(lines + ["The paper's label table (`book/paper_labels.json`) is missing: run",
                                  "`python tools/make_paper_map.py` next to the paper's source.", ""])
    modules = {o for objs in impl.values() for o in objs if _resolve(o)[1] is None}
    n_code = sum(bool(impl.get(k)) for k in labels)
    n_shown = sum(bool(shown.get(k)) for k in labels)
    lines += [f"{len(labels)} labels: {n_code} implemented in code, {n_shown} shown in a chapter.", ""]
    for title, kinds in GROUPS:
        keys = [k for k in labels if labels[k]["kind"] in kinds]
        if not keys:
            continue
        lines += [f"## {title}", ""]
        for key in sorted(keys, key=lambda k: labels[k].get("order", 0)):
            e = labels[key]
            number = f"{e['kind']} {e['number']}" if e["number"] else f"{e['kind']} (unnumbered in the paper)"
            code = ", ".join(f"{{py:{'mod' if o in modules else 'obj'}}}`{o}`" for o in impl.get(key, []))
            where = ", ".join(f"{{doc}}`executed/{c}`" for c in shown.get(key, []))
            parts = [f"code: {code}" if code else "", f"shown in: {where}" if where else ""]
            body = "; ".join(p for p in parts if p) or "not implemented or shown in this book"
            lines += [f"({target(key)})=", f"**{number}** `{e.get('label', key)}`: {body}.", ""]
    return "\n".join(lines) + "\n"


def _resolve(name: str) -> tuple[str, str | None]:
    """(module, the object's dotted name inside it, or None for a module) of an importable ``rolnn`` name."""
    import importlib

    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr, None)
            if obj is None:
                raise ValueError(f"{name} names nothing importable (the paper map found it in a docstring)")
        return ".".join(parts[:k]), ".".join(parts[k:]) or None
    raise ValueError(f"{name}: no module of it imports")


NAMED = re.compile(r"`(rolnn(?:\.\w+)+)`")
"""A ``rolnn`` name as the book's text writes it, in backticks; the book's extension (book/_ext) links each one that
the API page documents."""


def named_in_book(notebooks: list[Path]) -> set[str]:
    """The importable ``rolnn`` names the book's pages (book/*.md) and chapters (markdown cells and Markdown
    outputs) write in backticks."""
    texts = [p.read_text() for p in sorted((ROOT / "book").glob("*.md")) if p.name != "api.md"]
    for nb in notebooks:
        for cell in json.loads(nb.read_text())["cells"]:
            if cell["cell_type"] == "markdown":
                texts.append("".join(cell["source"]))
            texts += ["".join(o.get("data", {}).get("text/markdown", "")) for o in cell.get("outputs", [])]
    found = set()
    for name in {m for t in texts for m in NAMED.findall(t)}:
        try:
            _resolve(name)
        except ValueError:
            continue  # a name that is not an object (a folder, a dotted attribute chain of data)
        found.add(name)
    return found


def api_page(impl: dict[str, list[str]], named: set[str] = frozenset()) -> str:
    """book/api.md: the documentation of every object of the paper map and every other object the book names
    (``named``; autodoc: signature and docstring, with a link to its highlighted source from
    ``sphinx.ext.viewcode``), grouped by module in the package's order."""
    by_module: dict[str, dict[str, list[str]]] = {}
    for name in sorted({o for objs in impl.values() for o in objs} | set(named)):
        module, inner = _resolve(name)
        members = by_module.setdefault(module, {})
        if inner is not None:
            top, _, method = inner.partition(".")
            members.setdefault(top, [])
            if method and "." not in method:
                members[top].append(method)
    lines = ["# The code of the paper map", "",
             "Each function, class and module of `rolnn` that the {doc}`paper_map` lists (a docstring names the",
             "paper's equation, figure or section it implements) or that the book's text names, with its",
             "signature, its docstring and a link (*[source]*) to its source code; a `rolnn` name in the text",
             "links here. Generated by `tools/make_paper_map.py` at every build.", ""]
    for module, members in by_module.items():
        lines += ["```{eval-rst}", f".. automodule:: {module}", ""]
        for top, methods in members.items():
            obj = getattr(__import__(module, fromlist=[top]), top)
            kind = "autoclass" if isinstance(obj, type) else "autofunction" if callable(obj) else "autodata"
            lines += [f".. {kind}:: {module}.{top}"]
            if kind == "autodata":
                lines += ["   :no-value:"]  # a setting's repr can be long; its source has it
            if methods and kind == "autoclass":
                lines += [f"   :members: {', '.join(sorted(set(methods)))}"]
            lines += [""]
        lines += ["```", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    notebooks = [Path(a) for a in args] or sorted((ROOT / "book" / "executed").glob("*.ipynb"))
    labels = paper_labels()
    if not labels:
        print("make_paper_map: neither the paper's source nor book/paper_labels.json found; writing an empty map")
    impl = implementations(set(labels))
    shown = chapters(set(labels), notebooks)
    (ROOT / "book" / "paper_map.md").write_text(map_page(labels, impl, shown))
    (ROOT / "book" / "api.md").write_text(api_page(impl, named_in_book(notebooks)))
    linked = sum(link_labels(nb, labels) for nb in notebooks)
    source = "the paper's source" if PAPER else LABELS_FILE.relative_to(ROOT).as_posix()
    print(f"book/paper_map.md: {len(labels)} labels from {source}; {linked} references linked in "
          f"{len(notebooks)} chapters")
    return 0


if __name__ == "__main__":
    sys.exit(main())
