"""Pictures: rerun recordings (rrd: the town once, trajectories, cameras, a default
blueprint) and matplotlib figures (figures: curves, error maps). Imports mjdrive.rules, mjdrive.sim
and mjdrive.utils; the learners (mjdrive.agents) and the benchmark draw with it."""
