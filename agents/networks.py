"""The paper's networks: a conv block over the three stacked cameras, then two FC layers.

Conv block: 4 layers, kernel 4, stride 2, channels 32-64-128-256, LeakyReLU, over the 9-channel
stack (left, centre, right RGB). Flatten, concatenate the 9 measurements (speed, target x/y,
command one-hot), FC hidden (LeakyReLU), FC out. The policy's heads are tanh steer, sigmoid
throttle and a linear value (on the shared hidden layer, the paper's, or on a hidden layer of its
own); it is a Gaussian with a fixed log-std (the paper's) or a learned one. The discriminator has
the same shape, its own parameters, the action as two more inputs, optional dropout (the authors'
code: 0.5 after every conv and the hidden layer) and one linear output.

The target point enters as `TARGET_ENCODINGS`: "linear" divides it by 50 m (the first version:
on the long route, whose sparse points lie up to 263.5 m apart, that reaches 5.3); "log" keeps its
direction and compresses its distance d to log(1 + d / 10 m) (at most 3.7 on the long route,
0.1 per metre near the car). A checkpoint's config names the encoding it was trained with.

A privileged critic (`--critic-input state`, beyond the paper) reads no camera: the 9 measurements, the
task's privileged state (lateral offset, heading error, distance to the next junction) and the action;
a measurements critic (`--critic-input measurements`) the 9 measurements and the action alone.

Inputs are normalised inside the modules, so callers pass raw observations: cameras uint8
(B, 3, H, W, 3), speed (B, 1) m/s, target (B, 2) metres, command (B, 6). Networks built with
`height=None` read no cameras (state-only tasks).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from mjdrive.agents.options import READOUTS, TARGET_ENCODINGS, VALUE_HEADS
from mjdrive.utils.errors import UsageError

SPEED_SCALE = 10.0  # m/s
TARGET_SCALE = 50.0  # metres, "linear": the short route's sparse points are up to ~50 m apart
TARGET_LOG_SCALE = 10.0  # metres, "log": distance d enters as log(1 + d / 10)
N_MEASUREMENTS = 9
# the task's `privileged` observation as a privileged critic reads it: lateral offset / 2 m,
# heading error in rad, distance to the next junction as log(1 + d / 10 m)
LATERAL_SCALE = 2.0  # metres: a lane is 3.5 m wide, lane invasion starts near 1 m off its centre
N_PRIVILEGED = 3
# the observation keys the networks read (a state-only task has no cameras; only a privileged critic's
# tasks produce the privileged state)
OBS_KEYS = ("cameras", "speed", "target", "command", "privileged")


def encode_target(target: torch.Tensor, encoding: str) -> torch.Tensor:
    """The target point (B, 2) in metres, car frame, as the network sees it."""
    if encoding == "linear":
        return target / TARGET_SCALE
    if encoding != "log":
        raise UsageError(f"target encoding must be one of {', '.join(TARGET_ENCODINGS)}, got {encoding!r}")
    d = target.norm(dim=-1, keepdim=True)
    # log1p(d / s) / d is smooth at 0 (-> 1 / s): the direction scaled by the compressed distance
    scale = torch.where(d > 1e-6, torch.log1p(d / TARGET_LOG_SCALE) / d.clamp_min(1e-6),
                        torch.full_like(d, 1.0 / TARGET_LOG_SCALE))
    return target * scale


class Dropout(nn.Module):
    """Inverted dropout, as nn.Dropout, its mask drawn as uniform >= p: torch's Bernoulli sampler
    on the CPU took ~4x as long for the same mask (65 against 16 ms over a critic's first conv map of
    128 x 32 x 26 x 47), which made dropout ~40% of a camera critic's step (docs/learner_speed.md)."""

    def __init__(self, p: float):
        super().__init__()
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0:
            return x
        keep = torch.rand_like(x) >= self.p  # rand_like keeps x's memory format (channels-last)
        return x * keep / (1.0 - self.p)


def conv_output_size(height: int, width: int, layers: int = 4) -> tuple[int, int]:
    for _ in range(layers):
        height, width = (height - 4) // 2 + 1, (width - 4) // 2 + 1
    return height, width


