"""`segment_lengths`, public here: the lengths between triangulated points and their first-order uncertainty.
It lives in the core (flatport/_lengths.py), where `flatport.advise` uses it for the lengths' Cramér–Rao floor."""

from flatport._lengths import segment_lengths as segment_lengths  # noqa: F401
