"""BC-GAIL: GAIL whose policy loss is alpha * L_bc + (1 - alpha) * L_ppo on every PPO minibatch.

L_bc = -E_expert[log pi(a|s)] on an expert minibatch drawn with each PPO minibatch; L_ppo is the
clipped surrogate (the value loss keeps its full weight, so V learns from the first update).
alpha starts at `alpha` and is multiplied by `alpha_decay` after every update (Jena et al. 2020),
or halves every `alpha_half_life` updates when that is set. The defaults are the authors' (gail-carla
b42f4bb / 1e4a437): 0.125 held constant on the short route, 0.125 x 0.99 per update on the long one.
The first version here (alpha 1 halved every 10 updates) is `--alpha 1 --alpha-half-life 10`.
"""

from __future__ import annotations

import dataclasses

from mjdrive.agents.gail import GAILConfig
from mjdrive.utils.errors import UsageError

ALPHA_DECAY = {"short_route": 1.0}  # the authors' per-update factor on alpha; random routes are long
ALPHA_DECAY_LONG = 0.99


@dataclasses.dataclass
class BCGAILConfig(GAILConfig):
    algorithm = "bcgail"

    out: str = "runs/bcgail"
    """Folder for log.jsonl, curve.png, train.rrd, best.pt and last.pt."""
    alpha: float = 0.125
    """Initial weight of the BC loss (the authors' code: 0.125; Jena et al.: 1)."""
    alpha_decay: float = 0.0
    """Factor applied to alpha after every update; 0: the authors' 1.0 (constant) on the short route, 0.99 on
    the long ones."""
    alpha_half_life: float = 0.0
    """If > 0, updates over which alpha halves; overrides alpha_decay."""
    bc_batch: int = 0
    """Expert samples per BC minibatch; 0: the PPO minibatch size."""

    def default_recipe(self) -> str:
        """paper-annealed with the cameras, where BC-GAIL kept the short route on 3 of 3 seeds with it and on
        none with Table I's (fast preset, the privileged state critic); Table I's with --preset state, where
        it drove 80 / 80 on 3 of 3 seeds and paper-annealed is not measured."""
        return "paper" if self.preset == "state" else "paper-annealed"

    def validate(self):
        super().validate()
        if not 0 <= self.alpha <= 1:
            raise UsageError(f"alpha must be in [0, 1], got {self.alpha}")
        if not 0 <= self.alpha_decay <= 1:
            raise UsageError(f"alpha_decay must be in (0, 1] (0: the route's), got {self.alpha_decay}")
        if self.alpha_half_life < 0 or self.bc_batch < 0:
            raise UsageError("alpha_half_life and bc_batch must be >= 0")

    def resolved(self):
        out = super().resolved()
        out.bc_batch = out.bc_batch or out.minibatch_size
        out.alpha_decay = out.alpha_decay or ALPHA_DECAY.get(out.task, ALPHA_DECAY_LONG)
        return out

    @property
    def decay(self) -> float:
        """The per-update factor on alpha."""
        if self.alpha_half_life > 0:
            return 0.5 ** (1.0 / self.alpha_half_life)
        return self.alpha_decay or ALPHA_DECAY.get(self.task, ALPHA_DECAY_LONG)


def alpha_at(config: BCGAILConfig, updates: int) -> float:
    """alpha after `updates` updates."""
    return config.alpha * config.decay ** updates
