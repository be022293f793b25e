"""The book's chapters, registered from where their code lives (issue: a new system with a chapter is its folder,
its notebook and a line in ``book/_toc.yml``): each :class:`Chapter` says which notebook it is, which results files
it writes (in the order the claims page lists them), how the tests check each file, which chapters' results it reads,
which warm-up parts (:mod:`rolnn.warmup`) it needs and about how long it runs.

The package's own chapters (the pullback geometry and the identities) are registered here; each system's are in
``rolnn/systems/<name>/chapters.py`` and an example's in ``rolnn/examples/<name>/chapters.py``, found by
:func:`all_chapters`. ``tools/run_notebooks.py`` (order, dependencies, warm-up), ``tools/make_claims.py`` (the
results it lists) and ``tests/test_notebooks.py`` (the checks) read this registry.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field

ResultCheck = Callable[[dict], None]
"""A sanity check of a results file (its parsed JSON): raises AssertionError where a number is out of range."""


@dataclass(frozen=True)
class Chapter:
    """One chapter: ``notebook`` (its stem, e.g. ``"03_regulation"``), the ``results`` it writes (stems of
    ``results/<stem>.json``, claims-page order) with a ``checks`` entry for each, the notebooks whose results it
    reads (``depends``), the :mod:`rolnn.warmup` parts it needs and its ``seconds`` at paper scale after the warm-up
    (a scheduling hint, measured)."""

    notebook: str
    results: tuple[str, ...]
    checks: dict[str, ResultCheck] = field(default_factory=dict, compare=False)
    depends: tuple[str, ...] = ()
    warm_up: tuple[str, ...] = ()
    seconds: float = 60.0

    def __post_init__(self) -> None:
        missing = [r for r in self.results if r not in self.checks]
        if missing:
            raise ValueError(f"chapter {self.notebook}: no check for its results {missing}")


_REGISTRY: dict[str, Chapter] = {}


def register(*chapters: Chapter) -> None:
    """Add chapters to the registry (a notebook registered twice with other settings is an error)."""
    for ch in chapters:
        old = _REGISTRY.get(ch.notebook)
        if old is not None and old != ch:
            raise ValueError(f"chapter {ch.notebook} is registered twice, differently")
        _REGISTRY[ch.notebook] = ch


def _discover() -> None:
    import rolnn.examples
    import rolnn.systems

    for package in (rolnn.systems, rolnn.examples):
        for info in pkgutil.iter_modules(package.__path__):
            if info.ispkg:
                try:
                    importlib.import_module(f"{package.__name__}.{info.name}.chapters")
                except ModuleNotFoundError as exc:
                    if exc.name != f"{package.__name__}.{info.name}.chapters":
                        raise


def all_chapters() -> dict[str, Chapter]:
    """Every registered chapter by notebook stem, in book order (the stems sort as the book reads)."""
    _discover()
    return dict(sorted(_REGISTRY.items()))


def check_geometry(r: dict) -> None:
    exact = {k: v for k, v in r["checks"].items() if "exactly_zero" in v}
    assert len(exact) >= 12 and r["all_identities_exact"] is True
    assert all(v["exactly_zero"] for v in exact.values())
    for name in ("rho_a", "rho_b"):  # Delta_perp does not vanish for reductions that are not M-orthogonal
        assert max(abs(x) for x in r["checks"][f"{name}: Delta_perp at a sample point"]["value"]) > 1e-3


def check_identities(r: dict) -> None:
    res = r["max_residuals"]
    assert len(res) >= 10
    for key, value in res.items():
        limit = 1e-5 if "finite differences" in key else 1e-10
        assert 0 <= value < limit, (key, value)
    for b in r["bounds"].values():
        assert 0 <= b["holds_fraction"] <= 1 and b["median_ratio"] >= 0
    assert 0 <= r["alpha_min_deg"]["min"] <= r["alpha_min_deg"]["median"] <= 90


register(
    Chapter("00_pullback_geometry", ("pullback_geometry",), {"pullback_geometry": check_geometry}, seconds=26),
    Chapter("00b_identities", ("identities",), {"identities": check_identities}, warm_up=("stagewise_kernels",),
            seconds=6),
)
