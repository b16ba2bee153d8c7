"""`mjdrive train ppo|gail|bcgail`: the reinforcement and adversarial imitation learners."""

from __future__ import annotations


def add_rl_parsers(algo) -> None:
    """Add the ppo, gail and bcgail parsers under `mjdrive train` (filled in by the learners)."""
