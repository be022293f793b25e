"""Claims of the paper as records: what is claimed, the numbers measured, the verdict and where they come from.

A chapter builds its :class:`Claim` records here (the thresholds that decide them live in the functions of this
module and of the systems' experiment modules, next to the measurement), writes them to its results JSON, and
``tools/make_claims.py`` only formats them into the claims page.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


def verdict(ok: bool | None) -> str:
    """The status of a claim for a reader: "reproduced", "not reproduced" or, for None, "undecided"."""
    if ok is None:
        return "undecided"
    return "reproduced" if ok else "not reproduced"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper as a chapter measured it: the ``claim`` (a sentence), whether it is ``reproduced``
    (None: undecided, e.g. a run still converging), the ``numbers`` behind the verdict (a sentence with the
    values), the ``source`` (the executed chapter that measured it) and, optionally, a ``status`` that qualifies
    the verdict (e.g. "reproduced on our definition")."""

    claim: str
    reproduced: bool | None
    numbers: str
    source: str = ""
    status: str | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.claim, str) and self.claim and isinstance(self.numbers, str)):
            raise ValueError("a Claim needs a claim sentence and the numbers behind it")
        if self.reproduced is not None and not isinstance(self.reproduced, bool):
            raise ValueError(f"Claim.reproduced must be True, False or None, got {self.reproduced!r}")

    @property
    def verdict(self) -> str:
        return self.status or verdict(self.reproduced)

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None or k == "reproduced"}

    @classmethod
    def from_dict(cls, d: dict) -> Claim:
        return cls(**{k: d[k] for k in ("claim", "reproduced", "numbers", "source", "status") if k in d})


def claims_table(claims: list[Claim]) -> str:
    """A markdown table (claim | status | numbers) of ``claims``."""
    rows = "\n".join(f"| {c.claim} | {c.verdict} | {c.numbers} |" for c in claims)
    return f"| claim | status | numbers |\n|---|---|---|\n{rows}"
