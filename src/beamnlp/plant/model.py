"""The beam-on-motor plant: one frozen object used by design, simulation and diagnosis.

Units: lb, in, s, rad, V (the thesis's). Generalised coordinates q = [theta, q_1 .. q_N]
(theta the hub angle in rad, q_i modal amplitudes in in). The plant is

    M q'' + C q' + K q = B V_a,        m = T q,

with V_a the amplifier input (V) and m = [Thm, ST1, ST2, ST3] (V).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import beam

#: names of the measurement channels, in the order of the rows of ``T``
CHANNELS = ("Thm", "ST1", "ST2", "ST3")

#: tabulated integrals of the thesis (App. A.2), in units of L, L^2, 1/L^3
THESIS_B = (1.855, 0.964, 1.0016)
THESIS_ALPHA = (-0.77, -0.089, -0.0325)
THESIS_GAMMA = (22.936, 468.04, 3812.8)
THESIS_BETA_L = (1.8751, 4.6941, 7.8548)
#: App. B final tuned damping in the tabulated modal coordinates (lb s/in) and the hub's
THESIS_MODAL_C = (0.0005, 0.00008, 0.00003)
THESIS_HUB_C = 0.72
#: modal damping ratios equivalent to THESIS_MODAL_C (docs/presets.md)
THESIS_ZETA = (0.0131, 0.00064, 0.000083)


@dataclass(frozen=True)
class BeamParams:
    """Uniform Euler-Bernoulli beam: length (in), EI (lb in^2), mass per length (lb s^2/in^2)."""

    length: float = 44.5
    EI: float = 246.0
    mass_per_length: float = 6.9e-5
    #: extra inertia at the hub beyond the beam's m L^3/3 (lb in s^2), e.g. motor + gearbox
    hub_inertia: float = 0.0


@dataclass(frozen=True)
class MotorParams:
    """Motor and amplifier: torque = input_gain V_a - back_emf theta' (lb in).

    ``drive`` is ``torque`` (current amplifier, experimental system) or ``voltage``
    (example system: back EMF K_T K_B / R_a acts as hub damping).
    """

    drive: str = "torque"
    input_gain: float = 0.7625       # B1, lb in / V
    back_emf: float = 0.0            # K_T K_B / R_a, lb in s


@dataclass(frozen=True)
class Instruments:
    """Pot and strain gauges.

    pot_gain: Thm = pot_gain * theta (V/rad). Strain eps = c y''(x) (c = half thickness, in);
    gauge volts = bridge_gain (V per microstrain) * 1e6 * eps. Gauge positions are x / L.
    """

    pot_gain: float = 10.0 / np.pi
    half_thickness: float = 0.0156
    bridge_gain: tuple = (0.01, 0.01, 0.01)
    gauge_positions: tuple = (0.0, 0.2164, 0.4964)


@dataclass(frozen=True)
class Plant:
    """A linear beam-on-motor model (see module docstring for the equations and units)."""

    name: str
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    B: np.ndarray            # (n,) input vector for V_a
    T: np.ndarray            # (4, n) measurement matrix, rows CHANNELS
    integrals: str           # "thesis" | "exact"
    damping: str             # "thesis" | "none" | "custom"
    beam: BeamParams = field(default_factory=BeamParams)
    motor: MotorParams = field(default_factory=MotorParams)
    instruments: Instruments = field(default_factory=Instruments)
    #: int phi_i^2 dx of each mode (its modal mass is m * this), for the nonlinear terms
    phi2: np.ndarray = None
    #: beta_i L of the clamped-free modes used as the basis
    beta_l: np.ndarray = None

    @property
    def n(self) -> int:
        """Number of generalised coordinates (1 + number of modes)."""
        return self.M.shape[0]

    @property
    def n_modes(self) -> int:
        return self.n - 1

    @property
    def state_matrices(self):
        """First-order form x' = A x + b V_a, x = [q, q'] (2n states); y = Cy x."""
        n = self.n
        Minv = np.linalg.inv(self.M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -Minv @ self.K
        A[n:, n:] = -Minv @ self.C
        b = np.zeros(2 * n)
        b[n:] = Minv @ self.B
        Cy = np.zeros((len(CHANNELS), 2 * n))
        Cy[:, :n] = self.T
        return A, b, Cy

    def open_loop_eigenvalues(self) -> np.ndarray:
        A, _, _ = self.state_matrices
        ev = np.linalg.eigvals(A)
        return ev[np.lexsort((ev.imag, ev.real))]

    def frequencies(self) -> np.ndarray:
        """Positive imaginary parts of the distinct oscillatory eigenvalue pairs, ascending (rad/s)."""
        ev = self.open_loop_eigenvalues()
        return np.sort(ev.imag[ev.imag > 1e-9])

    def truncated(self, n_modes: int) -> "Plant":
        """The same plant with only its first ``n_modes`` beam modes (a Galerkin truncation:
        the leading rows and columns of M, C, K, B, T). Every entry of those matrices belongs
        to the hub or to one mode (the modes are uncoupled but for the hub), so for
        ``build_plant``'s plants this equals building with ``count=n_modes``. Used by the
        design's continuation in model order (``design.nlp``, ``order_continuation``)."""
        k = int(n_modes)
        if not 1 <= k <= self.n_modes:
            raise ValueError(f"cannot truncate a {self.n_modes}-mode plant to {n_modes} modes")
        if k == self.n_modes:
            return self
        n = k + 1

        def cut(a, rows=True):
            out = np.array(a[:n, :n] if a.ndim == 2 and rows else a[..., :n])
            out.setflags(write=False)
            return out

        return self.with_changes(M=cut(self.M), C=cut(self.C), K=cut(self.K), B=cut(self.B),
                                 T=cut(self.T, rows=False),
                                 phi2=None if self.phi2 is None else np.array(self.phi2[:k]),
                                 beta_l=None if self.beta_l is None else np.array(self.beta_l[:k]))

    def with_changes(self, **kw) -> "Plant":
        """A copy with some fields replaced (the plant itself is frozen)."""
        from dataclasses import replace

        return replace(self, **kw)

    def to_statespace(self):
        """Open loop as a python-control ``StateSpace`` (input V_a, outputs CHANNELS).

        Needs the optional extra ``beamnlp[control]``.
        """
        try:
            import control
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("python-control is optional: pip install 'beamnlp[control]'") from exc
        A, b, Cy = self.state_matrices
        return control.ss(A, b.reshape(-1, 1), Cy, np.zeros((len(CHANNELS), 1)),
                          inputs=["Va"], outputs=list(CHANNELS))


