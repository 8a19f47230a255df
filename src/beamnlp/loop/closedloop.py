"""The thesis's closed loop: direct output feedback with rate estimators (Ch. 3).

Control law (docs/presets.md):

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
STRUCTURES = ("full", "partial", "position")


class GainNameError(KeyError, ValueError):
    """A gain name the closed loop does not have; the message lists the valid ones.

    A ``KeyError`` (as before) and a ``ValueError``; ``str()`` is the plain message.
    """

    def __init__(self, name, valid, what="gain"):
        self.name, self.valid = name, tuple(valid)
        super().__init__(f"unknown {what} {name!r}; valid: {', '.join(self.valid)}")

    def __str__(self):
        return str(self.args[0])


@dataclass(frozen=True)
class Structure:
    """Which measurements get a position gain and which get a rate estimator.

    ``full``: position gains on all four, estimators on Thm, ST2, ST3 (11 gains, 11 states
    with 3 modes). ``partial``: no strain-rate estimators (7 gains, 9 states).
    """

    position: tuple = CHANNELS
    rate: tuple = ("Thm", "ST2", "ST3")
    g2: float = 10.0
    #: integral action on the angle: x_I' = G_pot theta_ref - Thm, V_a += G_sys G_int x_I
    integral: bool = False
    #: position measurements seen through a first-order low-pass x_f' = G_lp (m - x_f)
    lowpass: tuple = ()

    @classmethod
    def named(cls, name: str, g2: float = 10.0) -> "Structure":
        """One of the thesis's structures by name.

        Parameters
        ----------
        name : {"full", "partial", "position"}
            ``full``: 11 gains (position gains on all four channels, estimators on Thm, ST2,
            ST3); ``partial``: 7 gains (no strain-rate estimators); ``position``: G_sys, G_th.
        g2 : float, optional
            The estimators' fixed g2 (10 in the thesis).

        Returns
        -------
        Structure

        Raises
        ------
        GainNameError
            For another name (a ``KeyError``); the message lists the valid names.
        """
        if name == "full":
            return cls(CHANNELS, ("Thm", "ST2", "ST3"), g2)
        if name == "partial":
            return cls(CHANNELS, ("Thm",), g2)
        if name == "position":
            return cls(("Thm",), (), g2)
        raise GainNameError(name, STRUCTURES, what="structure")

    @property
    def gain_names(self) -> tuple:
        names = ["G_sys"]
        names += [f"G_{SHORT[c]}" for c in self.position]
        names += [f"G_{SHORT[c]}dot" for c in self.rate]
        if self.integral:
            names.append("G_int")
        names += [f"G_est_{SHORT[c]}" for c in self.rate]
        names += [f"G_lp_{SHORT[c]}" for c in self.lowpass]
        return tuple(names)

    @property
    def n_gains(self) -> int:
        return len(self.gain_names)

    @property
    def extended(self) -> bool:
        """True when the law goes beyond the thesis's (integral action or low-pass filters)."""
        return self.integral or bool(self.lowpass)

    @property
    def label(self) -> str:
        if self.extended:
            return "custom"
        for nm in ("full", "partial", "position"):
            s = Structure.named(nm, self.g2)
            if s.position == self.position and s.rate == self.rate:
                return nm
        return "custom"