class Encoder(nn.Module):
    """Camera stack + measurements -> features (flattened conv map ++ scaled measurements).
    With `height=None` (state-only tasks, `cameras=False`) the features are the measurements.

    `normalise(obs)` gives the network's real inputs (images as floats in [0, 1], stacked to 9
    channels; the 9 scaled measurements) and `features(images, measurements)` maps them on; the
    GAIL gradient penalty differentiates with respect to those inputs."""

    def __init__(self, height: int | None, width: int | None, target_encoding: str = "linear",
                 dropout: float = 0.0, privileged: bool = False, measurement_embed: int = 0):
        super().__init__()
        if measurement_embed < 0:
            raise UsageError(f"measurement_embed must be >= 0 (0: the measurements join raw), got {measurement_embed}")
        self.height, self.width = height, width
        encode_target(torch.zeros(1, 2), target_encoding)  # refuses an unknown one here
        self.target_encoding = target_encoding
        self.privileged = privileged  # the privileged state joins the measurements
        n_measurements = N_MEASUREMENTS + (N_PRIVILEGED if privileged else 0)
        # CIL's measurement module (Codevilla et al. 2018): two FC layers before the join, so that the few
        # measurements are not a handful of inputs among the conv map's thousand
        self.measure = None if not measurement_embed else nn.Sequential(
            nn.Linear(n_measurements, measurement_embed), nn.LeakyReLU(),
            nn.Linear(measurement_embed, measurement_embed), nn.LeakyReLU())
        n_joined = measurement_embed or n_measurements
        self.keys = (() if height is None else ("cameras",)) + ("speed", "target", "command") + \
            (("privileged",) if privileged else ())
        if height is None:
            self.conv = None
            self.n_features = n_joined
            return
        h, w = conv_output_size(height, width)
        if h < 1 or w < 1:
            raise UsageError(f"cameras of {width}x{height} are too small for 4 stride-2 convolutions; "
                             "use at least 46x46")
        layers, c_in = [], 9
        for c_out in (32, 64, 128, 256):
            layers += [nn.Conv2d(c_in, c_out, kernel_size=4, stride=2), nn.LeakyReLU()]
            layers += [Dropout(dropout)] if dropout else []
            c_in = c_out
        # channels-last (NHWC) convolutions: oneDNN's fast path on CPU, 1.8x the NCHW update
        # here (benchmarks/learner_update.py); cuDNN takes them too
        self.conv = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        self.n_features = 256 * h * w + n_joined

    def measurements(self, obs) -> torch.Tensor:
        parts = [obs["speed"] / SPEED_SCALE, encode_target(obs["target"].float(), self.target_encoding), obs["command"]]
        if self.privileged:
            p = obs["privileged"].float()
            to_junction = torch.log1p(p[:, 2].clamp_min(0) / TARGET_LOG_SCALE)  # as the target's distance
            parts.append(torch.stack([p[:, 0] / LATERAL_SCALE, p[:, 1], to_junction], -1))
        return torch.cat(parts, dim=-1)

    def normalise(self, obs) -> tuple[torch.Tensor | None, torch.Tensor]:
        images = None
        if self.conv is not None:
            cams = obs["cameras"]  # (B, 3 views, H, W, 3) uint8
            b, _, h, w, _ = cams.shape
            # channel = view * 3 + rgb, laid out channels-last: (B, H, W, 9) seen as (B, 9, H, W)
            images = cams.permute(0, 2, 3, 1, 4).reshape(b, h, w, 9).permute(0, 3, 1, 2).float() / 255.0
        return images, self.measurements(obs).float()

    def features(self, images, measurements) -> torch.Tensor:
        if self.measure is not None:
            measurements = self.measure(measurements)
        if self.conv is None:
            return measurements
        return torch.cat([self.conv(images).flatten(1), measurements], dim=-1)

    def forward(self, obs) -> torch.Tensor:
        return self.features(*self.normalise(obs))


# the car clips [steer, throttle] to these (mjdrive/sim/car.py)
ACTION_LOW, ACTION_HIGH = (-1.0, 0.0), (1.0, 1.0)


def expected_clipped(mean: torch.Tensor, std: torch.Tensor, low=ACTION_LOW, high=ACTION_HIGH) -> torch.Tensor:
    """E[clip(X, low, high)] for X ~ N(mean, std), per dimension: what a clipped Gaussian policy
    executes on average. Far from the bounds it is the mean; at a bound it is not: a throttle mean
    of 0 with std 0.135 drives at 0.054 on average, while the mean itself stands still."""
    low, high = (torch.as_tensor(v, dtype=mean.dtype, device=mean.device) for v in (low, high))
    std = std.to(mean.dtype).expand_as(mean)
    a, b = (low - mean) / std, (high - mean) / std
    cdf = lambda z: 0.5 * (1 + torch.erf(z / math.sqrt(2)))  # noqa: E731
    pdf = lambda z: torch.exp(-0.5 * z**2) / math.sqrt(2 * math.pi)  # noqa: E731
    return low * cdf(a) + high * (1 - cdf(b)) + mean * (cdf(b) - cdf(a)) + std * (pdf(a) - pdf(b))


