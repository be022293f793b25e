"""rolnn: reduced-order control with learned Lagrangian latent dynamics (executable companion)."""

from __future__ import annotations

__version__ = "0.1.0"
