"""Time-domain simulation of an experiment: exact discretization with stick-slip events.

Plant (true, see ``truth.py``): M q'' + C q' + K q = B u + e_0 tau_f + F_nl, units lb, in,
s, rad, V; u the amplifier input (V), tau_f the hub friction torque (lb in, opposing motion),
F_nl the optional App. A.2 nonlinear terms. Measurements m = T_true q + n (V), n the sensor
noise (strain channels only). The law of docs/presets.md,

    V_cmd = G_sys (r - GP . m - GV . w),      w_j' = g0_j (m_j' - g2 w_j),  w(0) = 0,

is realised with xi_j = w_j - g0_j m_j (xi' = -g0 g2 xi - g0^2 g2 m), so the estimators take
the noisy m itself, not its derivative. u = sat(V_cmd(t - delay) + offset); the logged Va is
V_cmd (before delay, offset and saturation). The delay's pre-history is zero: the run starts at
t0 and nothing was commanded before it, so V_cmd(t - delay) = 0 for t < t0 + delay (the first
step, closed or open loop, reaches the amplifier ``delay`` late too).

Integration: the state is advanced over an internal grid (step <= ``step_s``, default 1 ms,
refined so that it divides the sample interval, the control period and the delay) with the
exact zero-order-hold discretization expm([[A, B], [0, 0]] h) of the linear part; inputs that
are not part of the linear system (friction torque, noise, delayed/saturated command, the
nonlinear terms) are held over each step; the nonlinear forces are extrapolated linearly
over the step (second-order exponential integrator), with the hub-inertia term m sum(beta q^2)
theta'' taken at the current instant ((M + dJ e0 e0') q'' = Q, Sherman-Morrison). With a continuous law and no delay or saturation
the controller is inside the linear system, so a linear run is exact to rounding. A
continuous law's delayed command ramps over each step between its values at t_k - D and
t_k+1 - D (first-order hold, second order in h; both are known since D >= h). In the open
loop the logged Va is interpolated linearly between samples (first-order hold, also exact).

Stick-slip (``coulomb_friction``): in slip the hub sees -f sign(theta'); a sign change of
theta' inside a step is located (regula falsi on the exact partial-step solution) and the hub
stops there. In stick the hub is locked (theta' = 0 exactly, theta constant) while the beam
modes move as a clamped beam (the locked reduced system is discretized exactly as well); the
constraint torque tau_app = e_0' Q - M_0m M_mm^-1 Q_m (Q the non-friction generalized force)
is evaluated at every grid point, and the hub breaks away when |tau_app| > stiction.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from ..loop.closedloop import SHORT
from ..metrics import fit_percent  # noqa: F401  (re-exported: beamnlp.sim.fit_percent)
from ..plant.model import CHANNELS, Plant
from .blas import single_thread_blas
from .discrete import discretise
from .effects import Effects, parse_effects
from .truth import map_coordinates, measurement_matrix, true_plant

DEFAULT_STEP_S = 1e-3
#: |theta'| (rad/s) below which a slipping hub under a sub-breakaway torque is at rest
STICK_VELOCITY = 1e-6
#: events inside a step are located to h / 2**EVENT_BITS
EVENT_BITS = 14


def _kernel():
    """The compiled step loop (``beamnlp.sim._kernel.run_steps``), or None without numba (or
    with ``BEAMNLP_SIM_KERNEL=python``): then ``_Sim._run_fast``, the same steps in numpy."""
    global _KERNEL
    if _KERNEL is None:
        import os

        _KERNEL = False
        if os.environ.get("BEAMNLP_SIM_KERNEL", "") != "python":
            try:
                from ._kernel import run_steps
            except ImportError:
                pass
            else:
                _KERNEL = run_steps
    return _KERNEL or None


_KERNEL = None


class SimulationDiverged(FloatingPointError):
    """A run whose record left the range where its numbers mean anything (non-finite, or
    beyond any rig's volts): what a caller scoring models treats as a diverged model."""


class SimulationFailed(RuntimeError):
    """The integrator could not finish the run (the second simulator's solve_ivp failed, or
    an event storm): a model that cannot be simulated, not a bug."""


def recorded_channels(va, m, rec_noise, rng) -> dict:
    """The logged record: "Va" and each instrument channel of ``m`` (samples x 4, in CHANNELS
    order), with white recording noise of ``rec_noise`` V rms drawn from ``rng`` channel by
    channel (the same draws in every simulator that calls this)."""
    channels = {"Va": va}
    for i, c in enumerate(CHANNELS):
        y = m[:, i]
        if rec_noise > 0:
            y = y + rec_noise * rng.standard_normal(len(y))
        channels[c] = y
    return channels


@dataclass
class SimResult:
    """A simulated record on the experiment's sample times.

    ``channels``: "Va" (V, the logged command) and "Thm", "ST1", "ST2", "ST3" (V, what the
    instruments read, with sensor noise and recording noise as configured).
    ``states``: (len(t), 2n) true-plant state [q, q'] (rad, in; rad/s, in/s).
    ``torque``: motor torque B_0 u - (K_T K_B / R_a) theta' (lb in; the back-EMF term is zero
    for the torque-driven experimental system); ``friction``: hub friction torque (lb in,
    the constraint torque while stuck); ``stuck``: True where the hub is locked.
    """

    t: np.ndarray
    channels: dict
    states: np.ndarray
    torque: np.ndarray
    friction: np.ndarray
    stuck: np.ndarray
    plant: Plant
    info: dict = field(default_factory=dict)

    @property
    def theta(self) -> np.ndarray:
        """Hub angle (rad)."""
        return self.states[:, 0]

    @property
    def theta_dot(self) -> np.ndarray:
        return self.states[:, self.plant.n]

    @property
    def peak_torque(self) -> float:
        return float(np.max(np.abs(self.torque))) if len(self.torque) else 0.0

    @property
    def rms_torque(self) -> float:
        return float(np.sqrt(np.mean(self.torque ** 2))) if len(self.torque) else 0.0


class _Law:
    """The controller's gains arranged per channel (Thm, ST1, ST2, ST3)."""

    def __init__(self, gains: dict, g2: float, Tm: np.ndarray, pot_gain: float, theta_ref: float):
        self.Gs = float(gains.get("G_sys", 1.0))
        self.GP = np.array([gains.get(f"G_{SHORT[c]}", 0.0) for c in CHANNELS], dtype=float)
        GV = np.array([gains.get(f"G_{SHORT[c]}dot", 0.0) for c in CHANNELS], dtype=float)
        g0 = np.array([gains.get(f"G_est_{SHORT[c]}", 0.0) for c in CHANNELS], dtype=float)
        self.rate = [i for i in range(4) if g0[i] != 0.0]      # estimator channels
        self.g0 = g0[self.rate]
        self.GV = GV[self.rate]
        self.g2 = float(g2)
        self.lam = self.g0 * self.g2
        self.Tr = Tm[self.rate]
        self.r = float(self.GP[0] * pot_gain * theta_ref)    # r = G_th G_pot theta_ref
        # V_cmd = Kq q + Kxi xi + Gs r + Kn n   (n: noise on the four channels)
        Kn = self.GP.copy()
        for j, c in enumerate(self.rate):
            Kn[c] += self.GV[j] * self.g0[j]
        self.Kn = -self.Gs * Kn
        self.Kq = self.Kn @ Tm
        # integral action (the loop's Structure(integral=True)): x_I' = G_pot theta_ref - Thm,
        # V_cmd += G_sys G_int x_I. The reference slot holds r = G_th G_pot theta_ref, so the
        # integrator reads it as r / G_th.
        self.Gint = float(gains.get("G_int", 0.0))
        self.ni = 1 if self.Gint != 0.0 else 0
        if self.ni and self.GP[0] == 0.0:
            raise ValueError("integral action (G_int) needs a position gain G_th on the pot")
        self.Kxi = np.concatenate([-self.Gs * self.GV, [self.Gs * self.Gint] * self.ni])

    @property
    def nr(self) -> int:
        return len(self.rate)


# input vector layout (held constant over a step)
IU, IT, IR, IN, IO, IF = 0, 1, 2, 3, 7, 8


def simulate_experiment(exp, effects=None, *, seed: int = 0, noise: bool = True,
                        recording_noise: float = 0.0, nonlinear: bool = False,
                        step_s: float = DEFAULT_STEP_S, control_rate_hz: float | None = None,
                        sample_to_sample: bool = True):
    """Simulate ``exp`` (an ``Experiment``) on its sample times ``exp.t``.

    Parameters
    ----------
    exp : beamnlp.experiment.Experiment. Closed loop when ``exp.gains`` is a mapping (the
        structure follows from which gains are nonzero; estimators exist for nonzero G_est_*),
        open loop (the logged ``exp.channels["Va"]`` drives the model, linearly interpolated)
        when it is None. Initial state from ``exp.initial_state()``, estimators start at w = 0.
    effects : mapping in the vocabulary of docs/formats.md section 5 (or an ``Effects``), None = nominal.
    seed : seeds the sensor noise and the recording noise (independent streams).
    noise : False switches ``sensor_noise`` off (the noise-free prediction).
    recording_noise : white noise (V rms) added to the logged Thm..ST3, not fed back.
    nonlinear : add App. A.2's q_i^2 and q_i theta' terms (signs from Lagrange's equations).
    step_s : largest internal step (s).
    control_rate_hz : None = continuous-time law; a rate = the law sampled with a ZOH.
    sample_to_sample : a linear run (no friction, noise, nonlinear terms or shaper) steps from
        sample to sample, which is exact; False forces the internal grid of ``step_s`` (tests).
    """
    eff = parse_effects(effects)
    if eff.truth_only:
        raise ValueError(f"{', '.join(eff.truth_only)}: truth-only effect(s), run by the second "
                         "simulator only (beamnlp.sim.ivp, integrator: ivp)")
    if not noise:
        eff = eff.without_noise()
    with single_thread_blas():
        return _Sim(exp, eff, seed, recording_noise, nonlinear, step_s, control_rate_hz,
                    sample_to_sample).run()


@dataclass(slots=True)
class _State:
    """What changes from step to step: the state vector and the hub's stick-slip state."""

    z: np.ndarray                 # [q, q', xi (estimators), x_I (integrator)]
    lock: bool = False            # the hub is stuck
    d: float = 0.0                # slip direction, sign(theta')
    theta_lock: float = 0.0       # the stuck hub's angle
    dptr: int = 0                 # grid index of t_k - D (the delayed command)
    held: float = 0.0             # sampled law: the held command
    xi_d: np.ndarray | None = None    # sampled law: the estimators' state
    m_prev: np.ndarray | None = None  # sampled law: the last measured rate channels
    xI_d: float = 0.0             # sampled law: the integrator state
    F_prev: np.ndarray | None = None  # the nonlinear forces of the last step
    stuck_steps: int = 0
    events: dict = field(default_factory=lambda: {"stick": 0, "breakaway": 0, "reversal": 0})


@dataclass(slots=True)
class _Inputs:
    """The state-independent inputs on the grid (plain lists: indexed every step)."""

    grid: list
    dts: list
    keys: list                    # step / h (rounded): the discretization cache key
    std: list                     # the step is the standard h
    V: np.ndarray | None = None   # (K+1, nv): the input vector of each step (noise, r, offset preset)
    cmd_const: list | None = None     # V_cmd - kz . z (reference and noise parts)
    smooth: list | None = None        # kz . z at every grid point (the command's state part)
    est: tuple | None = None      # sampled law: the estimator's ramp-invariant coefficients
    r_grid: list | None = None
    is_ctrl: list | None = None
    u_open: list | None = None    # open loop: u at the start and at the end of each step
    u_end: list | None = None
    va_log: list | None = None
    fs_j: list | None = None      # FOH delay: t_k - D and t_k+1 - D on the grid (index, weight)
    fs_w: list | None = None
    fe_j: list | None = None
    fe_w: list | None = None
    ramp: np.ndarray | None = None
    disc_slip: tuple | None = None    # (Phi, Gamma0, Gamma1) of the standard step
    disc_lock: tuple | None = None


class _Record:
    """The logged record: per grid point (command, input, friction, stuck) and the state at
    every sample (the step's state vector itself: it is not changed once recorded)."""

    __slots__ = ("rec_at", "rec_arr", "at", "z", "cmd", "u", "f", "stuck")

    def __init__(self, sim, K1):
        ns = len(sim.sample_idx)
        rec_at = np.full(K1, -1)
        # several samples could map to one grid point only if samples are closer than tol
        rec_at[sim.sample_idx] = np.arange(ns)
        ks = np.flatnonzero(rec_at >= 0)
        self.rec_at, self.at = rec_at.tolist(), (ks, rec_at[ks])
        self.rec_arr = rec_at
        self.z = [None] * ns
        self.cmd, self.u, self.f, self.stuck = [0.0] * K1, [0.0] * K1, [0.0] * K1, [False] * K1

    def store(self, k, st, u, tau_f):
        self.u[k] = u
        self.f[k] = tau_f
        self.stuck[k] = st.lock
        j = self.rec_at[k]
        if j >= 0:
            self.z[j] = st.z


class _Sim:
    def __init__(self, exp, eff: Effects, seed, recording_noise, nonlinear, step_s, control_rate_hz,
                 sample_to_sample=True):
        self.exp, self.eff, self.seed = exp, eff, int(seed)
        self.rec_noise = float(recording_noise)
        self.nonlinear = bool(nonlinear)
        nominal = exp.plant
        self.plant = p = true_plant(nominal, eff)
        self.n = n = p.n
        self.Tm = measurement_matrix(p, eff)
        q0, qd0 = exp.initial_state()
        self.x0 = np.concatenate([map_coordinates(nominal, p, q0), map_coordinates(nominal, p, qd0)])
        self.open = exp.gains is None
        self.sampled = (not self.open) and control_rate_hz is not None
        self.Tc = 1.0 / float(control_rate_hz) if self.sampled else None
        if self.open:
            self.law = None
            self.mode = "open"
        else:
            self.law = _Law(exp.gains, exp.g2, self.Tm, nominal.instruments.pot_gain,
                            np.radians(exp.reference_deg))
            if self.sampled:
                self.mode = "sampled"
            elif eff.delay_s > 0 or eff.saturation_volts is not None:
                self.mode = "split"
            else:
                self.mode = "linear"
        self.ctrl_states = self.mode in ("linear", "split")
        self.nr = self.law.nr if self.ctrl_states else 0
        self.ni = self.law.ni if (self.law is not None and not self.open) else 0
        self.N = 2 * n + self.nr + (self.ni if self.ctrl_states else 0)
        self.nv = IF + (n if nonlinear else 0)
        self.step_s = float(step_s)
        M = np.asarray(p.M)
        self.Minv = np.linalg.inv(M)
        L = np.zeros((n, n))
        L[1:, 1:] = np.linalg.inv(M[1:, 1:])
        self.Llock = L
        # tau_app = w . Q,  Q = -K q - C q' + B u + F   (with theta' = 0)
        w = np.zeros(n)
        w[0] = 1.0
        w[1:] = -M[0, 1:] @ L[1:, 1:]
        self.wlock = w
        self.cont = {"slip": self._continuous(self.Minv), "lock": self._continuous(L)}
        # inputs that ramp over a step: the open-loop Va (linear interpolation) and the
        # nonlinear forces (linear extrapolation from the last step: a 2nd-order exponential
        # integrator for them)
        # a continuous law's delayed command ramps over each step between its (known) values
        # at t_k - D and t_k+1 - D: a first-order hold, second order in h (a zero-order hold
        # acts as an extra h/2 of delay)
        self.foh_delay = self.mode == "split" and eff.delay_s > 0
        self.ramp_u = self.open or self.foh_delay
        self.foh = self.open or self.nonlinear or self.foh_delay
        self._cache = {}
        self.Kmat, self.Cmat, self.Bvec = np.asarray(p.K), np.asarray(p.C), np.asarray(p.B)
        self.mass = p.beam.mass_per_length
        self.beta = np.asarray(p.phi2, dtype=float) if p.phi2 is not None else np.zeros(n - 1)
        # tau_app = tz . z + tb u + wlock . F  (the torque the locked hub must resist)
        self.tz = np.zeros(self.N)
        self.tz[:n] = -self.wlock @ self.Kmat
        self.tz[n:2 * n] = -self.wlock @ self.Cmat
        self.tb = float(self.wlock @ self.Bvec)
        self.kz = None                  # V_cmd = kz . z + cmd_const[k] (continuous law)
        if self.mode in ("linear", "split"):
            self.kz = np.zeros(self.N)
            self.kz[:n] = self.law.Kq
            self.kz[2 * n:] = self.law.Kxi
        self._grid(sample_to_sample)    # h, grid, sample_idx, is_ctrl, coarse
        self._noise()                   # noise, rec_rng

    # ----------------------------------------------------------------- matrices
    def _continuous(self, Minv):
        n, N, p = self.n, self.N, self.plant
        A = np.zeros((N, N))
        Bm = np.zeros((N, self.nv))
        A[:n, n:2 * n] = np.eye(n)
        A[n:2 * n, :n] = -Minv @ p.K
        A[n:2 * n, n:2 * n] = -Minv @ p.C
        bu = Minv @ p.B
        Bm[n:2 * n, IT] = Minv[:, 0]
        if self.nonlinear:
            Bm[n:2 * n, IF:IF + n] = Minv
        if self.mode != "linear":
            Bm[n:2 * n, IU] = bu
        if self.ctrl_states:
            law = self.law
            for j, c in enumerate(law.rate):
                k = 2 * n + j
                A[k, :n] = -law.g0[j] * law.lam[j] * self.Tm[c]
                A[k, k] = -law.lam[j]
                Bm[k, IN + c] = -law.g0[j] * law.lam[j]
            if law.ni:
                k = 2 * n + law.nr
                A[k, :n] = -self.Tm[0]
                Bm[k, IN + 0] = -1.0
                Bm[k, IR] = 1.0 / law.GP[0]
        if self.mode == "linear":
            law = self.law
            A[n:2 * n, :n] += np.outer(bu, law.Kq)
            A[n:2 * n, 2 * n:] += np.outer(bu, law.Kxi)
            Bm[n:2 * n, IR] = bu * law.Gs
            Bm[n:2 * n, IN:IN + 4] += np.outer(bu, law.Kn)
            Bm[n:2 * n, IO] = bu
        return A, Bm

    def _disc(self, kind: str, h: float):
        """(Phi, Gamma0, Gamma1) of the exact ZOH (and FOH ramp) discretization over h."""
        A, Bm = self.cont[kind]
        return discretise(A, Bm, h, self.foh)

    def _disc_cached(self, kind, key, h):
        k = (kind, key)
        if k not in self._cache:
            self._cache[k] = self._disc(kind, h)
        return self._cache[k]

    def _generator(self, kind: str, h: float) -> np.ndarray:
        """G with y(t) = expm(G t) y(0), y = [z, v, ramp]: inputs v + ramp t / h over a step h."""
        A, Bm = self.cont[kind]
        N, nv = self.N, self.nv
        foh = self.foh
        size = N + nv * (2 if foh else 1)
        G = np.zeros((size, size))
        G[:N, :N] = A
        G[:N, N:N + nv] = Bm
        if foh:
            G[N:N + nv, N + nv:] = np.eye(nv) / h
        return G

    def _table(self, kind: str):
        """X[j] = expm(G h / 2^j), j = 0..EVENT_BITS, for the standard step h (by squaring)."""
        key = ("table", kind)
        if key not in self._cache:
            G = self._generator(kind, self.h)
            X = [expm(G * (self.h / 2 ** EVENT_BITS))]
            for _ in range(EVENT_BITS):
                X.append(X[-1] @ X[-1])
            self._cache[key] = X[::-1]
        return self._cache[key]

    # ----------------------------------------------------------------- grid
    def _grid(self, sample_to_sample: bool):
        """The internal grid: step h, grid points, the grid index of every sample, control instants."""
        t = np.asarray(self.exp.t, dtype=float)
        t0, tend = t[0], t[-1]
        hmax = self.step_s
        D = self.eff.delay_s
        e = self.eff
        # a linear run (no events, no held nonlinear inputs) is exact for any step: step from
        # sample to sample
        shaped = getattr(self.exp, "reference_shaper", None) is not None and not self.open
        self.coarse = sample_to_sample and (not e.friction and not e.noisy and not self.nonlinear
                                            and not shaped
                                            and (self.mode == "linear"
                                                 or (self.open and D == 0 and e.saturation_volts is None)))
        if self.sampled:
            base_p = self.Tc
        elif D > 0 and self.mode != "open":
            base_p = D
        else:
            d = np.diff(t)
            base_p = float(np.median(d)) if len(d) else hmax
        h = base_p / max(1, int(np.ceil(base_p / hmax - 1e-9)))
        if self.coarse:
            d = np.diff(t)
            h = float(np.median(d)) if len(d) else hmax
        K0 = int(np.floor((tend - t0) / h + 1e-9))
        pts = [t0 + h * np.arange(K0 + 1), t]
        if self.open and D > 0:
            # the delayed logged Va is piecewise linear with corners at t + D and a jump from the
            # zero pre-history at t0 + D: put them on the grid so the ramp hold stays exact
            pts.append(np.concatenate([[t0 + D], t + D]))
        ctrl_t = None
        if self.sampled:
            nc = int(np.floor((tend - t0) / self.Tc + 1e-9))
            ctrl_t = t0 + self.Tc * np.arange(nc + 1)
            pts.append(ctrl_t)
            if D > 0:
                sh = ctrl_t + D
                pts.append(sh[sh <= tend])
        allp = np.sort(np.concatenate(pts))
        allp = allp[(allp >= t0) & (allp <= tend)]
        tol = 1e-6 * h
        keep = np.concatenate([[True], np.diff(allp) > tol])
        grid = allp[keep]
        idx = np.clip(np.searchsorted(grid, t - tol), 0, len(grid) - 1)
        self.h, self.grid, self.sample_idx = h, grid, idx
        self.is_ctrl = np.zeros(len(grid), dtype=bool)
        if ctrl_t is not None:
            ci = np.clip(np.searchsorted(grid, ctrl_t - tol), 0, len(grid) - 1)
            self.is_ctrl[ci] = True
        self.is_ctrl[0] = self.sampled

    # ----------------------------------------------------------------- noise
    def _noise(self):
        """Sensor noise on the grid (white and hum, strain channels) and the recording-noise stream."""
        K1 = len(self.grid)
        ss = np.random.SeedSequence(self.seed)
        s_white, s_hum, s_rec = ss.spawn(3)
        noise = np.zeros((K1, 4))
        e = self.eff
        if e.noise_rms > 0:
            noise[:, 1:] += e.noise_rms * np.random.default_rng(s_white).standard_normal((K1, 3))
        if e.hum_volts > 0:
            ph = np.random.default_rng(s_hum).uniform(0, 2 * np.pi, 3)
            noise[:, 1:] += e.hum_volts * np.sin(2 * np.pi * e.hum_hz * self.grid[:, None] - 0 + ph[None, :])
        self.noise = noise
        self.rec_rng = np.random.default_rng(s_rec)

    # ----------------------------------------------------------------- run
    def run(self, fast: bool = True) -> SimResult:
        """Step the state over the grid (``_step``); the record on the experiment's samples.

        ``fast``: a run without the nonlinear terms and without a sampled law goes through
        ``_run_fast``, the same arithmetic as ``_step`` with less work per step (the records are
        bit for bit those of the ``_step`` loop, tests/test_sim_fast.py); False forces ``_step``.
        """
        kern = _kernel() if fast and not self.nonlinear and not self.sampled else None
        inp = self._inputs(lists=kern is None)
        st = self._initial_state()
        rec = _Record(self, len(self.grid))
        if kern is not None:
            self._run_kernel(st, inp, rec, kern)
        elif fast and not self.nonlinear and not self.sampled:
            self._run_fast(st, inp, rec)
        else:
            for k in range(len(self.grid)):
                self._step(k, st, inp, rec)
        return self._result(st, rec)

    def _run_kernel(self, st, inp, rec, kern):
        """``_step`` over the grid by the compiled loop (``beamnlp.sim._kernel.run_steps``); the
        steps it hands back (a stick-slip event, a step of non-standard length) are advanced
        here by ``_advance``."""
        n, N, K1 = self.n, self.N, len(self.grid)
        eff = self.eff
        f64 = lambda x: np.ascontiguousarray(x, dtype=float)   # noqa: E731
        none_f, none_i = np.zeros(0), np.zeros(0, dtype=np.int64)
        mode = {"linear": 0, "split": 1, "open": 2}[self.mode]
        Phi_s, G0_s, G1_s = inp.disc_slip
        Phi_l, G0_l, G1_l = inp.disc_lock if inp.disc_lock is not None else inp.disc_slip
        has_g1 = G1_s is not None
        G1u_s = f64(G1_s[:, IU]) if has_g1 else np.zeros(N)
        G1u_l = f64(G1_l[:, IU]) if G1_l is not None else np.zeros(N)
        kz = f64(self.kz) if self.kz is not None else np.zeros(N)
        cmd_const = inp.cmd_const if inp.cmd_const is not None else np.zeros(K1)
        smooth = inp.smooth if inp.smooth is not None else np.zeros(K1)
        fd = self.foh_delay
        fs_j, fe_j = (inp.fs_j, inp.fe_j) if fd else (none_i, none_i)
        fs_w, fe_w = (inp.fs_w, inp.fe_w) if fd else (none_f, none_f)
        u_open, u_end, va_log = (inp.u_open, inp.u_end, inp.va_log) if self.open else (none_f, none_f, none_f)
        rcmd, ru, rf = np.zeros(K1), np.zeros(K1), np.zeros(K1)
        rstuck = np.zeros(K1, dtype=np.bool_)
        RZ = np.zeros((len(rec.z), N))
        rec_at, std, grid, V = rec.rec_arr, inp.std, inp.grid, inp.V
        sat = eff.saturation_volts
        z = f64(st.z).copy()
        ev = st.events
        st_f = np.array([st.d, st.theta_lock])
        st_i = np.array([int(st.lock), st.dptr, st.stuck_steps, ev["stick"], ev["breakaway"], ev["reversal"]],
                        dtype=np.int64)
        out = np.zeros(3)
        args = (eff.friction, fd, sat is not None, float(sat or 0.0), float(eff.offset_volts),
                float(eff.delay_s), float(eff.friction_lb_in), float(eff.stiction_lb_in), STICK_VELOCITY,
                1e-6 * self.h, n, kz, cmd_const, smooth, V, grid, std, fs_j, fs_w, fe_j, fe_w,
                u_open, u_end, va_log, f64(Phi_s), f64(G0_s), G1u_s, f64(Phi_l), f64(G0_l), G1u_l, has_g1,
                f64(self.tz), float(self.tb), rec_at, rcmd, ru, rf, rstuck, RZ, z, st_f, st_i, out)

        def to_state():
            st.z = z.copy()
            st.lock, st.dptr, st.stuck_steps = bool(st_i[0]), int(st_i[1]), int(st_i[2])
            ev["stick"], ev["breakaway"], ev["reversal"] = int(st_i[3]), int(st_i[4]), int(st_i[5])
            st.d, st.theta_lock = float(st_f[0]), float(st_f[1])

        k = 0
        while True:
            k = kern(k, mode, *args)
            if k >= K1:
                break
            to_state()
            self._advance(k, st, inp, inp.V[k], float(out[0]), float(out[1]), float(out[2]), None)
            z[:] = st.z
            st_f[:] = (st.d, st.theta_lock)
            st_i[:] = (int(st.lock), st.dptr, st.stuck_steps, ev["stick"], ev["breakaway"], ev["reversal"])
            k += 1
        to_state()
        rec.cmd, rec.u, rec.f, rec.stuck = rcmd, ru, rf, rstuck
        rec.z = RZ

    def _run_fast(self, st, inp, rec):
        """``_step`` over the whole grid for a continuous law or the open loop, no nonlinear terms.

        The same floating-point operations in the same order as ``_step`` / ``_advance`` /
        ``_amp_input`` / ``_delayed_ramp`` (inlined); only work whose result nobody reads is
        skipped: the command, amplifier input and friction torque are recorded at the samples
        only (``_result`` reads nothing else), and the ramp's input vector is built only for an
        event. With the continuous law inside the linear system (``linear``), the amplifier
        input's column of Gamma0 is exactly zero, so when the held input vector is the same at
        every step (no sensor noise, a step reference) Gamma0 v is computed once per
        (stick/slip, friction torque) and reused, and the command is evaluated only where it is
        read (samples, the stuck hub, a hub at rest for the Karnopp check, an event).
        """
        n, K1, nv = self.n, len(self.grid), self.nv
        eff = self.eff
        friction, f_k, off = eff.friction, eff.friction_lb_in, eff.offset_volts
        sat, D = eff.saturation_volts, eff.delay_s
        mode = self.mode
        linear, split, openl = mode == "linear", mode == "split", mode == "open"
        foh_delay = self.foh_delay
        kz, cmd_const, smooth, V = self.kz, inp.cmd_const, inp.smooth, inp.V
        grid, std, keys, dts = inp.grid, inp.std, inp.keys, inp.dts
        fs_j, fs_w, fe_j, fe_w = inp.fs_j, inp.fs_w, inp.fe_j, inp.fe_w
        tol = 1e-6 * self.h
        rec_at, rz, rcmd, ru, rf, rstuck = rec.rec_at, rec.z, rec.cmd, rec.u, rec.f, rec.stuck
        slip, lockd = inp.disc_slip, inp.disc_lock
        g1u = {id(d): d[2][:, IU].copy() for d in (slip, lockd) if d is not None and d[2] is not None}
        hold = bool(linear and K1 > 1 and np.all(V == V[0]) and not slip[1][:, IU].any()
                    and (lockd is None or not lockd[1][:, IU].any()))
        V0 = V[0].copy() if hold else None
        gcache = {}
        u_open, u_end, va_log = inp.u_open, inp.u_end, inp.va_log
        for k in range(K1):
            z = st.z
            j = rec_at[k]
            # the command and the amplifier input (``_command``, ``_amp_input``)
            ramp_u = 0.0
            if linear:
                if not hold or j >= 0 or st.lock or (friction and abs(z[n]) < STICK_VELOCITY):
                    vcmd = float(kz @ z) + cmd_const[k]
                    rcmd[k] = vcmd
                    u = vcmd + off
                else:
                    u = None
            elif split:
                sz = float(kz @ z)
                smooth[k] = sz
                rcmd[k] = sz + cmd_const[k]
                tk = grid[k] - D
                dptr = st.dptr
                while dptr + 1 <= k and grid[dptr + 1] <= tk + tol:
                    dptr += 1
                st.dptr = dptr
                started = grid[0] <= tk + tol
                u = (rcmd[dptr] if started else 0.0) + off
                if sat is not None:
                    u = min(max(u, -sat), sat)
                if foh_delay and k + 1 < K1 and started:        # ``_delayed_ramp``
                    i = fe_j[k]
                    s_end = smooth[i]
                    w = fe_w[k]
                    if w:
                        s_end += w * (smooth[i + 1] - s_end)
                    w = fs_w[k]
                    if w:
                        i = fs_j[k]
                        s0 = smooth[i]
                        u = s0 + w * (smooth[i + 1] - s0) + cmd_const[i] + off
                        if sat is not None:
                            u = min(max(u, -sat), sat)
                    u_fin = s_end + cmd_const[dptr] + off
                    if sat is not None:
                        u_fin = min(max(u_fin, -sat), sat)
                    ramp_u = u_fin - u
            else:
                rcmd[k] = va_log[k]
                u = u_open[k]
            # the friction torque (``_friction``; a slipping hub that is not at rest needs no u)
            if friction:
                if st.lock or abs(z[n]) < STICK_VELOCITY:
                    tau_f = self._friction(u, None, st)
                else:
                    tau_f = -f_k * st.d
            else:
                tau_f = 0.0
            lock = st.lock
            if j >= 0:
                ru[k] = u
                rf[k] = tau_f
                rstuck[k] = lock
                rz[j] = st.z
            if k + 1 == K1:
                break
            # ``_advance``
            tv = 0.0 if lock else tau_f
            hk = dts[k]
            r_u = 0.0
            if hold and std[k]:
                Phi, G0, G1 = lockd if lock else slip
                key = (lock, tv)
                g = gcache.get(key)
                if g is None:
                    v = V0.copy()
                    v[IT] = tv
                    g = gcache[key] = G0 @ v
                znew = Phi @ z + g
                v = None
            else:
                v = V0.copy() if hold else V[k]
                if u is None:
                    u = float(kz @ z) + cmd_const[k] + off
                v[IU] = u
                v[IT] = tv
                if std[k]:
                    d = lockd if lock else slip
                    Phi, G0, G1 = d
                    G1u = g1u.get(id(d))
                else:
                    Phi, G0, G1 = self._disc_cached("lock" if lock else "slip", keys[k], hk)
                    G1u = G1[:, IU] if G1 is not None else None
                znew = Phi @ z + G0 @ v
                if G1 is not None:
                    r_u = ramp_u
                    if openl:
                        r_u = u_end[k + 1] - u_open[k]
                    if r_u != 0.0:
                        znew += G1u * r_u
            if lock:
                znew[0] = st.theta_lock
                znew[n] = 0.0
                st.stuck_steps += 1
            elif friction and st.d * znew[n] < 0.0:
                if v is None:          # the event's input vector as ``_advance`` holds it
                    if u is None:
                        u = float(kz @ z) + cmd_const[k] + off
                    v = V0.copy()
                    v[IU] = u
                    v[IT] = tv
                ramp = inp.ramp
                if r_u != 0.0:
                    ramp = np.zeros(nv)
                    ramp[IU] = r_u
                znew, st.lock, st.d, ev = self._event(z, znew, v, hk, st.d, ramp, k, u, None, cmd_const)
                st.events[ev] += 1
                if st.lock:
                    st.theta_lock = znew[0]
            st.z = znew

    def _initial_state(self) -> "_State":
        n, law = self.n, self.law
        z = np.zeros(self.N)
        z[:2 * n] = self.x0
        if self.ctrl_states:                 # w(0) = 0  =>  xi(0) = -g0 m(0)
            m0 = self.Tm @ z[:n] + self.noise[0]
            z[2 * n:2 * n + law.nr] = -law.g0 * m0[law.rate]
        st = _State(z=z)
        if self.eff.friction:
            if self.x0[n] != 0.0:
                st.d = float(np.sign(self.x0[n]))
            else:
                st.lock = True
                st.theta_lock = z[0]
        return st

    def _inputs(self, lists: bool = True) -> "_Inputs":
        """Everything about the inputs that does not depend on the state, per grid point (as
        plain lists for the Python step loops; ``lists=False``: numpy arrays, for the kernel)."""
        L = (lambda a: a.tolist()) if lists else (lambda a: a)    # noqa: E731
        grid, law, eff = self.grid, self.law, self.eff
        K = len(grid) - 1
        D, off, sat = eff.delay_s, eff.offset_volts, eff.saturation_volts
        tol = 1e-6 * self.h
        dts = np.diff(grid)
        keys = np.round(dts / self.h, 6)
        inp = _Inputs(grid=L(grid), dts=L(dts), keys=L(keys), std=L(keys == 1.0))
        # the input vector of every step (held over it): the noise, the reference and the offset
        # are known in advance; the amplifier input, the friction torque and the nonlinear
        # forces are set at each step
        V = np.zeros((K + 1, self.nv))
        V[:, IN:IN + 4] = self.noise
        V[:, IO] = off
        r_grid = self._reference(grid)
        if r_grid is not None:   # the linear part holds r at each step's midpoint (second-order accurate)
            V[:, IR] = self._reference(np.concatenate([0.5 * (grid[:-1] + grid[1:]), grid[-1:]]))
        elif law is not None:
            r_grid = np.full(K + 1, law.r)
            V[:, IR] = r_grid[0]
        inp.V = V
        inp.ramp = np.zeros(self.nv)
        inp.disc_slip = self._disc_cached("slip", 1.0, self.h)
        if eff.friction:
            inp.disc_lock = self._disc_cached("lock", 1.0, self.h)
        if self.mode in ("linear", "split"):          # V_cmd = kz . z + cmd_const[k]
            inp.cmd_const = L(law.Gs * r_grid + self.noise @ law.Kn)
            inp.smooth = [0.0] * (K + 1) if lists else np.zeros(K + 1)
        if self.sampled:
            # the analog estimator discretized ramp-invariantly (exact for m linear between
            # control instants): xi_k = a xi_k-1 + c0 m_k-1 + c1 (m_k - m_k-1)
            lt = law.lam * self.Tc
            a_d = np.exp(-lt)
            inp.est = (a_d, -(1.0 - a_d) * law.g0, -law.g0 * (1.0 - (1.0 - a_d) / np.where(lt > 0, lt, 1.0)))
            inp.r_grid = L(r_grid)
            inp.is_ctrl = L(self.is_ctrl)
        if self.open:
            texp = np.asarray(self.exp.t, dtype=float)
            va = np.asarray(self.exp.channels["Va"], dtype=float)
            # the amplifier sees the logged Va D late; before t0 + D the delayed command is zero
            # (the pre-history: nothing was commanded before the run). Each step holds the ramp
            # from its start value u(t_k+) to its end value u(t_k+1-), so the jump at t0 + D
            # (a grid point) is exact.
            started = grid >= texp[0] + D - tol
            u_open = np.where(started, np.interp(grid - D, texp, va), 0.0) + off
            u_end = np.where(grid > texp[0] + D + tol, np.interp(grid - D, texp, va), 0.0) + off
            if sat is not None:
                u_open = np.clip(u_open, -sat, sat)
                u_end = np.clip(u_end, -sat, sat)
            inp.u_open, inp.u_end = L(u_open), L(u_end)
            inp.va_log = L(np.interp(grid, texp, va))
        if self.foh_delay:
            # where t_k - D and t_k+1 - D fall on the grid: index j and weight w of
            # (1 - w) g_j + w g_j+1 (w = 0 on a grid point, the usual case)
            def locate(tq):
                j = np.clip(np.searchsorted(grid, tq + tol, side="right") - 1, 0, K)
                jn = np.minimum(j + 1, K)
                span = grid[jn] - grid[j]
                w = np.where((grid[j] < tq - tol) & (span > 0), (tq - grid[j]) / np.where(span > 0, span, 1.0), 0.0)
                return L(j), L(w)

            inp.fs_j, inp.fs_w = locate(grid - D)
            inp.fe_j, inp.fe_w = locate(np.concatenate([grid[1:], grid[-1:]]) - D)
        return inp

    # ----------------------------------------------------------------- one step
    def _step(self, k, st, inp, rec):
        """t_k: the command, the amplifier input, the forces, the record; then advance to t_k+1."""
        vcmd = self._command(k, st, inp)
        rec.cmd[k] = vcmd
        u, u_ramp = self._amp_input(k, vcmd, st, inp, rec)
        F = self._nonlinear_forces(st.z) if self.nonlinear else None
        tau_f = self._friction(u, F, st) if self.eff.friction else 0.0
        vrow = inp.V[k]
        if self.nonlinear:
            if not st.lock:
                self._hub_inertia(st.z, u, F, tau_f)
            vrow[IF:IF + self.n] = F
        rec.store(k, st, u, tau_f)
        if k + 1 < len(self.grid):
            self._advance(k, st, inp, vrow, u, u_ramp, tau_f, F)

    def _command(self, k, st, inp):
        """V_cmd at t_k: the law's (continuous, or the sampled law's held value) or the logged Va."""
        if self.mode in ("linear", "split"):
            s = float(self.kz @ st.z)
            inp.smooth[k] = s
            return s + inp.cmd_const[k]
        if self.sampled:
            if inp.is_ctrl[k]:
                self._sample_law(k, st, inp)
            return st.held
        return inp.va_log[k]

    def _sample_law(self, k, st, inp):
        """A control instant of the sampled law: the estimators' update and the new held command."""
        law, n = self.law, self.n
        a_d, c0, c1 = inp.est
        m = self.Tm @ st.z[:n] + self.noise[k]
        mr = m[law.rate]
        if st.xi_d is None:            # w(0) = 0
            st.xi_d = -law.g0 * mr
        else:
            st.xi_d = a_d * st.xi_d + c0 * st.m_prev + c1 * (mr - st.m_prev)
        st.m_prev = mr
        wv = st.xi_d + law.g0 * mr
        r = inp.r_grid[k]
        st.held = law.Gs * (r - law.GP @ m - law.GV @ wv)
        if law.ni:
            st.held += law.Gs * law.Gint * st.xI_d
            st.xI_d += self.Tc * (r / law.GP[0] - m[0])

    def _amp_input(self, k, vcmd, st, inp, rec):
        """(u over [t_k, t_k+1), its ramp over the step): sat(V_cmd(t - D) + offset)."""
        off = self.eff.offset_volts
        if self.mode == "linear":
            return vcmd + off, 0.0
        if self.open:
            return inp.u_open[k], 0.0
        sat, tol, grid = self.eff.saturation_volts, 1e-6 * self.h, inp.grid
        tk = grid[k] - self.eff.delay_s
        while st.dptr + 1 <= k and grid[st.dptr + 1] <= tk + tol:
            st.dptr += 1
        # zero pre-history: before t0 + D the amplifier has been commanded nothing
        started = grid[0] <= tk + tol
        u = (rec.cmd[st.dptr] if started else 0.0) + off
        if sat is not None:
            u = min(max(u, -sat), sat)
        if self.foh_delay and k + 1 < len(grid) and started:
            return self._delayed_ramp(k, st.dptr, u, inp)
        return u, 0.0

    def _delayed_ramp(self, k, dptr, u, inp):
        """The continuous law's delayed command over the step: its state part at t_k - D and
        t_k+1 - D (<= t_k: already known), linear between grid points (indices and weights
        precomputed); the held (noise, reference) part is kept from t_k - D."""
        off, sat, smooth = self.eff.offset_volts, self.eff.saturation_volts, inp.smooth
        j = inp.fe_j[k]
        s_end = smooth[j]
        w = inp.fe_w[k]
        if w:
            s_end += w * (smooth[j + 1] - s_end)
        w = inp.fs_w[k]
        if w:
            j = inp.fs_j[k]
            s0 = smooth[j]
            u = s0 + w * (smooth[j + 1] - s0) + inp.cmd_const[j] + off
            if sat is not None:
                u = min(max(u, -sat), sat)
        u_fin = s_end + inp.cmd_const[dptr] + off
        if sat is not None:
            u_fin = min(max(u_fin, -sat), sat)
        return u, u_fin - u

    def _nonlinear_forces(self, z):
        """App. A.2's Coriolis and centrifugal generalized forces at z."""
        n, mass, beta = self.n, self.mass, self.beta
        qm, qdm, thd = z[1:n], z[n + 1:2 * n], z[n]
        F = np.zeros(n)
        F[0] = -2 * mass * np.sum(beta * qm * qdm) * thd
        F[1:] = mass * beta * qm * thd * thd
        return F

    def _hub_inertia(self, z, u, F, tau_f):
        """The hub inertia m sum(beta q^2) theta'' with the theta'' of this instant, into F[0]:
        (M + dJ e0 e0') q'' = Q  =>  theta'' = theta''_M / (1 + dJ Minv_00)."""
        n, p = self.n, self.plant
        dJ = self.mass * np.sum(self.beta * z[1:n] ** 2)
        Q = -self.Kmat @ z[:n] - self.Cmat @ z[n:2 * n] + self.Bvec * u + F
        Q[0] += tau_f
        thdd = float(self.Minv[0] @ Q) / (1.0 + dJ * self.Minv[0, 0])
        F[0] -= dJ * thdd

    def _friction(self, u, F, st):
        """The hub friction torque at t_k; updates the stick/slip state (breakaway, Karnopp stick)."""
        f_k, f_s, n, z = self.eff.friction_lb_in, self.eff.stiction_lb_in, self.n, st.z
        if st.lock:
            ta = self.tau_app(z, u, F)
            if abs(ta) > f_s:
                st.lock = False
                st.d = 1.0 if ta > 0 else -1.0
                st.events["breakaway"] += 1
                return -f_k * st.d
            return -ta
        if abs(z[n]) < STICK_VELOCITY and abs(self.tau_app(z, u, F)) <= f_s:
            # Karnopp: a hub that has come to rest (an overdamped approach never changes
            # sign) under a torque below breakaway sticks instead of creeping forever
            st.lock = True
            z[n] = 0.0
            st.theta_lock = z[0]
            st.events["stick"] += 1
            return -self.tau_app(z, u, F)
        return -f_k * st.d

    def tau_app(self, zz, u, F):
        """The torque the locked hub must resist: tz . z + tb u + wlock . F."""
        ta = float(self.tz @ zz) + self.tb * u
        if F is not None:
            ta += float(self.wlock @ F)
        return ta

    def amp_input_linear(self, zz, k, cmd_const):
        return float(self.kz @ zz) + cmd_const[k] + self.eff.offset_volts

    def _advance(self, k, st, inp, v, u, u_ramp, tau_f, F):
        """z(t_k+1) from z(t_k) over the held inputs ``v`` (exact), then the stick-slip events."""
        n, z, lock = self.n, st.z, st.lock
        v[IU] = u
        v[IT] = 0.0 if lock else tau_f
        hk = inp.dts[k]
        if inp.std[k]:
            Phi, G0, G1 = inp.disc_lock if lock else inp.disc_slip
        else:
            Phi, G0, G1 = self._disc_cached("lock" if lock else "slip", inp.keys[k], hk)
        znew = Phi @ z + G0 @ v
        ramp = inp.ramp                     # zero unless the inputs ramp over the step
        if G1 is not None:
            ru = u_ramp
            if self.open:
                ru = inp.u_end[k + 1] - inp.u_open[k]
            if self.nonlinear and st.F_prev is not None and not lock:
                ramp = np.zeros(self.nv)
                ramp[IU] = ru
                ramp[IF:IF + n] = F - st.F_prev
                znew += G1 @ ramp
            elif ru != 0.0:                 # only the amplifier input ramps
                ramp = np.zeros(self.nv)
                ramp[IU] = ru
                znew += G1[:, IU] * ru
        if self.nonlinear:
            st.F_prev = None if lock else F.copy()
        if lock:
            znew[0] = st.theta_lock
            znew[n] = 0.0
            st.stuck_steps += 1
        elif self.eff.friction and st.d * znew[n] < 0.0:
            znew, st.lock, st.d, ev = self._event(z, znew, v, hk, st.d, ramp, k, u, F, inp.cmd_const)
            st.events[ev] += 1
            if st.lock:
                st.theta_lock = znew[0]
        st.z = znew

    def _result(self, st, rec) -> SimResult:
        p, n, law = self.plant, self.n, self.law
        ks, js = rec.at
        out_va = np.zeros(len(self.sample_idx))
        out_u = np.zeros(len(self.sample_idx))
        out_f = np.zeros(len(self.sample_idx))
        out_stuck = np.zeros(len(self.sample_idx), dtype=bool)
        out_va[js] = np.asarray(rec.cmd, dtype=float)[ks]
        out_u[js] = np.asarray(rec.u, dtype=float)[ks]
        out_f[js] = np.asarray(rec.f, dtype=float)[ks]
        out_stuck[js] = np.asarray(rec.stuck, dtype=bool)[ks]
        # the measurements m = Tm q + n at the samples: one matrix-vector product per sample
        # (matmul over a stack of vectors runs the same product as Tm @ z row by row)
        out_m = np.zeros((len(self.sample_idx), 4))
        out_x = np.zeros((len(self.sample_idx), 2 * n))
        if len(js):
            Z = rec.z[js] if isinstance(rec.z, np.ndarray) else np.array([rec.z[j] for j in js])
            out_x[js] = Z[:, :2 * n]
            out_m[js] = np.matmul(self.Tm, Z[:, :n, None])[:, :, 0] + self.noise[ks]
        channels = recorded_channels(out_va, out_m, self.rec_noise, self.rec_rng)
        info = {"law": "open_loop" if self.open else ("sampled" if self.sampled else "continuous"),
                "integration": self.mode, "step_s": self.h, "steps": len(self.grid) - 1,
                "sample_to_sample": self.coarse,
                "control_rate_hz": (1.0 / self.Tc) if self.sampled else None,
                "true_plant": {"name": p.name, "integrals": p.integrals, "modes": p.n_modes},
                "reference_volts": law.r if law is not None else 0.0,
                "events": st.events, "stuck_time_s": st.stuck_steps * self.h,
                "seed": self.seed, "recording_noise_volts_rms": self.rec_noise,
                "nonlinear_beam": self.nonlinear,
                "discretizations": len(self._cache)}
        return SimResult(t=np.asarray(self.exp.t, dtype=float).copy(), channels=channels,
                         states=out_x, torque=self.Bvec[0] * out_u - p.motor.back_emf * out_x[:, n],
                         friction=out_f, stuck=out_stuck, plant=p, info=info)

    def _reference(self, grid):
        """r(t) on the grid for a shaped reference (held over each step), or None for a step."""
        om = getattr(self.exp, "reference_shaper", None)
        if om is None or self.law is None:
            return None
        from ..loop.prefilter import shaped_reference

        th0 = float(self.x0[0])                       # the shaper starts at the initial angle
        th = shaped_reference(grid - self.exp.t[0], th0, np.radians(self.exp.reference_deg), float(om))
        return self.law.GP[0] * self.exp.plant.instruments.pot_gain * th     # r = G_th G_pot theta_f

    # ----------------------------------------------------------------- stick-slip event
    def _event(self, z, znew, v, hk, d, ramp, kidx, u, F, cmd_const):
        """theta' changed sign inside a slip step: find where, stop the hub, stick or reverse."""
        n = self.n
        if abs(hk - self.h) <= 1e-9 * self.h:
            return self._event_table(z, v, d, ramp, kidx, u, F, cmd_const)

        def partial(s, vv, kind, z_start, ramp_part):
            Phi, G0, G1 = self._disc(kind, s)
            zz = Phi @ z_start + G0 @ vv
            if G1 is not None:
                zz = zz + G1 @ ramp_part
            return zz

        lo, hi = 0.0, hk
        flo, fhi = d * z[n], d * znew[n]
        s = hk * flo / (flo - fhi) if flo - fhi > 0 else 0.5 * hk
        zs = None
        for _ in range(4):
            s = min(max(s, 1e-12 * hk), hk * (1 - 1e-12))
            zs = partial(s, v, "slip", z, ramp * (s / hk))
            fs = d * zs[n]
            if abs(fs) <= 1e-13 * (abs(flo) + abs(fhi)):
                break
            if fs > 0:
                lo, flo = s, fs
            else:
                hi, fhi = s, fs
            s = lo + (hi - lo) * flo / (flo - fhi)
        zs = zs.copy()
        zs[n] = 0.0
        us = u + ramp[IU] * s / hk if self.ramp_u else u
        if self.mode == "linear":
            us = self.amp_input_linear(zs, kidx, cmd_const)
        ta = self.tau_app(zs, us, F)
        f_s, f_k = self.eff.stiction_lb_in, self.eff.friction_lb_in
        rest = hk - s
        vv = v + ramp * (s / hk) if self.foh else v.copy()
        if abs(ta) <= f_s:
            vv[IT] = 0.0
            out = partial(rest, vv, "lock", zs, ramp * (rest / hk)) if rest > 0 else zs
            out[0] = zs[0]
            out[n] = 0.0
            return out, True, d, "stick"
        dn = 1.0 if ta > 0 else -1.0
        vv[IT] = -f_k * dn
        out = partial(rest, vv, "slip", zs, ramp * (rest / hk)) if rest > 0 else zs
        return out, False, dn, "reversal"

    def _event_table(self, z, v, d, ramp, kidx, u, F, cmd_const):
        """The standard-step event by binary descent on exact sub-step exponentials.

        The state at lo = (sum of bits) h / 2^J is advanced by the products of X[j] (powers
        of one matrix exponential commute), so every state here is exact to rounding; only the
        instant of the stop is quantized to h / 2^J. No matrix exponential is evaluated.
        """
        n, N, nv = self.n, self.N, self.nv
        J = EVENT_BITS
        foh = self.foh
        X = self._table("slip")
        y = np.concatenate([z, v, ramp]) if foh else np.concatenate([z, v])
        L = 0
        for j in range(1, J + 1):
            yt = X[j] @ y
            if d * yt[n] > 0.0:
                y = yt
                L += 2 ** (J - j)
        y[n] = 0.0
        s_frac = L / 2 ** J
        us = float(y[N + IU]) if self.ramp_u else u
        if self.mode == "linear":
            us = self.amp_input_linear(y[:N], kidx, cmd_const)
        ta = self.tau_app(y[:N], us, F)
        f_s, f_k = self.eff.stiction_lb_in, self.eff.friction_lb_in
        if abs(ta) <= f_s:
            kind, lock, dn, ev = "lock", True, d, "stick"
            y[N + IT] = 0.0
        else:
            dn = 1.0 if ta > 0 else -1.0
            kind, lock, ev = "slip", False, "reversal"
            y[N + IT] = -f_k * dn
        theta_s = y[0]
        R = 2 ** J - L                       # remaining sub-steps
        Xn = self._table(kind)
        if R == 2 ** J:
            y = Xn[0] @ y
        else:
            for j in range(1, J + 1):
                if R & (1 << (J - j)):
                    y = Xn[j] @ y
        out = y[:N].copy()
        if lock:
            out[0] = theta_s
            out[n] = 0.0
        _ = s_frac
        return out, lock, dn, ev