def _strain_rows(inst: Instruments, beam_p: BeamParams, beta_l, scale) -> np.ndarray:
    """Gauge rows (3, N): volts per unit modal amplitude of each mode."""
    L = beam_p.length
    rows = np.zeros((3, len(beta_l)))
    for g, pos in enumerate(inst.gauge_positions):
        for i, bl in enumerate(beta_l):
            curv = beam.mode_shape(np.array([pos * L]), bl, L, derivative=2)[0]
            rows[g, i] = inst.bridge_gain[g] * 1e6 * inst.half_thickness * scale[i] * curv
    return rows


def build_plant(
    name: str = "experimental",
    *,
    integrals: str = "thesis",
    count: int = 3,
    damping: str = "thesis",
    beam_p: BeamParams | None = None,
    motor: MotorParams | None = None,
    instruments: Instruments | None = None,
    hub_damping: float | None = None,
    zeta: tuple | None = None,
) -> Plant:
    """Assemble M, C, K, B, T.

    Parameters
    ----------
    integrals : ``thesis`` (the tabulated App. A.2 values, 3 modes) or ``exact`` (computed
        integrals of ``count`` standard clamped-free modes).
    damping : ``thesis`` (App. B: hub 0.72 lb in s and the tuned modal terms) or ``none``.
        The motor's back EMF is part of the motor, not of ``damping``, and is always present.
    hub_damping, zeta : override the hub's viscous coefficient (lb in s) and the modal
        damping ratios (one per mode; missing ones follow the D ~ 1/omega rule).
    """
    beam_p = beam_p or BeamParams()
    motor = motor or MotorParams()
    inst = instruments or Instruments()
    L, EI, m = beam_p.length, beam_p.EI, beam_p.mass_per_length

    if integrals == "thesis":
        count = 3
        bvec = np.array(THESIS_B)
        phi2 = bvec * L
        alpha = np.array(THESIS_ALPHA) * L ** 2
        kmod = EI * np.array(THESIS_GAMMA) / L ** 3
        beta_l = np.array(THESIS_BETA_L)
        scale = np.sqrt(bvec)       # tabulated modes are psi_i scaled by sqrt(b_i)
    elif integrals == "exact":
        ints = beam.mode_integrals(count, L)
        phi2 = ints["phi2"]
        alpha = -ints["x_phi"]
        kmod = EI * ints["curv2"]
        beta_l = ints["beta_l"]
        scale = np.ones(count)
    else:
        raise ValueError(f"integrals must be 'thesis' or 'exact', not {integrals!r}")

    n = count + 1
    M = np.zeros((n, n))
    M[0, 0] = m * L ** 3 / 3 + beam_p.hub_inertia
    M[0, 1:] = M[1:, 0] = m * alpha
    M[1:, 1:] = np.diag(m * phi2)
    K = np.zeros((n, n))
    K[1:, 1:] = np.diag(kmod)

    if damping not in ("thesis", "none"):
        raise ValueError(f"damping must be 'thesis' or 'none', not {damping!r}")
    C = np.zeros((n, n))
    if hub_damping is not None:
        C[0, 0] = hub_damping
    elif damping == "thesis":
        C[0, 0] = THESIS_HUB_C
    if damping == "thesis" or zeta is not None:
        if integrals == "thesis" and zeta is None:
            C[1:, 1:] = np.diag(THESIS_MODAL_C)
        else:
            z = _modal_zetas(count, beta_l, zeta)
            C[1:, 1:] = np.diag(2 * z * np.sqrt(kmod * m * phi2))
    C[0, 0] += motor.back_emf

    B = np.zeros(n)
    B[0] = motor.input_gain
    T = np.zeros((4, n))
    T[0, 0] = inst.pot_gain
    T[1:, 1:] = _strain_rows(inst, beam_p, beta_l, scale)
    for a in (M, C, K, B, T):
        a.setflags(write=False)
    dmp = damping if (hub_damping is None and zeta is None) else "custom"
    return Plant(name=name, M=M, C=C, K=K, B=B, T=T, integrals=integrals, damping=dmp,
                 beam=beam_p, motor=motor, instruments=inst, phi2=phi2, beta_l=beta_l)


