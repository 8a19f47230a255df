"""The thesis's closed loop: direct output feedback with rate estimators (Ch. 3).

Control law (SEED-FACTS.md):

    V_a = G_sys (r - sum_j GP_j m_j - sum_j GV_j w_j),         m = T q
    w_j' = g0_j (m_j' - g2 w_j)       (rate estimator on measurement j, w_j ~ m_j'/g2)

Closed-loop state z = [q, q', w] (2n + n_rate states); z' = A(G) z + b_r(G) r.
A(G) is a polynomial in the gains: linear in the estimator gains g0 and bilinear in
G_sys x (GP, GV), so its first and second derivatives are exact and cheap.

Gain names follow the thesis tables: G_sys, G_th, G_ST1.. (position), G_thdot, G_ST2dot..
(rate), G_est_th, G_est_ST2.. (estimators).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..plant.model import CHANNELS, Plant

SHORT = {"Thm": "th", "ST1": "ST1", "ST2": "ST2", "ST3": "ST3"}


@dataclass(frozen=True)
class Structure:
    """Which measurements get a position gain and which get a rate estimator.

    ``full``: position gains on all four, estimators on Thm, ST2, ST3 (11 gains, 11 states
    with 3 modes). ``partial``: no strain-rate estimators (7 gains, 9 states).
    """

    position: tuple = CHANNELS
    rate: tuple = ("Thm", "ST2", "ST3")
    g2: float = 10.0

    @classmethod
    def named(cls, name: str, g2: float = 10.0) -> "Structure":
        if name == "full":
            return cls(CHANNELS, ("Thm", "ST2", "ST3"), g2)
        if name == "partial":
            return cls(CHANNELS, ("Thm",), g2)
        if name == "position":
            return cls(("Thm",), (), g2)
        raise KeyError(name)

    @property
    def gain_names(self) -> tuple:
        names = ["G_sys"]
        names += [f"G_{SHORT[c]}" for c in self.position]
        names += [f"G_{SHORT[c]}dot" for c in self.rate]
        names += [f"G_est_{SHORT[c]}" for c in self.rate]
        return tuple(names)

    @property
    def n_gains(self) -> int:
        return 1 + len(self.position) + 2 * len(self.rate)

    @property
    def label(self) -> str:
        for nm in ("full", "partial", "position"):
            s = Structure.named(nm, self.g2)
            if s.position == self.position and s.rate == self.rate:
                return nm
        return "custom"


def all_gain_names() -> tuple:
    """Every gain name the law of SEED-FACTS.md knows (for reading experiment files)."""
    s = Structure(CHANNELS, CHANNELS)
    return s.gain_names


@dataclass
class ClosedLoop:
    """A(G), b_r(G) and their exact gain derivatives for one plant and one structure."""

    plant: Plant
    structure: Structure = field(default_factory=Structure)

    def __post_init__(self):
        p, s = self.plant, self.structure
        n = p.n
        nr = len(s.rate)
        self.n_states = 2 * n + nr
        self.names = s.gain_names
        self.n_gains = len(self.names)
        Minv = np.linalg.inv(p.M)
        rows = {c: p.T[i] for i, c in enumerate(CHANNELS)}
        self.Tp = np.array([rows[c] for c in s.position]).reshape(len(s.position), n)
        self.Tr = np.array([rows[c] for c in s.rate]).reshape(nr, n)
        mb = Minv @ p.B                          # (n,)
        N = self.n_states
        A0 = np.zeros((N, N))
        A0[:n, n:2 * n] = np.eye(n)
        A0[n:2 * n, :n] = -Minv @ p.K
        A0[n:2 * n, n:2 * n] = -Minv @ p.C
        self.A0 = A0
        self._mb = mb
        # index layout of the gain vector
        npos = len(s.position)
        self.i_sys = 0
        self.i_pos = np.arange(1, 1 + npos)
        self.i_rate = np.arange(1 + npos, 1 + npos + nr)
        self.i_est = np.arange(1 + npos + nr, 1 + npos + 2 * nr)
        # bilinear coefficient matrices: A += G_sys * G_j * P_j
        self.P = np.zeros((npos + nr, N, N))
        for j in range(npos):
            self.P[j, n:2 * n, :n] = -np.outer(mb, self.Tp[j])
        for j in range(nr):
            self.P[npos + j, n:2 * n, 2 * n + j] = -mb
        # linear (estimator) matrices: A += g0_j * E_j
        self.E = np.zeros((nr, N, N))
        for j in range(nr):
            self.E[j, 2 * n + j, n:2 * n] = self.Tr[j]
            self.E[j, 2 * n + j, 2 * n + j] = -s.g2

    # ------------------------------------------------------------------ matrices
    def A(self, G) -> np.ndarray:
        """Closed-loop state matrix for gain vector G (ordered as ``names``)."""
        G = np.asarray(G, dtype=float)
        gs = G[0]
        A = self.A0 + gs * np.tensordot(G[1:1 + len(self.P)], self.P, axes=1)
        if len(self.E):
            A = A + np.tensordot(G[self.i_est], self.E, axes=1)
        return A

    def b_ref(self, G) -> np.ndarray:
        """Input vector of the reference r: z' = A z + b_ref r."""
        n = self.plant.n
        b = np.zeros(self.n_states)
        b[n:2 * n] = G[0] * self._mb
        return b

    def dA(self, G) -> np.ndarray:
        """Stack (n_gains, N, N) of dA/dG_k."""
        G = np.asarray(G, dtype=float)
        out = np.zeros((self.n_gains, self.n_states, self.n_states))
        npr = len(self.P)
        out[0] = np.tensordot(G[1:1 + npr], self.P, axes=1)
        out[1:1 + npr] = G[0] * self.P
        out[self.i_est] = self.E
        return out

    def d2A_pairs(self):
        """Nonzero second derivatives: list of (k, l, d2A/dG_k dG_l) with k < l."""
        return [(0, 1 + j, self.P[j]) for j in range(len(self.P))]

    def d2A(self) -> np.ndarray:
        """Dense (n_gains, n_gains, N, N) second-derivative tensor (constant in G)."""
        out = np.zeros((self.n_gains, self.n_gains, self.n_states, self.n_states))
        for k, l, Pm in self.d2A_pairs():
            out[k, l] = out[l, k] = Pm
        return out

    # ------------------------------------------------------------------ helpers
    def gains_vector(self, gains: dict) -> np.ndarray:
        """Gain vector from a name->value mapping; absent gains are 0, G_sys defaults to 1."""
        G = np.zeros(self.n_gains)
        G[0] = 1.0
        for k, v in gains.items():
            if k not in self.names:
                raise KeyError(k)
            G[self.names.index(k)] = v
        return G

    def gains_dict(self, G) -> dict:
        return {k: float(v) for k, v in zip(self.names, G)}

    def position_stiffness(self, G) -> float:
        """B1 G_sys G_th G_pot: the hub torque per rad of angle error (lb in / rad)."""
        if "Thm" not in self.structure.position:
            return 0.0
        j = self.structure.position.index("Thm")
        return float(self.plant.B[0] * G[0] * G[self.i_pos[j]] * self.plant.T[0, 0])

    def reference_input(self, G, theta_ref_rad: float) -> float:
        """r = G_th G_pot theta_ref (SEED-FACTS): zero steady-state error without friction."""
        if "Thm" not in self.structure.position:
            return 0.0
        j = self.structure.position.index("Thm")
        return float(G[self.i_pos[j]] * self.plant.T[0, 0] * theta_ref_rad)

    def estimator_state_slice(self) -> slice:
        n = self.plant.n
        return slice(2 * n, self.n_states)

    def to_statespace(self, G):
        """Closed loop (input r, outputs the four channels and V_a) as python-control StateSpace."""
        try:
            import control
        except ImportError as exc:  # pragma: no cover
            raise ImportError("python-control is optional: pip install 'beamnlp[control]'") from exc
        A = self.A(G)
        b = self.b_ref(G).reshape(-1, 1)
        n = self.plant.n
        Cy = np.zeros((5, self.n_states))
        Cy[:4, :n] = self.plant.T
        # V_a = G_sys (r - GP Tp q - GV w)
        Cy[4, :n] = -G[0] * G[self.i_pos] @ self.Tp
        Cy[4, 2 * n:] = -G[0] * G[self.i_rate]
        D = np.zeros((5, 1))
        D[4, 0] = G[0]
        return control.ss(A, b, Cy, D, inputs=["r"], outputs=list(CHANNELS) + ["Va"])
