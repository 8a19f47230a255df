"""The second simulator: the same true plant and law, integrated by ``scipy.integrate.solve_ivp``.

It shares with the engine (``engine.py``) only the *model*: the true plant of ``truth.py``
(the same ``Plant`` object, effects applied), the law's gains as arranged by ``engine._Law``,
the initial state, and, so that a noisy comparison is deterministic, the engine's sensor-noise
and recording-noise realizations (the noise sequence on the engine's internal grid, held
over each grid step, ZOH). The integration is independent:

- an adaptive Runge-Kutta (DOP853 by default, or any ``solve_ivp`` method) with tight
  tolerances, no matrix exponential, no fixed grid;
- stick-slip by **event location**: while the hub slips, a terminal event on theta' = 0
  stops it (then it sticks if the constraint torque is at most the stiction, else it reverses);
  while it is stuck (theta' = 0, theta fixed, the beam a clamped beam), terminal events on
  tau_app = +-stiction break it away;
- ``time_delay`` as a **continuous-time buffer**: the command at t - D is the control law
  evaluated on the dense-output history of earlier segments (method of steps: no segment is
  longer than D, so the history it reads is complete), with zero pre-history (before
  t0 + D the amplifier has been commanded nothing);
- ``actuator_saturation`` with events at the corners (the segment's RHS is smooth);
- integration restarts at every discontinuity of the inputs: the noise switches (engine grid),
  the control instants of a sampled law, the open-loop Va samples, each shifted by D too.

Truth-only effects (``effects.TRUTH_EFFECT_NAMES``, not in the diagnosis vocabulary, for
test and benchmark "truth"): an ideal amplifier slew-rate limit (events where the input's
rate reaches the limit and where the slewing output meets the input again), gear backlash
(a motor rotor with its own inertia, joined to the hub by a gear mesh with free play: events
at both contact edges), and a motor-mount resonance (the housing on a torsional spring; the
pot reads the hub angle relative to the housing). See docs/simulation.md.
"""
from __future__ import annotations

import bisect
import heapq
import logging
import math

import numpy as np
from scipy.integrate import solve_ivp

from .blas import single_thread_blas
from .effects import Effects, parse_effects
from .engine import DEFAULT_STEP_S, STICK_VELOCITY, SimResult, SimulationFailed, _Sim, recorded_channels

log = logging.getLogger(__name__)

DEFAULT_METHOD = "DOP853"
DEFAULT_RTOL = 1e-10
DEFAULT_ATOL = 1e-12
#: the largest step while events are armed (a sign change inside one step is found only if
#: the event function changes sign once in it)
EVENT_MAX_STEP = 2e-3
#: at most this many events in one run (a chattering stick-slip is reported, not looped)
MAX_EVENTS = 200_000
#: Chebyshev nodes on [0, 1] and the inverse Vandermonde matrix of the degree-8 polynomial
#: through them (the command history, per solver step)
_NODES = 0.5 - 0.5 * np.cos((2 * np.arange(9) + 1) * np.pi / 18)
_VINV = np.linalg.inv(np.vander(_NODES, 9, increasing=True))


def simulate_experiment_ivp(exp, effects=None, *, seed: int = 0, noise: bool = True,
                            recording_noise: float = 0.0, nonlinear: bool = False,
                            step_s: float = DEFAULT_STEP_S, control_rate_hz: float | None = None,
                            method: str = DEFAULT_METHOD, rtol: float = DEFAULT_RTOL,
                            atol: float = DEFAULT_ATOL) -> SimResult:
    """Simulate ``exp`` as ``engine.simulate_experiment`` does, with ``solve_ivp``.

    Same arguments and result as the engine's (``step_s`` only fixes the grid the noise is
    drawn on, as in the engine, so both see the same noise); ``method``, ``rtol``, ``atol``
    go to ``solve_ivp``. The truth-only effects (slew_rate_limit, backlash,
    mount_resonance) are accepted here.
    """
    eff = parse_effects(effects)
    if not noise:
        eff = eff.without_noise()
    with single_thread_blas():
        return _IVP(exp, eff, seed, recording_noise, nonlinear, step_s, control_rate_hz,
                    method, rtol, atol).run()


class _Seg:
    __slots__ = ("ta", "tb", "sol", "mode", "c")

    def __init__(self, ta, tb, sol, mode, c):
        self.ta, self.tb, self.sol, self.mode, self.c = ta, tb, sol, mode, c