class PolicyNetwork(nn.Module):
    """Actor-critic: mean steer (tanh), mean throttle (sigmoid), value; log-std fixed (a buffer,
    the paper) or learned (a parameter, from `log_std`). `value_head="separate"` gives the value
    its own hidden layer over the encoder's features (for a state-only policy: its own MLP);
    `measurement_embed` > 0 passes the measurements through CIL's two-layer module of that width first.
    `readout`: what the deterministic policy drives (agents/options.py READOUTS)."""

    def __init__(self, height: int | None = 144, width: int | None = 256, hidden: int = 512,
                 log_std: tuple[float, float] = (-2.0, -3.2), learn_log_std: bool = False,
                 value_head: str = "shared", target_encoding: str = "linear", readout: str = "mean",
                 measurement_embed: int = 0):
        super().__init__()
        if value_head not in VALUE_HEADS:
            raise UsageError(f"value_head must be one of {', '.join(VALUE_HEADS)}, got {value_head!r}")
        if readout not in READOUTS:
            raise UsageError(f"readout must be one of {', '.join(READOUTS)}, got {readout!r}")
        self.readout = readout
        self.encoder = Encoder(height, width, target_encoding, measurement_embed=measurement_embed)
        n = self.encoder.n_features
        self.separate_value = value_head == "separate"
        self.fc = nn.Sequential(nn.Linear(n, hidden), nn.LeakyReLU(), nn.Linear(hidden, 2 if self.separate_value else 3))
        if self.separate_value:
            self.value_fc = nn.Sequential(nn.Linear(n, hidden), nn.LeakyReLU(), nn.Linear(hidden, 1))
        log_std = torch.tensor(log_std, dtype=torch.float32)
        if learn_log_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    def bound_log_std(self, high: float) -> None:
        """Project a learned log-std onto (-inf, high] (after an optimiser step); a fixed one is left."""
        if isinstance(self.log_std, nn.Parameter):
            with torch.no_grad():
                self.log_std.clamp_(max=high)

    def forward(self, obs):
        features = self.encoder(obs)
        out = self.fc(features)
        mean = torch.stack([torch.tanh(out[:, 0]), torch.sigmoid(out[:, 1])], dim=-1)
        value = self.value_fc(features)[:, 0] if self.separate_value else out[:, 2]
        return mean, value

    def gaussian_log_prob(self, mean, action) -> torch.Tensor:
        z = (action - mean) / self.log_std.exp()
        return (-0.5 * z**2 - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)

    def log_prob(self, obs, action) -> torch.Tensor:
        return self.gaussian_log_prob(self(obs)[0], action)

    def log_prob_and_value(self, obs, action) -> tuple[torch.Tensor, torch.Tensor]:
        mean, value = self(obs)
        return self.gaussian_log_prob(mean, action), value

    def min_nll(self) -> float:
        """The smallest -log pi(a|s) a fixed-std Gaussian can reach (mean exactly on a)."""
        return float((self.log_std + 0.5 * math.log(2 * math.pi)).sum())

    def act(self, obs, stochastic: bool = False, generator=None) -> torch.Tensor:
        mean, _ = self(obs)
        if not stochastic:
            return mean if self.readout == "mean" else expected_clipped(mean, self.log_std.exp())
        return mean + self.log_std.exp() * torch.randn(mean.shape, generator=generator, device=mean.device)


class Discriminator(nn.Module):
    """GAIL critic D(s, a): same shape as the policy, the action as two extra inputs; `dropout`
    after every conv layer and the hidden layer (active in train mode only). With `privileged` the
    measurements include the task's privileged state; with `height=None` too it reads no camera
    (the privileged state critic, `--critic-input state`)."""

    def __init__(self, height: int | None = 144, width: int | None = 256, hidden: int = 512,
                 target_encoding: str = "linear", dropout: float = 0.0, privileged: bool = False):
        super().__init__()
        self.encoder = Encoder(height, width, target_encoding, dropout, privileged)
        self.hidden = nn.Sequential(nn.Linear(self.encoder.n_features + 2, hidden), nn.LeakyReLU(),
                                    *([Dropout(dropout)] if dropout else []))
        self.out = nn.Linear(hidden, 1)

    def score_and_hidden(self, images, measurements, action) -> tuple[torch.Tensor, torch.Tensor]:
        """(D, the hidden layer's activations) on the normalised inputs (Encoder.normalise) and the action."""
        h = self.hidden(torch.cat([self.encoder.features(images, measurements), action.float()], dim=-1))
        return self.out(h).squeeze(-1), h

    def score(self, images, measurements, action) -> torch.Tensor:
        """D on the normalised inputs (Encoder.normalise) and the action."""
        return self.score_and_hidden(images, measurements, action)[0]

    def forward(self, obs, action) -> torch.Tensor:
        return self.score(*self.encoder.normalise(obs), action)


def to_tensors(obs: dict, device="cpu") -> dict:
    """numpy observation batch (or a single observation) -> tensors with a batch dimension."""
    import numpy as np

    out = {}
    for k in OBS_KEYS:
        if k not in obs:
            continue
        v = np.asarray(obs[k])
        if k == "cameras" and v.ndim == 4 or k != "cameras" and v.ndim == 1:
            v = v[None]
        out[k] = torch.from_numpy(np.ascontiguousarray(v)).to(device)
    return out
