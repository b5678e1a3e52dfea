"""Round 7's scratch harness: PLOT with the margin measured on a second, Adam-L2 network.

The screen was tried here, as a subclass registered under the name ``splot``, before it became
PLOT's ``screen_weight_decay``; the subclass had its own copy of the screen then, and now uses
PLOT's and keeps only the pseudo-set rules PLOT does not have (the same records for ``splot``,
``splot:margin=4:agree=true`` and the floor, Adult and Bank, seed 115, T = 300, and the same
trap table). ``bench/plot_screen.py`` runs it with every option of its own:

    python docs/results/study/round7_screen_prototype.py --trap --policies splot:agree=true
    python docs/results/study/round7_screen_prototype.py --datasets adult,bank,mnist \
        --seeds 115,116 --steps 2000 --workers 2 --policies splot:margin=4:agree=true \
        --out screen.jsonl

``splot:margin=M:agree=true:weight_decay=W`` is
``plot:optimizer=adamw:weight_decay=W:screen_weight_decay=0.0001:margin=M`` (the same records:
checked on Adult and Bank, seed 115, T = 300). With ``agree=false`` (the first variant tried)
the screen need not reject a base reject for it to be pseudo-labelled, only put it within the
margin; PLOT has no such option. ``floor=true`` (tried after round 7, on Bank only) widens the
margin, when needed, to take in the batch's most plausible reject, so that the pseudo set is
never empty for want of a reject within the margin.
"""

import sys

import torch

from service.policies import ALGORITHMS, POLICIES
from service.policies.base import Decisions
from service.policies.plot import PLOT


class ScreenedPLOT(PLOT):
    """PLOT (AdamW base) with its screen, and two pseudo-set rules PLOT does not have."""

    def __init__(
        self,
        n_features: int,
        screen_weight_decay: float = 1e-4,
        optimizer: str = "adamw",
        weight_decay: float = 0.03,
        margin: float = 6.0,
        agree: bool = False,
        floor: bool = False,
        epsilon: float = 0.1,
        seed: int = 0,
        clone_steps: int = 100,
        steps: int = 100,
    ):
        super().__init__(
            n_features,
            optimizer=optimizer,
            weight_decay=weight_decay,
            margin=margin,
            epsilon=epsilon,
            seed=seed,
            clone_steps=clone_steps,
            steps=steps,
            screen_weight_decay=screen_weight_decay,
        )
        self.agree = agree
        self.floor = floor

    def _decide(self, X: torch.Tensor) -> Decisions:
        base_logits = self._model.logits(X)
        assert self._screen is not None  # PLOT's own screen, fitted as PLOT fits it
        screen_logits = self._screen.logits(X)
        coin = torch.from_numpy(self._rng.random(len(X)) < self.epsilon)
        rejects = (base_logits < 0) & (screen_logits < 0 if self.agree else True)
        margin = self.margin
        if self.floor and rejects.any():  # at least the batch's most plausible reject
            margin = max(margin, float(-screen_logits[rejects].max()))
        pseudo = coin & rejects & (screen_logits >= -margin)
        if not pseudo.any():
            self._optimistic_model = self._model
            return Decisions.from_logits(base_logits, base_logits, pseudo)
        self._optimistic_model = self._optimistic_clone(X[pseudo])
        clone_logits = self._optimistic_model.logits(X)
        return Decisions.from_logits(base_logits, clone_logits, pseudo)


# at import, so that the screen's spawned workers (which import this module) know it too
POLICIES["splot"] = ScreenedPLOT
ALGORITHMS["splot"] = ScreenedPLOT
sys.path.insert(0, "bench")
import plot_screen  # noqa: E402

if __name__ == "__main__":
    sys.argv = ["plot_screen.py", *sys.argv[1:]]
    plot_screen.main()
