"""Worked examples that use only the public API of ``rolnn`` (nothing in the package imports them):
:mod:`rolnn.examples.toy2link`, a 2-link pendulum observed in R^4, the system of the book's "your own system"
chapter."""
