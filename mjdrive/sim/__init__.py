"""The simulator: the town generated from a seed (town/), the car and its controls, other
vehicles and traffic lights, lighting, the three cameras, the MJCF world and its physics, and the
GL backend. It imports only mjdrive.utils: it knows nothing of routes, scores, tasks or learners."""
