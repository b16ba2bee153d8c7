"""Actors: the processes that step the tasks for a learner, local (one process each here) or on
Ray (restarted when they die), behind one interface (ActorGroup). Imports the tasks and the layers
below them; the policy stays with the learner."""
