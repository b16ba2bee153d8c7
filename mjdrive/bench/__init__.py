"""The benchmark: scored evaluation of any agent (CARLA-like and the paper's scores,
results.json, the leaderboard table), NoCrash, the paper's reproduction (plan, runs, report) and
the demo. It may import everything below the command line, the learners (mjdrive.agents) too."""
