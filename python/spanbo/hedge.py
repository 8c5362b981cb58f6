"""The hedged portfolio: normalised portfolio allocation (Hoffman et al. 2011,
Vasconcelos et al. 2019; METHOD.md, section 3).

Iteration n = 1, 2, ...:
  * every member j proposes x_j^n from GP^{n-1};
  * n = 1: choose the member whose candidate has the largest posterior mean mu^0(x_j^1);
    n > 1: draw j with P_j = exp(eta g_j) / sum exp(eta g_j'), where the normalised gains
    g_j = (G_j - max G) / (max G - min G) (equal gains: equal probabilities);
  * after the chosen candidate is evaluated and GP^n fitted, the rewards are
    r_j^n = mu^n(x_j^n), and G^1 = r^1, G^n = r^n + m G^{n-1}.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Hedge:
    """Gains, memory and the last proposal of a portfolio of ``n_members``."""

    n_members: int
    eta: float = 4.0
    memory: float = 0.7
    gains: np.ndarray | None = None  # None before the first update
    updates: int = 0
    last_candidates: np.ndarray | None = field(default=None, repr=False)
    last_probabilities: np.ndarray | None = None

    def normalised_gains(self) -> np.ndarray:
        """g_j = (G_j - max G) / (max G - min G), all zero when the gains are equal."""
        if self.gains is None:
            return np.zeros(self.n_members)
        g = np.asarray(self.gains, dtype=float)
        spread = g.max() - g.min()
        if not np.isfinite(spread) or spread <= 0:
            return np.zeros(self.n_members)
        return (g - g.max()) / spread

    def probabilities(self) -> np.ndarray:
        """P_j = exp(eta g_j) / sum_j' exp(eta g_j')."""
        w = np.exp(self.eta * self.normalised_gains())
        return w / w.sum()

    def choose(self, candidate_means: np.ndarray, rng: np.random.Generator) -> int:
        """The member to follow. Before any update (n = 1) the one whose candidate has
        the largest current posterior mean; afterwards a draw from ``probabilities()``."""
        if self.updates == 0:
            p = np.zeros(self.n_members)
            j = int(np.argmax(candidate_means))
            p[j] = 1.0
            self.last_probabilities = p
            return j
        p = self.probabilities()
        self.last_probabilities = p
        return int(rng.choice(self.n_members, p=p))

    def update(self, rewards: np.ndarray) -> None:
        """G^1 = r^1; G^n = r^n + m G^{n-1}."""
        r = np.asarray(rewards, dtype=float)
        if r.shape != (self.n_members,):
            raise ValueError(f"expected {self.n_members} rewards, got shape {r.shape}")
        self.gains = r.copy() if self.gains is None else r + self.memory * self.gains
        self.updates += 1

    # -- persistence ---------------------------------------------------------------
    def state(self) -> dict:
        return {
            "n_members": self.n_members,
            "eta": self.eta,
            "memory": self.memory,
            "gains": None if self.gains is None else [float(v) for v in self.gains],
            "updates": self.updates,
        }

    @classmethod
    def from_state(cls, s: dict) -> Hedge:
        h = cls(int(s["n_members"]), float(s["eta"]), float(s["memory"]))
        h.gains = None if s["gains"] is None else np.array(s["gains"], dtype=float)
        h.updates = int(s["updates"])
        return h