def _modal_zetas(count, beta_l, zeta=None) -> np.ndarray:
    """Damping ratios per mode: given ones first, then zeta_3 (omega_3/omega_i)^2 (D ~ 1/omega)."""
    base = list(THESIS_ZETA if zeta is None else zeta)[:count]
    j = len(base) - 1
    z = np.zeros(count)
    z[:len(base)] = base
    # clamped-free omega ~ (beta L)^2, so zeta_j (omega_j / omega_i)^2 = zeta_j (bl_j / bl_i)^4
    z[len(base):] = base[j] * (beta_l[j] / beta_l[len(base):]) ** 4
    return z


def preset(name: str, **kw) -> Plant:
    """One of the pinned presets (docs/presets.md).

    Parameters
    ----------
    name : {"experimental", "example"}
        ``experimental``: the torque-driven rig (B1 = 0.7625 lb in/V, no back EMF);
        ``example``: the voltage-driven system with the back EMF exaggerated to 100.
    **kw
        Passed to ``build_plant`` (e.g. ``integrals="exact", count=6``, ``damping="none"``).

    Returns
    -------
    Plant

    Raises
    ------
    KeyError
        For another name; the message lists the presets.

    Examples
    --------
    >>> p = preset("experimental")
    >>> [round(f, 2) for f in p.frequencies()]
    [14.11, 36.45, 66.32]
    """
    if name == "experimental":
        motor = MotorParams(drive="torque", input_gain=2.0 * 6.1 / 16.0, back_emf=0.0)
    elif name == "example":
        # B1 = G_A K_T / R_a with R_a = 1.02552; back EMF exaggerated to 100 (Ch. 2)
        motor = MotorParams(drive="voltage", input_gain=2.0 * 6.1 / 16.0 / 1.02552, back_emf=100.0)
    else:
        raise UnknownPresetError(name)
    kw.setdefault("motor", motor)
    return build_plant(name, **kw)


PRESETS = ("experimental", "example")


class UnknownPresetError(KeyError, ValueError):
    """A preset name other than ``PRESETS``; ``str()`` lists the valid ones."""

    def __str__(self):
        return f"unknown preset {self.args[0]!r}; valid: {', '.join(PRESETS)}"
