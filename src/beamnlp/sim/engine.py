"""Time-domain simulation of an experiment: exact discretization with stick-slip events.

Plant (true, see ``truth.py``): M q'' + C q' + K q = B u + e_0 tau_f + F_nl, units lb, in,
s, rad, V; u the amplifier input (V), tau_f the hub friction torque (lb in, opposing motion),
F_nl the optional App. A.2 nonlinear terms. Measurements m = T_true q + n (V), n the sensor
noise (strain channels only). The law of SEED-FACTS.md,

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
#: linear runs step from sample to sample (exact); False forces the internal grid (tests)
SAMPLE_TO_SAMPLE = True
#: events inside a step are located to h / 2**EVENT_BITS
EVENT_BITS = 14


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
                        step_s: float = DEFAULT_STEP_S, control_rate_hz: float | None = None):
    """Simulate ``exp`` (an ``Experiment``) on its sample times ``exp.t``.

    Parameters
    ----------
    exp : beamnlp.experiment.Experiment. Closed loop when ``exp.gains`` is a mapping (the
        structure follows from which gains are nonzero; estimators exist for nonzero G_est_*),
        open loop (the logged ``exp.channels["Va"]`` drives the model, linearly interpolated)
        when it is None. Initial state from ``exp.initial_state()``, estimators start at w = 0.
    effects : mapping in the vocabulary of SPEC.md section 5 (or an ``Effects``), None = nominal.
    seed : seeds the sensor noise and the recording noise (independent streams).
    noise : False switches ``sensor_noise`` off (the noise-free prediction).
    recording_noise : white noise (V rms) added to the logged Thm..ST3, not fed back.
    nonlinear : add App. A.2's q_i^2 and q_i theta' terms (signs from Lagrange's equations).
    step_s : largest internal step (s).
    control_rate_hz : None = continuous-time law; a rate = the law sampled with a ZOH.
    """
    eff = parse_effects(effects)
    if eff.truth_only:
        raise ValueError(f"{', '.join(eff.truth_only)}: truth-only effect(s), run by the second "
                         "simulator only (beamnlp.sim.ivp, integrator: ivp)")
    if not noise:
        eff = eff.without_noise()
    with single_thread_blas():
        return _Sim(exp, eff, seed, recording_noise, nonlinear, step_s, control_rate_hz).run()


class _Sim:
    def __init__(self, exp, eff: Effects, seed, recording_noise, nonlinear, step_s, control_rate_hz):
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
    def _grid(self):
        t = np.asarray(self.exp.t, dtype=float)
        t0, tend = t[0], t[-1]
        hmax = self.step_s
        D = self.eff.delay_s
        e = self.eff
        # a linear run (no events, no held nonlinear inputs) is exact for any step: step from
        # sample to sample
        shaped = getattr(self.exp, "reference_shaper", None) is not None and not self.open
        self.coarse = SAMPLE_TO_SAMPLE and (not e.friction and not e.noisy and not self.nonlinear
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
    def run(self) -> SimResult:
        self._grid()
        self._noise()
        n, N, nv = self.n, self.N, self.nv
        eff, law, p = self.eff, self.law, self.plant
        grid, h = self.grid, self.h
        K = len(grid) - 1
        dts = np.diff(grid)
        keys = np.round(dts / h, 6)
        fric = eff.friction
        f_k, f_s = eff.friction_lb_in, eff.stiction_lb_in
        sat = eff.saturation_volts
        off = eff.offset_volts
        D = eff.delay_s
        tol = 1e-6 * h
        Kmat, Cmat, Bvec = np.asarray(p.K), np.asarray(p.C), np.asarray(p.B)
        mass = p.beam.mass_per_length
        beta = np.asarray(p.phi2, dtype=float) if p.phi2 is not None else np.zeros(n - 1)

        z = np.zeros(N)
        z[:2 * n] = self.x0
        if self.ctrl_states:                 # w(0) = 0  =>  xi(0) = -g0 m(0)
            m0 = self.Tm @ z[:n] + self.noise[0]
            z[2 * n:2 * n + law.nr] = -law.g0 * m0[law.rate]
        xi_d = m_prev = None
        xI_d = 0.0                           # the sampled law's integrator state
        if self.sampled:
            # the analog estimator discretized ramp-invariantly (exact for m linear between
            # control instants): xi_k = a xi_k-1 + c0 m_k-1 + c1 (m_k - m_k-1)
            lt = law.lam * self.Tc
            a_d = np.exp(-lt)
            c0 = -(1.0 - a_d) * law.g0
            c1 = -law.g0 * (1.0 - (1.0 - a_d) / np.where(lt > 0, lt, 1.0))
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
            va_log = np.interp(grid, texp, va)

        ns = len(self.sample_idx)
        rec_at = np.full(K + 1, -1)
        # several samples could map to one grid point only if samples are closer than tol
        rec_at[self.sample_idx] = np.arange(ns)
        out_m = np.zeros((ns, 4))
        out_va = np.zeros(ns)
        out_x = np.zeros((ns, 2 * n))
        out_u = np.zeros(ns)
        out_f = np.zeros(ns)
        out_stuck = np.zeros(ns, dtype=bool)

        cmd_hist = np.zeros(K + 1)
        smooth_hist = np.zeros(K + 1)           # the state part kz . z of the command
        u_ramp = 0.0
        dptr = 0
        held = 0.0
        v = np.zeros(nv)
        r_grid = self._reference(grid)
        shaped = r_grid is not None
        if shaped:     # the linear part holds r at each step's midpoint (second-order accurate)
            r_mid = self._reference(np.concatenate([0.5 * (grid[:-1] + grid[1:]), grid[-1:]]))
        elif law is not None:
            r_grid = np.full(K + 1, law.r)
        v[IR] = r_grid[0] if law is not None else 0.0
        v[IO] = off
        lock = False
        d = 0.0
        events = {"stick": 0, "breakaway": 0, "reversal": 0}
        stuck_steps = 0
        theta_lock = 0.0

        # tau_app = tz . z + tb u + wlock . F  (the torque the locked hub must resist)
        tz = np.zeros(N)
        tz[:n] = -self.wlock @ Kmat
        tz[n:2 * n] = -self.wlock @ Cmat
        tb = float(self.wlock @ Bvec)

        def tau_app(zz, u, F):
            ta = float(tz @ zz) + tb * u
            if F is not None:
                ta += float(self.wlock @ F)
            return ta

        cmd_state = self.mode in ("linear", "split")
        if cmd_state:          # V_cmd = kz . z + cmd_const[k]
            kz = np.zeros(N)
            kz[:n] = law.Kq
            kz[2 * n:] = law.Kxi
            cmd_const = law.Gs * r_grid + self.noise @ law.Kn

        def amp_input_linear(zz, nk_index):
            return float(kz @ zz) + cmd_const[nk_index] + off

        if fric:
            if self.x0[n] != 0.0:
                d = float(np.sign(self.x0[n]))
            else:
                lock = True
                theta_lock = z[0]

        linear, openl, sampled, nonlin = self.mode == "linear", self.open, self.sampled, self.nonlinear
        foh_delay = self.foh_delay
        if foh_delay:
            # where t_k - D and t_k+1 - D fall on the grid: index j and weight w of
            # (1 - w) g_j + w g_j+1 (w = 0 on a grid point, the usual case)
            def _locate(tq):
                j = np.clip(np.searchsorted(grid, tq + tol, side="right") - 1, 0, K)
                jn = np.minimum(j + 1, K)
                span = grid[jn] - grid[j]
                w = np.where((grid[j] < tq - tol) & (span > 0), (tq - grid[j]) / np.where(span > 0, span, 1.0), 0.0)
                return j.tolist(), w.tolist()

            fs_j, fs_w = _locate(grid - D)
            fe_j, fe_w = _locate(np.concatenate([grid[1:], grid[-1:]]) - D)
            cmd_const_l = cmd_const.tolist()
            smooth_hist = [0.0] * (K + 1)
        std = keys == 1.0
        P_slip, G_slip, G1_slip = self._disc_cached("slip", 1.0, h)
        P_lock, G_lock, G1_lock = self._disc_cached("lock", 1.0, h) if fric else (None, None, None)
        noise = self.noise
        Tm = self.Tm
        ramp = np.zeros(nv)
        F_prev = None
        for k in range(K + 1):
            nk = noise[k]
            # ---- the command at t_k
            if cmd_state:
                smooth_hist[k] = float(kz @ z)
                vcmd = smooth_hist[k] + cmd_const[k]
            elif sampled:
                if self.is_ctrl[k]:
                    m = self.Tm @ z[:n] + nk
                    mr = m[law.rate]
                    if xi_d is None:            # w(0) = 0
                        xi_d = -law.g0 * mr
                    else:
                        xi_d = a_d * xi_d + c0 * m_prev + c1 * (mr - m_prev)
                    m_prev = mr
                    wv = xi_d + law.g0 * mr
                    held = law.Gs * (r_grid[k] - law.GP @ m - law.GV @ wv)
                    if law.ni:
                        held += law.Gs * law.Gint * xI_d
                        xI_d += self.Tc * (r_grid[k] / law.GP[0] - m[0])
                vcmd = held
            else:
                vcmd = va_log[k]
            cmd_hist[k] = vcmd
            # ---- the amplifier input over [t_k, t_k+1)
            if linear:
                u = vcmd + off
            elif openl:
                u = u_open[k]
            else:
                tk = grid[k] - D
                while dptr + 1 <= k and grid[dptr + 1] <= tk + tol:
                    dptr += 1
                # zero pre-history: before t0 + D the amplifier has been commanded nothing
                started = grid[0] <= tk + tol
                ud = cmd_hist[dptr] if started else 0.0
                u = ud + off
                if sat is not None:
                    u = min(max(u, -sat), sat)
                if foh_delay and k < K:
                    u_ramp = 0.0
                    if started:
                        # the command's state part at t_k - D and t_k+1 - D (<= t_k: already
                        # known), linear between grid points (indices and weights precomputed);
                        # the held (noise, reference) part is kept from t_k - D
                        j = fe_j[k]
                        s_end = smooth_hist[j]
                        w = fe_w[k]
                        if w:
                            s_end += w * (smooth_hist[j + 1] - s_end)
                        w = fs_w[k]
                        if w:
                            j = fs_j[k]
                            s0 = smooth_hist[j]
                            u = s0 + w * (smooth_hist[j + 1] - s0) + cmd_const_l[j] + off
                            if sat is not None:
                                u = min(max(u, -sat), sat)
                        u_fin = s_end + cmd_const_l[dptr] + off
                        if sat is not None:
                            u_fin = min(max(u_fin, -sat), sat)
                        u_ramp = u_fin - u
            # ---- nonlinear generalized forces (App. A.2)
            F = None
            if nonlin:            # Coriolis and centrifugal parts (zero while the hub is locked)
                qm, qdm, thd = z[1:n], z[n + 1:2 * n], z[n]
                F = np.zeros(n)
                F[0] = -2 * mass * np.sum(beta * qm * qdm) * thd
                F[1:] = mass * beta * qm * thd * thd
            # ---- friction state at t_k
            tau_f = 0.0
            if fric:
                if lock:
                    ta = tau_app(z, u, F)
                    if abs(ta) > f_s:
                        lock = False
                        d = 1.0 if ta > 0 else -1.0
                        events["breakaway"] += 1
                        tau_f = -f_k * d
                    else:
                        tau_f = -ta
                elif abs(z[n]) < STICK_VELOCITY and abs(tau_app(z, u, F)) <= f_s:
                    # Karnopp: a hub that has come to rest (an overdamped approach never changes
                    # sign) under a torque below breakaway sticks instead of creeping forever
                    lock = True
                    z[n] = 0.0
                    theta_lock = z[0]
                    events["stick"] += 1
                    tau_f = -tau_app(z, u, F)
                else:
                    tau_f = -f_k * d
            if nonlin:
                if not lock:
                    # the hub inertia m sum(beta q^2) theta'' with the theta'' of this instant:
                    # (M + dJ e0 e0') q'' = Q  =>  theta'' = theta''_M / (1 + dJ Minv_00)
                    dJ = mass * np.sum(beta * z[1:n] ** 2)
                    Q = -Kmat @ z[:n] - Cmat @ z[n:2 * n] + Bvec * u + F
                    Q[0] += tau_f
                    thdd = float(self.Minv[0] @ Q) / (1.0 + dJ * self.Minv[0, 0])
                    F[0] -= dJ * thdd
                v[IF:IF + n] = F
            # ---- record
            j = rec_at[k]
            if j >= 0:
                out_m[j] = Tm @ z[:n] + nk
                out_va[j] = vcmd
                out_x[j] = z[:2 * n]
                out_u[j] = u
                out_f[j] = tau_f
                out_stuck[j] = lock
            if k == K:
                break
            # ---- advance
            v[IU] = u
            v[IN:IN + 4] = nk
            if shaped:
                v[IR] = r_mid[k]
            v[IT] = 0.0 if lock else tau_f
            hk = dts[k]
            if std[k]:
                Phi, G0, G1 = (P_lock, G_lock, G1_lock) if lock else (P_slip, G_slip, G1_slip)
            else:
                Phi, G0, G1 = self._disc_cached("lock" if lock else "slip", keys[k], hk)
            znew = Phi @ z + G0 @ v
            if G1 is not None:
                ramp[:] = 0.0
                if openl:
                    ramp[IU] = u_end[k + 1] - u_open[k]
                elif foh_delay:
                    ramp[IU] = u_ramp
                if nonlin and F_prev is not None and not lock:
                    ramp[IF:IF + n] = F - F_prev
                    znew += G1 @ ramp
                elif ramp[IU] != 0.0:           # only the amplifier input ramps
                    znew += G1[:, IU] * ramp[IU]
            if nonlin:
                F_prev = None if lock else F.copy()
            if lock:
                znew[0] = theta_lock
                znew[n] = 0.0
                stuck_steps += 1
            elif fric and d * znew[n] < 0.0:
                znew, lock, d, ev = self._event(z, znew, v, hk, d, ramp, k, u, F, tau_app,
                                                amp_input_linear)
                events[ev] += 1
                if lock:
                    theta_lock = znew[0]
            z = znew

        channels = recorded_channels(out_va, out_m, self.rec_noise, self.rec_rng)
        info = {"law": "open_loop" if self.open else ("sampled" if self.sampled else "continuous"),
                "integration": self.mode, "step_s": h, "steps": K,
                "sample_to_sample": self.coarse,
                "control_rate_hz": (1.0 / self.Tc) if self.sampled else None,
                "true_plant": {"name": p.name, "integrals": p.integrals, "modes": p.n_modes},
                "reference_volts": law.r if law is not None else 0.0,
                "events": events, "stuck_time_s": stuck_steps * h,
                "seed": self.seed, "recording_noise_volts_rms": self.rec_noise,
                "nonlinear_beam": self.nonlinear,
                "discretizations": len(self._cache)}
        return SimResult(t=np.asarray(self.exp.t, dtype=float).copy(), channels=channels,
                         states=out_x, torque=Bvec[0] * out_u - p.motor.back_emf * out_x[:, n],
                         friction=out_f, stuck=out_stuck,
                         plant=p, info=info)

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
    def _event(self, z, znew, v, hk, d, ramp, kidx, u, F, tau_app, amp_input_linear):
        """theta' changed sign inside a slip step: find where, stop the hub, stick or reverse."""
        n = self.n
        if abs(hk - self.h) <= 1e-9 * self.h:
            return self._event_table(z, v, d, ramp, kidx, u, F, tau_app, amp_input_linear)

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
            us = amp_input_linear(zs, kidx)
        ta = tau_app(zs, us, F)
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

    def _event_table(self, z, v, d, ramp, kidx, u, F, tau_app, amp_input_linear):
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
            us = amp_input_linear(y[:N], kidx)
        ta = tau_app(y[:N], us, F)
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
