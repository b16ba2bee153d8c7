"""The networks' named options, torch-free so that the configs (and the command line) can check them."""

TARGET_ENCODINGS = ("log", "linear")  # how the target point enters the networks (agents/networks.py)
VALUE_HEADS = ("shared", "separate")  # the policy's value on the shared hidden layer, or on its own
# what a deterministic policy drives: the Gaussian's mean (clipped by the car), or the mean of the
# action the car executes under the policy's own noise, E[clip(N(mean, std))] (agents/networks.py)
READOUTS = ("mean", "expected")
