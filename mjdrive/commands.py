"""Subcommands beyond the world itself (recording, evaluation, training); filled in as they land."""


def add_subcommands(sub) -> None:
    return None
