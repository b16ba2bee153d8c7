"""The simulator: the town generated from a seed (town/), the car and its controls, other
vehicles and traffic lights, lighting, the three cameras, the MJCF world and its physics, the GL
backend, and `batched`: many copies of a world stepped and drawn in one call on MuJoCo Warp.
It imports only mjdrive.utils: it knows nothing of routes, scores, tasks or learners."""