def all_gain_names() -> tuple:
    """Every gain name the thesis's law (docs/presets.md) knows (for reading experiment files)."""
    s = Structure(CHANNELS, CHANNELS, integral=True)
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
        ni = 1 if s.integral else 0
        nf = len(s.lowpass)
        for c in s.lowpass:
            if c not in s.position:
                raise ValueError(f"low-pass channel {c} has no position gain")
        self.n_states = 2 * n + nr + ni + nf
        self.names = s.gain_names
        self.n_gains = len(self.names)
        Minv = np.linalg.inv(p.M)
        rows = {c: p.T[i] for i, c in enumerate(CHANNELS)}
        self.Tp = np.array([rows[c] for c in s.position]).reshape(len(s.position), n)
        self.Tr = np.array([rows[c] for c in s.rate]).reshape(nr, n)
        mb = Minv @ p.B                          # (n,)
        N = self.n_states
        iw = 2 * n                               # first estimator state
        ix = 2 * n + nr                          # integrator state (if any)
        jf = 2 * n + nr + ni                     # first low-pass state
        A0 = np.zeros((N, N))
        A0[:n, n:2 * n] = np.eye(n)
        A0[n:2 * n, :n] = -Minv @ p.K
        A0[n:2 * n, n:2 * n] = -Minv @ p.C
        if s.integral:
            A0[ix, :n] = -rows["Thm"]            # x_I' = -Thm (+ G_pot theta_ref)
        self.A0 = A0
        self._mb = mb
        # index layout of the gain vector: [G_sys, position, rate, (G_int), est, lowpass]
        npos = len(s.position)
        self.i_sys = 0
        self.i_pos = np.arange(1, 1 + npos)
        self.i_rate = np.arange(1 + npos, 1 + npos + nr)
        self.i_int = np.arange(1 + npos + nr, 1 + npos + nr + ni)
        self.i_est = np.arange(1 + npos + nr + ni, 1 + npos + 2 * nr + ni)
        self.i_lp = np.arange(1 + npos + 2 * nr + ni, 1 + npos + 2 * nr + ni + nf)
        #: gains multiplied by G_sys (bilinear) and gains entering linearly
        self.i_bil = np.arange(1, 1 + npos + nr + ni)
        self.i_lin = np.concatenate([self.i_est, self.i_lp]).astype(int)
        # the law V_a = G_sys (r + sum_j G_j L_j z): one row L_j per gain multiplied by G_sys
        self.law_rows = np.zeros((npos + nr + ni, N))
        for j, c in enumerate(s.position):
            if c in s.lowpass:
                self.law_rows[j, jf + s.lowpass.index(c)] = -1.0
            else:
                self.law_rows[j, :n] = -self.Tp[j]
        for j in range(nr):
            self.law_rows[npos + j, iw + j] = -1.0
        if s.integral:
            self.law_rows[npos + nr, ix] = 1.0
        # bilinear coefficient matrices: A += G_sys * G_j * P_j, P_j = [0; M^{-1} B L_j; 0]
        self.P = np.zeros((npos + nr + ni, N, N))
        self.P[:, n:2 * n, :] = mb[None, :, None] * self.law_rows[:, None, :]
        # linear (estimator, low-pass) matrices: A += G_j * E_j
        self.E = np.zeros((nr + nf, N, N))
        for j in range(nr):
            self.E[j, iw + j, n:2 * n] = self.Tr[j]
            self.E[j, iw + j, iw + j] = -s.g2
        for j, c in enumerate(s.lowpass):
            self.E[nr + j, jf + j, :n] = rows[c]
            self.E[nr + j, jf + j, jf + j] = -1.0

    # ------------------------------------------------------------------ matrices
    def A(self, G) -> np.ndarray:
        """Closed-loop state matrix for gain vector G (ordered as ``names``)."""
        G = np.asarray(G, dtype=float)
        gs = G[0]
        N = self.n_states
        # a (gains) @ (gains, N*N) product: tensordot's own reshaping, without its overhead
        A = self.A0 + gs * (G[self.i_bil] @ self.P.reshape(len(self.P), N * N)).reshape(N, N)
        if len(self.E):
            A = A + (G[self.i_lin] @ self.E.reshape(len(self.E), N * N)).reshape(N, N)
        return A

    def b_ref(self, G) -> np.ndarray:
        """Input vector of the reference r: z' = A z + b_ref r."""
        n = self.plant.n
        b = np.zeros(self.n_states)
        b[n:2 * n] = G[0] * self._mb
        return b

    def b_theta_ref(self, G) -> np.ndarray:
        """Input vector of a set-point angle theta_ref (rad): z' = A z + b theta_ref.

        r = G_th G_pot theta_ref enters the law; with integral action the integrator also
        integrates G_pot theta_ref - Thm.
        """
        b = self.b_ref(G) * self.reference_input(G, 1.0)
        if self.structure.integral:
            b[2 * self.plant.n + len(self.structure.rate)] = self.plant.T[0, 0]
        return b

    def dA(self, G) -> np.ndarray:
        """Stack (n_gains, N, N) of dA/dG_k."""
        G = np.asarray(G, dtype=float)
        out = np.zeros((self.n_gains, self.n_states, self.n_states))
        N = self.n_states
        out[0] = (G[self.i_bil] @ self.P.reshape(len(self.P), N * N)).reshape(N, N)
        out[self.i_bil] = G[0] * self.P
        out[self.i_lin] = self.E
        return out

    def d2A_pairs(self):
        """Nonzero second derivatives: list of (k, l, d2A/dG_k dG_l) with k < l."""
        return [(0, int(k), self.P[j]) for j, k in enumerate(self.i_bil)]

    def d2A(self) -> np.ndarray:
        """Dense (n_gains, n_gains, N, N) second-derivative tensor (constant in G)."""
        out = np.zeros((self.n_gains, self.n_gains, self.n_states, self.n_states))
        for k, l, Pm in self.d2A_pairs():
            out[k, l] = out[l, k] = Pm
        return out

    # ------------------------------------------------------------------ helpers
    def gains_vector(self, gains: dict) -> np.ndarray:
        """Gain vector (ordered as ``names``) from a name -> value mapping.

        Parameters
        ----------
        gains : mapping of str to float
            Gains by name (``self.names``); absent gains are 0, ``G_sys`` defaults to 1.
            A design's ``result.gains`` can be passed as it is.

        Returns
        -------
        numpy.ndarray
            Shape ``(n_gains,)``.

        Raises
        ------
        GainNameError
            For a name this structure does not have (a ``KeyError`` and ``ValueError``); the
            message lists the valid names.

        Examples
        --------
        >>> from beamnlp.plant import preset
        >>> loop = ClosedLoop(preset("experimental"), Structure.named("partial"))
        >>> loop.gains_vector({"G_th": 1.8})
        array([1. , 1.8, 0. , 0. , 0. , 0. , 0. ])
        """
        G = np.zeros(self.n_gains)
        G[0] = 1.0
        for k, v in gains.items():
            if k not in self.names:
                raise GainNameError(k, self.names)
            G[self.names.index(k)] = v
        return G

    def gains_dict(self, G) -> dict:
        """Name -> value mapping of a gain vector (the inverse of ``gains_vector``)."""
        return {k: float(v) for k, v in zip(self.names, G)}

    def position_stiffness(self, G) -> float:
        """B1 G_sys G_th G_pot: the hub torque per rad of angle error (lb in / rad)."""
        if "Thm" not in self.structure.position:
            return 0.0
        j = self.structure.position.index("Thm")
        return float(self.plant.B[0] * G[0] * G[self.i_pos[j]] * self.plant.T[0, 0])

    def reference_input(self, G, theta_ref_rad: float) -> float:
        """r = G_th G_pot theta_ref (docs/presets.md): zero steady-state error without friction."""
        if "Thm" not in self.structure.position:
            return 0.0
        j = self.structure.position.index("Thm")
        return float(G[self.i_pos[j]] * self.plant.T[0, 0] * theta_ref_rad)

    def estimator_state_slice(self) -> slice:
        """The rate-estimator states (not the integrator or low-pass states)."""
        n = self.plant.n
        return slice(2 * n, 2 * n + len(self.structure.rate))

    def va_row(self, G):
        """(c, d_r): V_a = c z + d_r r (V), the law as an output of the closed loop."""
        G = np.asarray(G, dtype=float)
        return G[0] * (G[self.i_bil] @ self.law_rows), G[0]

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
        Cy[4], d = self.va_row(G)          # V_a = G_sys (r - GP m - GV w + G_int x_I)
        D = np.zeros((5, 1))
        D[4, 0] = d
        return control.ss(A, b, Cy, D, inputs=["r"], outputs=list(CHANNELS) + ["Va"])


