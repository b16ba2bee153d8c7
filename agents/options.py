"""The networks' named options, torch-free so that the configs (and the command line) can check them."""

TARGET_ENCODINGS = ("log", "linear")  # how the target point enters the networks (agents/networks.py)
VALUE_HEADS = ("shared", "separate")  # the policy's value on the shared hidden layer, or on its own
