"""The hedged portfolio: normalised portfolio allocation (Hoffman et al. 2011,
Vasconcelos et al. 2019; METHOD.md, section 3).

Iteration n = 1, 2, ...:
  * every member j proposes x_j^n from GP^{n-1};
  * n = 1: choose the member whose candidate has the largest posterior mean mu^0(x_j^1);
    n > 1: draw j with P_j = exp(eta g_j) / sum exp(eta g_j'), where the normalised gains
    g_j = (G_j - max G) / (max G - min G) (equal gains: equal probabilities);
  * after the chosen candidate is evaluated and GP^n fitted, the rewards are
    r_j^n = mu^n(x_j^n), and G^1 = r^1, G^n = r^n + m G^{n-1}.

The normalisation makes the draw independent of the rewards' scale, and so also of
how much the members' candidates differ: gains that differ by a thousandth of the
objective's spread give the best member e^eta times the worst one's probability, as
gains that differ by all of it do. With a ``floor`` f > 0 the divisor is
max(max G - min G, f S), S the observations' standard deviation accumulated as the
gains are (S^1 = s^1, S^n = s^n + m S^{n-1}, s^n that of the data GP^n was fitted to):
differences in gain small against f standard deviations of the objective leave the
probabilities near equal, larger ones decide as before (f = 0: the method's rule).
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
    floor: float = 0.0
    gains: np.ndarray | None = None  # None before the first update
    scale: float | None = None  # S, accumulated as the gains; None without a floor
    updates: int = 0
    last_candidates: np.ndarray | None = field(default=None, repr=False)
    last_probabilities: np.ndarray | None = None

    def normalised_gains(self) -> np.ndarray:
        """g_j = (G_j - max G) / max(max G - min G, floor S), all zero when the gains
        are equal."""
        if self.gains is None:
            return np.zeros(self.n_members)
        g = np.asarray(self.gains, dtype=float)
        spread = g.max() - g.min()
        if self.floor > 0 and self.scale is not None:
            spread = max(spread, self.floor * self.scale)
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

    def update(self, rewards: np.ndarray, scale: float | None = None) -> None:
        """G^1 = r^1; G^n = r^n + m G^{n-1}; with a floor, S the same way from
        ``scale`` (the standard deviation of the observations, in the rewards' units),
        which a floor needs."""
        r = np.asarray(rewards, dtype=float)
        if r.shape != (self.n_members,):
            raise ValueError(f"expected {self.n_members} rewards, got shape {r.shape}")
        if self.floor > 0:
            if scale is None or not np.isfinite(scale) or scale < 0:
                raise ValueError(f"a hedge with a floor needs a scale >= 0, got {scale}")
            s = float(scale)
            self.scale = s if self.scale is None else s + self.memory * self.scale
        self.gains = r.copy() if self.gains is None else r + self.memory * self.gains
        self.updates += 1

    # -- persistence ---------------------------------------------------------------
    def state(self) -> dict:
        """The hedge as JSON values (``floor`` and ``scale`` only with a floor)."""
        out = {
            "n_members": self.n_members,
            "eta": self.eta,
            "memory": self.memory,
            "gains": None if self.gains is None else [float(v) for v in self.gains],
            "updates": self.updates,
        }
        if self.floor > 0:
            out["floor"], out["scale"] = self.floor, self.scale
        return out

    @classmethod
    def from_state(cls, s: dict) -> Hedge:
        """The hedge of ``state()`` (no ``floor`` key: a hedge without one)."""
        h = cls(
            int(s["n_members"]), float(s["eta"]), float(s["memory"]), float(s.get("floor", 0.0))
        )
        h.gains = None if s["gains"] is None else np.array(s["gains"], dtype=float)
        h.scale = None if s.get("scale") is None else float(s["scale"])
        h.updates = int(s["updates"])
        return h