def thesis_law_equivalent(structure: Structure, G) -> tuple:
    """Rewrite a low-pass law as the thesis's law (position gains + rate estimators).

    A low-pass x' = G_lp (m - x) fed back with gain G_c is exactly the thesis's position gain
    G_c on m plus a rate estimator on m with g0 = G_lp / g2 and rate gain G_cdot = -G_c / g0,
    since m - w/g0 = G_lp/(s + G_lp) m for w = (s/g2)/(s/(g0 g2) + 1) m. So any simulator or
    analog computer that implements the thesis's law implements the low-pass law too.
    Integral action is carried over as it is (``G_int``; the project's simulator runs it).

    Returns (Structure, gains mapping) of the equivalent law, or None.
    """
    G = np.asarray(G, dtype=float)
    names = structure.gain_names
    val = dict(zip(names, G))
    gains = {"G_sys": val["G_sys"]}
    rate = list(structure.rate)
    for c in structure.position:
        gains[f"G_{SHORT[c]}"] = val[f"G_{SHORT[c]}"]
    for c in structure.rate:
        gains[f"G_{SHORT[c]}dot"] = val[f"G_{SHORT[c]}dot"]
        gains[f"G_est_{SHORT[c]}"] = val[f"G_est_{SHORT[c]}"]
    for c in structure.lowpass:
        if c in structure.rate:
            return None                       # one estimator per channel in the thesis's law
        g0 = val[f"G_lp_{SHORT[c]}"] / structure.g2
        gains[f"G_est_{SHORT[c]}"] = g0
        gains[f"G_{SHORT[c]}dot"] = -val[f"G_{SHORT[c]}"] / g0
        rate.append(c)
    if structure.integral:
        gains["G_int"] = val["G_int"]
    order = tuple(c for c in CHANNELS if c in rate)
    return Structure(structure.position, order, structure.g2, integral=structure.integral), gains
