"""Helpers every layer may use and that import nothing of mjdrive: errors (the exception
classes the CLI turns into messages), atomic (files written whole or not at all, a full disk
named), interrupt (Ctrl-C and SIGTERM that keep finished work), versions (what a result was made
with), installed (a folder shadowing the installed package)."""