class _IVP:
    def __init__(self, exp, eff: Effects, seed, recording_noise, nonlinear, step_s,
                 control_rate_hz, method, rtol, atol):
        from dataclasses import replace

        self.exp, self.eff = exp, eff
        # the engine's set-up of the same model (true plant, law, x0) and its noise draws
        base_eff = replace(eff, slew_volts_per_s=None, backlash_rad=0.0, mount_hz=None)
        b = _Sim(exp, base_eff, seed, recording_noise, nonlinear, step_s, control_rate_hz)
        self.base = b
        self.method, self.rtol, self.atol = method, float(rtol), float(atol)
        self.p = p = b.plant
        self.n = n = p.n
        self.Tm = b.Tm
        self.law = b.law
        self.open = b.open
        self.sampled = b.sampled
        self.Tc = b.Tc
        self.cont = not self.open and not self.sampled      # continuous-time law
        self.nonlinear = bool(nonlinear)
        self.D = float(eff.delay_s)
        self.M = np.asarray(p.M, dtype=float)
        self.K = np.asarray(p.K, dtype=float)
        self.C = np.array(p.C, dtype=float)
        self.B = np.asarray(p.B, dtype=float)
        self.Minv = np.linalg.inv(self.M)
        Mmm = self.M[1:, 1:]
        self.Mmm_inv = np.linalg.inv(Mmm) if n > 1 else np.zeros((0, 0))
        w = np.zeros(n)
        w[0] = 1.0
        if n > 1:
            w[1:] = -self.M[0, 1:] @ self.Mmm_inv
        self.wlock = w                      # tau_app = w . Q
        self.mass = p.beam.mass_per_length
        self.beta = np.asarray(p.phi2, dtype=float) if p.phi2 is not None else np.zeros(n - 1)
        self._state_layout(eff)          # nr, ni, i_xs, slew, backlash, mount, N
        self._law_vectors()              # Kn, Kxi, Gs, kvec
        law = self.law
        self.noise = b.noise
        self.grid = b.grid
        self.sat = eff.saturation_volts
        self.off = eff.offset_volts
        self.fric = eff.friction
        self.fk, self.fs = eff.friction_lb_in, eff.stiction_lb_in
        self.t_exp = np.asarray(exp.t, dtype=float)
        self.t0, self.tend = float(self.t_exp[0]), float(self.t_exp[-1])
        self.tol = 1e-9 * max(1.0, abs(self.tend))
        if self.open:
            self.va = np.asarray(exp.channels["Va"], dtype=float)
        self.shaper = getattr(exp, "reference_shaper", None) if law is not None else None
        self.hist = []                      # segments (history for the delay, and the output)
        self.hist_ta = []
        self.held_t = []                    # sampled law: control instants and held commands
        self.held_v = []
        self.events = {"stick": 0, "breakaway": 0, "reversal": 0, "saturation": 0,
                       "slew": 0, "contact": 0}
        self.ctrl_t = []                    # sampled law: the control instants (static_breaks)
        self._sd = None                     # sampled law: the estimators' discrete state
        if self.sampled:
            lt = law.lam * self.Tc
            a = np.exp(-lt)
            self._sd = {"xi": None, "m_prev": None, "xI": 0.0, "a": a, "c0": -(1.0 - a) * law.g0,
                        "c1": -law.g0 * (1.0 - (1.0 - a) / np.where(lt > 0, lt, 1.0))}

    def _state_layout(self, eff):
        """Where each part of the state sits: [q, q', xs (law), u_a (slew), rotor (backlash), housing (mount)]."""
        n, p = self.n, self.p
        i = 2 * n
        self.nr = self.law.nr if self.cont else 0
        self.ni = self.law.ni if self.cont else 0
        self.i_xs = i
        i += self.nr + self.ni
        self.slew = eff.slew_volts_per_s
        self.i_ua = None
        if self.slew is not None:
            self.i_ua = i
            i += 1
        self.bl = eff.backlash_rad > 0.0
        self.i_bm = None
        if self.bl:
            self.i_bm = i
            i += 2
            J0 = self.M[0, 0]
            self.Jm = eff.backlash_inertia_ratio * J0
            w_mesh = 2 * math.pi * eff.backlash_mesh_hz
            # the mesh rings at mesh_hz with the rotor against the hub's instantaneous inertia
            # (the hub with the beam's modes free: 1 / (M^-1)[0, 0])
            Jh = 1.0 / self.Minv[0, 0]
            Jr = self.Jm * Jh / (self.Jm + Jh)
            self.kg = Jr * w_mesh ** 2
            self.cg = 2 * eff.backlash_zeta * Jr * w_mesh
            self.half = 0.5 * eff.backlash_rad
            bemf = p.motor.back_emf
            self.bemf_m = bemf                       # the back EMF acts on the rotor
            self.C[0, 0] -= bemf
        self.mt = eff.mount_hz is not None
        self.i_mt = None
        if self.mt:
            self.i_mt = i
            i += 2
            Jb = self.M[0, 0] / eff.mount_coupling
            wb = 2 * math.pi * eff.mount_hz
            self.Jb, self.kb, self.cb = Jb, Jb * wb ** 2, 2 * eff.mount_zeta * Jb * wb
        self.N = i

    def _law_vectors(self):
        """The law's vectors: V_cmd = Kn . m + Kxi . xs + Gs r, and its state part kvec . z."""
        n = self.n
        law = self.law
        if law is not None:
            self.Kn = law.Kn               # V_cmd = Kn . m + Kxi . xs + Gs r
            self.Kxi = law.Kxi
            self.Gs = law.Gs
        # the law's state part g(z) = Kn . (m - n) + Kxi . xs (V_cmd = g(z) + Kn . n + Gs r)
        self.kvec = np.zeros(self.N)
        if self.cont:
            self.kvec[:n] = self.Kn @ self.Tm
            if self.mt:
                self.kvec[self.i_mt] = -self.Kn[0] * self.Tm[0, 0]
            self.kvec[self.i_xs:self.i_xs + self.nr + self.ni] = self.Kxi

    # ------------------------------------------------------------------ signals
    def r_at(self, t):
        if self.shaper is None:
            return self.law.r
        from ..loop.prefilter import shaped_reference

        th0 = float(self.base.x0[0])
        th = shaped_reference(np.array([t - self.t0]), th0, math.radians(self.exp.reference_deg),
                              float(self.shaper))[0]
        return self.law.GP[0] * self.exp.plant.instruments.pot_gain * th

    def r_dot(self, t):
        if self.shaper is None:
            return 0.0
        e = 1e-6
        return (self.r_at(t + e) - self.r_at(max(self.t0, t - e))) / (t + e - max(self.t0, t - e))

    def meas(self, z, nk):
        """m = [Thm, ST1, ST2, ST3] (V) as the instruments read them."""
        m = self.Tm @ z[:self.n] + nk
        if self.mt:
            m[0] -= self.Tm[0, 0] * z[self.i_mt]
        return m

    def meas_dot(self, z):
        md = self.Tm @ z[self.n:2 * self.n]
        if self.mt:
            md[0] -= self.Tm[0, 0] * z[self.i_mt + 1]
        return md

    def cmd(self, z, nk, r):
        """The continuous law's command V_cmd at a state (V)."""
        v = float(self.Kn @ self.meas(z, nk)) + self.Gs * r
        if self.nr + self.ni:
            v += float(self.Kxi @ z[self.i_xs:self.i_xs + self.nr + self.ni])
        return v

    def xs_dot(self, z, m, r):
        law, nr = self.law, self.nr
        out = np.empty(nr + self.ni)
        xi = z[self.i_xs:self.i_xs + nr]
        out[:nr] = -law.lam * xi - law.g0 * law.lam * m[law.rate]
        if self.ni:
            out[nr] = r / law.GP[0] - m[0]
        return out

    def cmd_dot(self, z, nk, r, rd):
        v = float(self.Kn @ self.meas_dot(z)) + self.Gs * rd
        if self.nr + self.ni:
            v += float(self.Kxi @ self.xs_dot(z, self.meas(z, nk), r))
        return v

    def z_hist(self, t):
        """The state at an earlier time t from the dense-output history."""
        j = bisect.bisect_right(self.hist_ta, t) - 1
        j = min(max(j, 0), len(self.hist) - 1)
        return self.hist[j].sol(t)

    def g_hist(self, t, deriv=False):
        """g(z(t)) (or its time derivative) at an earlier time t, from the command history.

        Each solver step's dense output is a polynomial (degree 7 for DOP853); g on that step
        is stored as the degree-8 polynomial through 9 Chebyshev nodes, so this is the dense
        output itself (to rounding), for a fraction of the cost of evaluating the state.
        """
        j = bisect.bisect_right(self.hist_ta, t) - 1
        j = min(max(j, 0), len(self.hist) - 1)
        pts, coef = self.hist[j].c["_poly"]
        i = bisect.bisect_right(pts, t) - 1
        i = min(max(i, 0), len(pts) - 2)
        h = pts[i + 1] - pts[i]
        x = (t - pts[i]) / h
        cc = coef[i]
        if not deriv:
            v = 0.0
            for a in cc[::-1]:
                v = v * x + a
            return v
        v = 0.0
        for k in range(len(cc) - 1, 0, -1):
            v = v * x + k * cc[k]
        return v / h

    def _poly(self, sol, ta, tb):
        """The per-step polynomial coefficients of g(z(t)) on a finished segment."""
        ts = np.asarray(sol.ts, dtype=float)
        if len(ts) < 2:
            ts = np.array([ta, tb])
        h = np.diff(ts)
        keep = h > 0
        ts0, h = ts[:-1][keep], h[keep]
        pts = np.concatenate([ts0, [ts0[-1] + h[-1]]]) if len(ts0) else np.array([ta, tb])
        tau = (ts0[:, None] + _NODES[None, :] * h[:, None]).ravel()
        g = self.kvec @ sol(tau)
        coef = g.reshape(len(ts0), len(_NODES)) @ _VINV.T
        return list(pts), coef

    # ------------------------------------------------------------------ the amplifier
    def u_raw(self, t, z, c):
        """The amplifier input before saturation: V_cmd(t - D) + offset."""
        if c["pre"]:
            return self.off
        if self.open:
            return float(np.interp(t - self.D, self.t_exp, self.va)) + self.off
        if self.sampled:
            return c["held_del"] + self.off
        if self.D == 0.0:
            return self.cmd(z, c["nk"], self.r_at(t) if self.shaper else self.law.r) + self.off
        td = t - self.D
        r = self.r_at(td) if self.shaper else self.law.r
        return self.g_hist(td) + c["kn_del"] + self.Gs * r + self.off

    def u_raw_dot(self, t, z, c):
        if c["pre"] or self.sampled:
            return 0.0
        if self.open:
            return c["va_slope"]
        td = t - self.D
        if self.D == 0.0:
            r = self.r_at(td) if self.shaper else self.law.r
            return self.cmd_dot(z, c["nk"], r, self.r_dot(td))
        return self.g_hist(td, deriv=True) + self.Gs * self.r_dot(td)

    def u_in(self, t, z, c, mode):
        """The amplifier input after saturation (what the slew limiter follows)."""
        s = mode["sat"]
        if s > 0:
            return self.sat
        if s < 0:
            return -self.sat
        return self.u_raw(t, z, c)

    def u_amp(self, t, z, c, mode):
        """What drives the motor: the input, or the slewing amplifier output."""
        if self.slew is not None and mode["slew"] != 0:
            return float(z[self.i_ua])
        return self.u_in(t, z, c, mode)

    # ------------------------------------------------------------------ mechanics
    def gear(self, z, mode):
        if not self.bl or mode["contact"] == 0:
            return 0.0
        x = z[self.i_bm] - z[0]
        xd = z[self.i_bm + 1] - z[self.n]
        return self.kg * (x - mode["contact"] * self.half) + self.cg * xd

    def forces(self, z, u, mode):
        """Q without hub friction (lb in), and the nonlinear forces F (or None)."""
        n = self.n
        q, qd = z[:n], z[n:2 * n]
        Q = -self.K @ q - self.C @ qd
        if not self.bl:
            Q = Q + self.B * u
        else:
            Q[0] += self.gear(z, mode)
        F = None
        if self.nonlinear:
            thd = qd[0]
            F = np.zeros(n)
            F[0] = -2 * self.mass * np.sum(self.beta * q[1:] * qd[1:]) * thd
            F[1:] = self.mass * self.beta * q[1:] * thd * thd
            Q = Q + F
        return Q

    def tau_app(self, z, u, mode):
        """The torque the locked hub must resist (theta' = 0)."""
        zz = z.copy()
        zz[self.n] = 0.0
        return float(self.wlock @ self.forces(zz, u, mode))

    def rhs(self, t, z, c, mode):
        n = self.n
        dz = np.zeros(self.N)
        ui = self.u_in(t, z, c, mode)
        u = float(z[self.i_ua]) if (self.slew is not None and mode["slew"] != 0) else ui
        dz[:n] = z[n:2 * n]
        if mode["lock"]:
            dz[0] = 0.0
            Q = self.forces(z, u, mode)
            if n > 1:
                dz[n + 1:2 * n] = self.Mmm_inv @ Q[1:]
        else:
            Q = self.forces(z, u, mode)
            if self.fric:
                Q[0] -= self.fk * mode["d"]
            if self.nonlinear:
                dJ = self.mass * np.sum(self.beta * z[1:n] ** 2)
                a = self.Minv @ Q
                thdd = a[0] / (1.0 + dJ * self.Minv[0, 0])
                Q[0] -= dJ * thdd
            dz[n:2 * n] = self.Minv @ Q
        if self.cont and self.nr + self.ni:
            r = self.r_at(t) if self.shaper else self.law.r
            dz[self.i_xs:self.i_xs + self.nr + self.ni] = self.xs_dot(z, self.meas(z, c["nk"]), r)
        if self.slew is not None:
            if mode["slew"] != 0:
                dz[self.i_ua] = mode["slew"] * self.slew
            else:
                dz[self.i_ua] = 0.0 if mode["sat"] else self.u_raw_dot(t, z, c)
        if self.bl:
            k = self.i_bm
            dz[k] = z[k + 1]
            dz[k + 1] = (self.B[0] * u - self.bemf_m * z[k + 1] - self.gear(z, mode)) / self.Jm
        if self.mt:
            k = self.i_mt
            dz[k] = z[k + 1]
            dz[k + 1] = (-self.B[0] * u - self.cb * z[k + 1] - self.kb * z[k]) / self.Jb
        return dz

    def system(self, c, mode):
        """The segment's right-hand side as dz = A z + bu u + k0 (+ kr r(t) for a shaped r).

        The same equations as ``rhs`` (the reference form, kept for the nonlinear beam and
        checked against this one in the tests), assembled once per segment.
        """
        n, N = self.n, self.N
        A = np.zeros((N, N))
        bu = np.zeros(N)
        k0 = np.zeros(N)
        kr = np.zeros(N)
        lock = mode["lock"]
        if lock:
            Mi = np.zeros((n, n))
            Mi[1:, 1:] = self.Mmm_inv
        else:
            Mi = self.Minv
            A[:n, n:2 * n] = np.eye(n)
        if lock:
            A[1:n, n + 1:2 * n] = np.eye(n - 1)
        A[n:2 * n, :n] = -Mi @ self.K
        A[n:2 * n, n:2 * n] = -Mi @ self.C
        if not self.bl:
            bu[n:2 * n] = Mi @ self.B
        if self.fric and not lock:
            k0[n:2 * n] += Mi[:, 0] * (-self.fk * mode["d"])
        if self.bl:
            k = self.i_bm
            gvec = np.zeros(N)
            g0 = 0.0
            if mode["contact"] != 0:
                gvec[k], gvec[0] = self.kg, -self.kg
                gvec[k + 1], gvec[n] = self.cg, -self.cg
                g0 = -self.kg * mode["contact"] * self.half
            A[n:2 * n, :] += np.outer(Mi[:, 0], gvec)
            k0[n:2 * n] += Mi[:, 0] * g0
            A[k, k + 1] = 1.0
            A[k + 1, :] -= gvec / self.Jm
            A[k + 1, k + 1] -= self.bemf_m / self.Jm
            bu[k + 1] = self.B[0] / self.Jm
            k0[k + 1] = -g0 / self.Jm
        if self.mt:
            k = self.i_mt
            A[k, k + 1] = 1.0
            A[k + 1, k] = -self.kb / self.Jb
            A[k + 1, k + 1] = -self.cb / self.Jb
            bu[k + 1] = -self.B[0] / self.Jb
        if self.cont and self.nr + self.ni:
            law = self.law
            nk = c["nk"]
            for j, ch in enumerate(law.rate):
                row = self.i_xs + j
                a = law.g0[j] * law.lam[j]
                A[row, :n] = -a * self.Tm[ch]
                if self.mt and ch == 0:
                    A[row, self.i_mt] = a * self.Tm[0, 0]
                A[row, row] = -law.lam[j]
                k0[row] = -a * nk[ch]
            if self.ni:
                row = self.i_xs + self.nr
                A[row, :n] = -self.Tm[0]
                if self.mt:
                    A[row, self.i_mt] = self.Tm[0, 0]
                k0[row] = -nk[0]
                if self.shaper is None:
                    k0[row] += law.r / law.GP[0]
                else:
                    kr[row] = 1.0 / law.GP[0]
        if self.slew is not None and mode["slew"] != 0:
            k0[self.i_ua] = mode["slew"] * self.slew
        return A, bu, k0, (kr if self.shaper is not None and kr.any() else None)

    def rhs_fast(self, t, z, sysm, c, mode):
        A, bu, k0, kr = sysm
        slewing = self.slew is not None and mode["slew"] != 0
        u = float(z[self.i_ua]) if slewing else self.u_in(t, z, c, mode)
        dz = A @ z + bu * u + k0
        if kr is not None:
            dz += kr * self.r_at(t)
        if self.slew is not None and not slewing and not mode["sat"]:
            dz[self.i_ua] = self.u_raw_dot(t, z, c)
        return dz

    # ------------------------------------------------------------------ events
    def make_events(self, c, mode):
        evs = []

        def add(fn, direction, tag):
            fn.terminal = True
            fn.direction = direction
            evs.append((fn, tag))

        n = self.n
        if self.fric:
            if mode["lock"]:
                add(lambda t, z: self.tau_app(z, self.u_amp(t, z, c, mode), mode) - self.fs, 1.0, "break+")
                add(lambda t, z: self.tau_app(z, self.u_amp(t, z, c, mode), mode) + self.fs, -1.0, "break-")
            else:
                add(lambda t, z: z[n], -float(mode["d"]), "stop")
        if self.sat is not None:
            s = self.sat
            if mode["sat"] == 0:
                add(lambda t, z: self.u_raw(t, z, c) - s, 1.0, "sat+")
                add(lambda t, z: self.u_raw(t, z, c) + s, -1.0, "sat-")
            elif mode["sat"] > 0:
                add(lambda t, z: self.u_raw(t, z, c) - s, -1.0, "unsat")
            else:
                add(lambda t, z: self.u_raw(t, z, c) + s, 1.0, "unsat")
        if self.slew is not None:
            S = self.slew
            if mode["slew"] == 0:
                if not mode["sat"] and not self.sampled:
                    add(lambda t, z: self.u_raw_dot(t, z, c) - S, 1.0, "slew+")
                    add(lambda t, z: self.u_raw_dot(t, z, c) + S, -1.0, "slew-")
            else:
                add(lambda t, z: z[self.i_ua] - self.u_in(t, z, c, mode), float(mode["slew"]), "meet")
        if self.bl:
            h, k = self.half, self.i_bm
            if mode["contact"] == 0:
                add(lambda t, z: z[k] - z[0] - h, 1.0, "c+")
                add(lambda t, z: z[k] - z[0] + h, -1.0, "c-")
            elif mode["contact"] > 0:
                add(lambda t, z: z[k] - z[0] - h, -1.0, "c0")
            else:
                add(lambda t, z: z[k] - z[0] + h, 1.0, "c0")
        return evs

    # ------------------------------------------------------------------ segment constants
    def consts(self, t):
        """The inputs held over the segment starting at t (noise, held commands, Va slope)."""
        tol = self.tol
        c = {"pre": self.D > 0.0 and t < self.t0 + self.D - tol}
        g = self.grid
        k = min(max(bisect.bisect_right(g, t + tol) - 1, 0), len(g) - 1)
        c["nk"] = self.noise[k]
        if self.cont and self.D > 0.0:
            kd = min(max(bisect.bisect_right(g, t - self.D + tol) - 1, 0), len(g) - 1)
            c["nk_del"] = self.noise[kd]
            c["kn_del"] = float(self.Kn @ self.noise[kd])
        if self.sampled:
            if c["pre"] or not self.held_t:
                c["held_del"] = 0.0
            else:
                j = bisect.bisect_right(self.held_t, t - self.D + tol) - 1
                c["held_del"] = self.held_v[j] if j >= 0 else 0.0
            c["held"] = self.held_v[-1] if self.held_t else 0.0
        if self.open:
            te, va = self.t_exp, self.va
            j = min(max(bisect.bisect_right(te, t - self.D + tol) - 1, 0), len(te) - 2) if len(te) > 1 else 0
            c["va_slope"] = float((va[j + 1] - va[j]) / (te[j + 1] - te[j])) if len(te) > 1 and t - self.D >= te[0] - tol and t - self.D < te[-1] - tol else 0.0
        return c

    def control_instant(self, t, z):
        """The sampled law's update at a control instant (as the engine's, ramp-invariant)."""
        law = self.law
        g = self.grid
        k = min(max(bisect.bisect_right(g, t + self.tol) - 1, 0), len(g) - 1)
        m = self.meas(z, self.noise[k])
        mr = m[law.rate]
        st = self._sd
        if st["xi"] is None:
            st["xi"] = -law.g0 * mr
        else:
            st["xi"] = st["a"] * st["xi"] + st["c0"] * st["m_prev"] + st["c1"] * (mr - st["m_prev"])
        st["m_prev"] = mr
        wv = st["xi"] + law.g0 * mr
        r = self.r_at(t) if self.shaper else law.r
        held = law.Gs * (r - law.GP @ m - law.GV @ wv)
        if law.ni:
            held += law.Gs * law.Gint * st["xI"]
            st["xI"] += self.Tc * (r / law.GP[0] - m[0])
        self.held_t.append(t)
        self.held_v.append(float(held))

    # ------------------------------------------------------------------ mode checks at a restart
    def settle_modes(self, t, z, c, mode, after_event: bool):
        """Modes at a segment start where an input may have jumped (not after an event)."""
        n = self.n
        if after_event:
            return
        if self.sat is not None:
            ur = self.u_raw(t, z, c)
            mode["sat"] = 1 if ur > self.sat else (-1 if ur < -self.sat else 0)
        if self.slew is not None:
            ui = self.u_in(t, z, c, mode)
            ua = float(z[self.i_ua])
            if abs(ui - ua) > 1e-9 * max(1.0, abs(ui)):
                mode["slew"] = 1 if ui > ua else -1
                self.events["slew"] += 1
            elif mode["slew"] != 0:
                mode["slew"] = 0
            if mode["slew"] == 0:
                z[self.i_ua] = ui
                if not mode["sat"] and not self.sampled:
                    du = self.u_raw_dot(t, z, c)
                    if abs(du) > self.slew:
                        mode["slew"] = 1 if du > 0 else -1
        if self.fric:
            u = self.u_amp(t, z, c, mode)
            if mode["lock"]:
                ta = self.tau_app(z, u, mode)
                if abs(ta) > self.fs:
                    mode["lock"] = False
                    mode["d"] = 1 if ta > 0 else -1
                    self.events["breakaway"] += 1
            elif abs(z[n]) < STICK_VELOCITY and abs(self.tau_app(z, u, mode)) <= self.fs:
                mode["lock"] = True       # Karnopp, as the engine: at rest under a small torque
                z[n] = 0.0
                self.events["stick"] += 1

    def handle(self, tag, t, z, c, mode, instant=False):
        """Apply the event ``tag`` at t. ``instant``: it fired as soon as its segment began."""
        n = self.n
        if tag == "stop":
            z[n] = 0.0
            ta = self.tau_app(z, self.u_amp(t, z, c, mode), mode)
            # a hub that stops again the instant it reversed or broke away sits exactly at the
            # stiction limit with the torque falling through it: it sticks
            if abs(ta) <= self.fs or instant:
                mode["lock"] = True
                self.events["stick"] += 1
            else:
                mode["d"] = 1 if ta > 0 else -1
                self.events["reversal"] += 1
        elif tag in ("break+", "break-"):
            mode["lock"] = False
            mode["d"] = 1 if tag == "break+" else -1
            z[n] = 0.0
            self.events["breakaway"] += 1
        elif tag in ("sat+", "sat-", "unsat"):
            mode["sat"] = {"sat+": 1, "sat-": -1, "unsat": 0}[tag]
            self.events["saturation"] += 1
        elif tag in ("slew+", "slew-"):
            z[self.i_ua] = self.u_in(t, z, c, mode)
            mode["slew"] = 1 if tag == "slew+" else -1
            self.events["slew"] += 1
        elif tag == "meet":
            z[self.i_ua] = self.u_in(t, z, c, mode)
            mode["slew"] = 0
            if not mode["sat"] and not self.sampled:
                du = self.u_raw_dot(t, z, c)
                if abs(du) > self.slew:
                    mode["slew"] = 1 if du > 0 else -1
        elif tag in ("c+", "c-", "c0"):
            mode["contact"] = {"c+": 1, "c-": -1, "c0": 0}[tag]
            self.events["contact"] += 1

    # ------------------------------------------------------------------ breakpoints
    def static_breaks(self):
        D, t0, tend = self.D, self.t0, self.tend
        pts = [np.array([tend])]
        if D > 0:
            pts.append(np.array([t0 + D]))
        if self.open:
            pts += [self.t_exp, self.t_exp + D]
        if self.sampled:
            nc = int(np.floor((tend - t0) / self.Tc + 1e-9))
            ctrl = t0 + self.Tc * np.arange(nc + 1)
            self.ctrl_t = ctrl
            pts += [ctrl, ctrl + D]
        if self.cont and self.eff.noisy:
            pts += [self.grid, self.grid + D]
        allp = np.sort(np.concatenate(pts))
        allp = allp[(allp > t0 + self.tol) & (allp <= tend + self.tol)]
        keep = np.concatenate([[True], np.diff(allp) > self.tol]) if len(allp) else np.zeros(0, bool)
        return allp[keep]

    # ------------------------------------------------------------------ run
    def run(self) -> SimResult:
        """Integrate segment by segment between the inputs' breakpoints and the events."""
        z, mode = self._initial_state()
        breaks = self.static_breaks()
        bi = 0
        dyn = []                                      # event times + D (kinks of the command)
        t = self.t0
        after_event = False
        nseg = nev = zero_len = ctrl_i = 0
        events_armed = self.fric or self.sat is not None or self.slew is not None or self.bl
        max_step = EVENT_MAX_STEP if events_armed else np.inf
        while t < self.tend - self.tol:
            # an input may jump here (a breakpoint), unless this restart is only an event's
            at_break = (not after_event) or (bi < len(breaks) and breaks[bi] <= t + self.tol) \
                or bool(dyn and dyn[0] <= t + self.tol)
            ctrl_i = self._control_instants(t, z, ctrl_i)
            c = self.consts(t)
            self.settle_modes(t, z, c, mode, not at_break)
            while bi < len(breaks) and breaks[bi] <= t + self.tol:
                bi += 1
            while dyn and dyn[0] <= t + self.tol:
                heapq.heappop(dyn)
            tb = self._segment_end(t, bi, breaks, dyn)
            md = dict(mode)
            evs = self.make_events(c, md)
            sol = self._solve_segment(t, tb, z, c, md, evs, max_step)
            nseg += 1
            if sol.status == 1:                        # a terminal event
                te, z, instant = self._terminal_event(sol, t, evs, c, mode, md)
                nev += 1
                zero_len = zero_len + 1 if instant else 0
                if nev > MAX_EVENTS or zero_len > 100:
                    raise SimulationFailed(f"{nev} events by t = {te:.6g} s, {zero_len} at one "
                                           "instant (chattering)")
                if self.cont and self.D > 0:
                    heapq.heappush(dyn, te + self.D)
                t = te
                after_event = True
            else:
                self._push(t, tb, sol.sol, md, c)
                z = sol.y[:, -1].copy()
                if mode["lock"]:
                    z[self.n] = 0.0
                if self.slew is not None and mode["slew"] == 0:
                    z[self.i_ua] = self.u_in(tb, z, c, md)     # tracking: the output is the input
                t = tb
                after_event = False
        self._control_instants(t, z, ctrl_i)    # the command of a last control instant (only logged)
        return self._output(nseg, nev)

    def _initial_state(self):
        """(z(t0), the mode record: stuck, slip direction, saturation, slew, contact)."""
        n, b = self.n, self.base
        z = np.zeros(self.N)
        z[:2 * n] = b.x0
        if self.cont and self.nr:                      # w(0) = 0  =>  xi(0) = -g0 m(0)
            m0 = self.meas(z, self.noise[0])
            z[self.i_xs:self.i_xs + self.nr] = -self.law.g0 * m0[self.law.rate]
        if self.bl:
            z[self.i_bm], z[self.i_bm + 1] = z[0], z[n]
        if self.slew is not None:                      # before t0 the amplifier sat at its input
            z[self.i_ua] = float(np.clip(self.off, -self.sat, self.sat)) if self.sat else self.off
        mode = {"lock": False, "d": 0, "sat": 0, "slew": 0, "contact": 0}
        if self.fric:
            if z[n] != 0.0:
                mode["d"] = 1 if z[n] > 0 else -1
            else:
                mode["lock"] = True
        return z, mode

    def _control_instants(self, t, z, ctrl_i) -> int:
        """The sampled law's control instants up to t (the held command's updates)."""
        if self.sampled:
            while ctrl_i < len(self.ctrl_t) and self.ctrl_t[ctrl_i] <= t + self.tol:
                self.control_instant(self.ctrl_t[ctrl_i], z)
                ctrl_i += 1
        return ctrl_i

    def _segment_end(self, t, bi, breaks, dyn) -> float:
        """The next breakpoint: a static one, a delayed event kink, t + D, or the end."""
        tb = breaks[bi] if bi < len(breaks) else self.tend
        if dyn:
            tb = min(tb, dyn[0])
        if self.cont and self.D > 0:
            tb = min(tb, t + self.D)
        return min(tb, self.tend)

    def _solve_segment(self, t, tb, z, c, md, evs, max_step):
        if self.nonlinear:
            fun = (lambda tt, zz: self.rhs(tt, zz, c, md))
        else:
            sysm = self.system(c, md)
            fun = (lambda tt, zz: self.rhs_fast(tt, zz, sysm, c, md))
        sol = solve_ivp(fun, (t, tb), z, method=self.method,
                        rtol=self.rtol, atol=self.atol, dense_output=True,
                        events=[e for e, _ in evs] or None, max_step=max_step)
        if sol.status < 0:
            raise SimulationFailed(f"solve_ivp failed at t = {t:.6g} s: {sol.message}")
        return sol

    def _terminal_event(self, sol, t, evs, c, mode, md):
        """The first event(s) of a segment: (its time, the state there, zero-length step?);
        the segment up to it is recorded and each event that fired is handled."""
        te = None
        hits = []
        for j, tev in enumerate(sol.t_events):
            if len(tev):
                if te is None or tev[0] < te - 1e-14:
                    te, hits = tev[0], [j]
                elif abs(tev[0] - te) <= 1e-14:
                    hits.append(j)
        z = sol.y_events[hits[0]][0].copy()
        self._push(t, te, sol.sol, md, c)
        instant = te - t <= 1e-12 * max(1.0, abs(t))
        for j in hits:
            self.handle(evs[j][1], te, z, c, mode, instant)
        return te, z, instant

    def _push(self, ta, tb, sol, mode, c):
        if self.cont and self.D > 0:
            c = dict(c)
            c["_poly"] = self._poly(sol, ta, tb)
        self.hist.append(_Seg(ta, tb, sol, dict(mode), c))
        self.hist_ta.append(ta)

    # ------------------------------------------------------------------ output
    def _output(self, nseg, nev) -> SimResult:
        n = self.n
        b = self.base
        ts = self.t_exp
        ns = len(ts)
        out_m = np.zeros((ns, 4))
        out_va = np.zeros(ns)
        out_x = np.zeros((ns, 2 * n))
        out_u = np.zeros(ns)
        out_f = np.zeros(ns)
        out_stuck = np.zeros(ns, dtype=bool)
        ta = np.array(self.hist_ta)
        segi = np.clip(np.searchsorted(ta, ts + self.tol, side="right") - 1, 0, len(self.hist) - 1)
        nidx = b.sample_idx
        held_t = np.array(self.held_t)
        for i in range(ns):
            s = self.hist[segi[i]]
            tt = min(max(ts[i], s.ta), s.tb)
            z = s.sol(tt)
            mode, c = s.mode, s.c
            if mode["lock"]:
                z[n] = 0.0
            nk = self.noise[nidx[i]]
            out_m[i] = self.meas(z, nk)
            out_x[i] = z[:2 * n]
            if self.open:
                out_va[i] = self.va[i]
            elif self.sampled:
                j = np.searchsorted(held_t, ts[i] + self.tol, side="right") - 1
                out_va[i] = self.held_v[j] if j >= 0 else 0.0
            else:
                out_va[i] = self.cmd(z, nk, self.r_at(ts[i]) if self.shaper else self.law.r)
            u = self.u_amp(tt, z, c, mode)
            out_u[i] = u
            if self.fric:
                if mode["lock"]:
                    out_f[i] = -self.tau_app(z, u, mode)
                    out_stuck[i] = True
                else:
                    out_f[i] = -self.fk * mode["d"]
        channels = recorded_channels(out_va, out_m, b.rec_noise, b.rec_rng)
        p = self.p
        law = self.law
        info = {"integrator": "ivp", "method": self.method, "rtol": self.rtol, "atol": self.atol,
                "law": "open_loop" if self.open else ("sampled" if self.sampled else "continuous"),
                "segments": nseg, "events": dict(self.events), "event_count": nev,
                "control_rate_hz": (1.0 / self.Tc) if self.sampled else None,
                "true_plant": {"name": p.name, "integrals": p.integrals, "modes": p.n_modes},
                "truth_only_effects": list(self.eff.truth_only),
                "reference_volts": law.r if law is not None else 0.0,
                "seed": b.seed, "recording_noise_volts_rms": b.rec_noise,
                "nonlinear_beam": self.nonlinear, "noise_grid_step_s": b.h,
                "stuck_time_s": float(sum(s.tb - s.ta for s in self.hist if s.mode["lock"]))}
        torque = self.B[0] * out_u - p.motor.back_emf * out_x[:, n]
        return SimResult(t=ts.copy(), channels=channels, states=out_x, torque=torque,
                         friction=out_f, stuck=out_stuck, plant=p, info=info)
