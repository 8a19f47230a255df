"""Peak command of a named manoeuvre: |V_a(t_k)| <= v_max along the linear closed-loop response.

Config (``constraints.peak_command``, read by ``parse_peak_command``)::

    constraints:
      peak_command:
        manoeuvre: slew        # slew (from rest to theta_deg, default 45) | initial (hub at
                               # theta_deg, default 20, reference 0) | impulse (tip impulse)
        v_max: 10.0            # V, on the amplifier input V_a of the law (docs/presets.md)
        horizon_s: 2.0         # response length
        step_s: 0.005          # sample step; the first FINE_SPAN_S at step_s / FINE_FACTOR
        theta_deg: 45.0        # slew: the reference; initial: the initial hub angle
        tip_lb_s: 0.002        # impulse only (beamnlp simulate's impulse manoeuvre)
        x_over_L: 1.0          # impulse only

The response is that of ``beamnlp simulate`` on the nominal (first) plant without effects and
with the continuous law: z' = A(G) z + b_theta(G) theta_ref, estimators from w = 0, V_a = c(G) z
+ G_sys r, r = G_th G_pot theta_ref (``ClosedLoop.va_row``, ``b_theta_ref``). The reference
is carried as a constant extra state, so one exact step z_{k+1} = Phi(h) z_k covers every
manoeuvre. Phi(h) = expm(A_aug h) is written in CasADi MX (Taylor of order ``TAYLOR_ORDER`` on
A h / 2^s, then s squarings, s chosen at the start point so that |A h| / 2^s <= 1/64), so the
NLP gets the rows' exact Jacobian and Hessian by automatic differentiation, with no Python in
the loop. The rows are the samples u_k = V_a(t_k), k = 0 .. K (t_0 = 0: the command's jump at
the start of a slew, G_sys G_th G_pot theta_ref, is the first row), bounded by +-v_max.

The bound holds at the samples. Between them the command is smooth (the loop is strictly
proper from z to V_a after t = 0), and the first ``FINE_SPAN_S`` s, where the fast estimator
transients are, use steps 10x finer; ``peak_command_v(..., fine=True)`` measures the peak on a
grid 10x finer still (scipy's expm, independent of the CasADi rows) and the recheck reports it.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..config import as_float, as_str, check_keys

MANOEUVRES = ("slew", "initial", "impulse")
PEAK_KEYS = {"manoeuvre", "v_max", "horizon_s", "step_s", "theta_deg", "tip_lb_s", "x_over_L"}
DEFAULT_THETA_DEG = {"slew": 45.0, "initial": 20.0}
FINE_SPAN_S = 0.05
FINE_FACTOR = 10
TAYLOR_ORDER = 6
#: the NLP's rows stop this far (relative) inside v_max, so that IPOPT's constraint tolerance
#: (~1e-8) cannot leave the returned design a hair above it (measured: 10.00000005 V without)
V_MARGIN = 1e-6
#: at most this many samples (rows); more is refused in the config (the NLP grows with them)
MAX_SAMPLES = 5000


def parse_peak_command(spec, ctx) -> dict:
    """The validated ``constraints.peak_command`` mapping (ConfigError naming the key)."""
    if not isinstance(spec, dict):
        raise ctx.error("must be a mapping {manoeuvre, v_max, horizon_s, ...}")
    check_keys(spec, PEAK_KEYS, ctx, required=("manoeuvre", "v_max"))
    man = as_str(spec["manoeuvre"], ctx.sub("manoeuvre"), MANOEUVRES)
    out = {"manoeuvre": man,
           "v_max": as_float(spec["v_max"], ctx.sub("v_max"), min=1e-9),
           "horizon_s": as_float(spec.get("horizon_s", 2.0), ctx.sub("horizon_s"), min=1e-3, max=60.0),
           "step_s": as_float(spec.get("step_s", 0.005), ctx.sub("step_s"), min=1e-5, max=0.1)}
    for key in ("theta_deg", "tip_lb_s", "x_over_L"):
        if key in spec:
            if (key == "theta_deg") == (man == "impulse"):
                raise ctx.sub(key).error(f"not used by manoeuvre: {man}")
    if man == "impulse":
        out["tip_lb_s"] = as_float(spec.get("tip_lb_s", 0.002), ctx.sub("tip_lb_s"))
        out["x_over_L"] = as_float(spec.get("x_over_L", 1.0), ctx.sub("x_over_L"), min=0.0, max=1.0)
    else:
        out["theta_deg"] = as_float(spec.get("theta_deg", DEFAULT_THETA_DEG[man]), ctx.sub("theta_deg"),
                                    min=-360.0, max=360.0)
    if out["step_s"] > out["horizon_s"]:
        raise ctx.sub("step_s").error(f"must not exceed horizon_s ({out['horizon_s']})")
    if sum(n for _, n in sample_steps(out)) + 1 > MAX_SAMPLES:
        raise ctx.sub("step_s").error(f"gives more than {MAX_SAMPLES} samples over horizon_s; "
                                      "use a larger step_s or a shorter horizon_s")
    return out


def sample_steps(pc: dict, refine: int = 1) -> list:
    """[(h, count), ...]: FINE_FACTOR-times finer steps over the first FINE_SPAN_S, then step_s
    (each step length ``refine`` times finer still)."""
    h, T = pc["step_s"], pc["horizon_s"]
    hf = h / FINE_FACTOR
    span = min(FINE_SPAN_S, T)
    nf = max(1, int(round(span / hf)))
    rest = max(0, int(round((T - nf * hf) / h)))
    out = [(hf / refine, nf * refine)]
    if rest:
        out.append((h / refine, rest * refine))
    return out


def sample_times(pc: dict, refine: int = 1) -> np.ndarray:
    t = [0.0]
    for h, n in sample_steps(pc, refine):
        t += list(t[-1] + h * np.arange(1, n + 1))
    return np.array(t)


def _initial(loop, pc) -> np.ndarray:
    """Augmented initial state [z0; theta_ref (rad)]."""
    n = loop.plant.n
    z = np.zeros(loop.n_states + 1)
    man = pc["manoeuvre"]
    if man == "slew":
        z[-1] = math.radians(pc["theta_deg"])
    elif man == "initial":
        z[0] = math.radians(pc["theta_deg"])
    else:
        from ..sim.config import impulse_velocity
        z[n:2 * n] = impulse_velocity(loop.plant, pc["tip_lb_s"], pc["x_over_L"])
    return z


def _augmented(loop, G, lib):
    """(A_aug, c_aug) of the augmented loop, for numpy (lib=np) or CasADi MX gains."""
    N, n = loop.n_states, loop.plant.n
    if lib is np:
        A = loop.A(G)
        b = loop.b_theta_ref(G)
        c, d = loop.va_row(G)
        r_per_rad = loop.reference_input(G, 1.0)
        Aa = np.zeros((N + 1, N + 1))
        Aa[:N, :N] = A
        Aa[:N, N] = b
        return Aa, np.concatenate([c, [d * r_per_rad]])
    A = ca.DM(loop.A0)
    for j, k in enumerate(loop.i_bil):
        A = A + G[0] * G[int(k)] * ca.DM(loop.P[j])
    for j, k in enumerate(loop.i_lin):
        A = A + G[int(k)] * ca.DM(loop.E[j])
    st = loop.structure
    if "Thm" in st.position:
        r_per_rad = G[int(loop.i_pos[st.position.index("Thm")])] * float(loop.plant.T[0, 0])
    else:
        r_per_rad = ca.MX(0.0)
    mb = np.zeros(N)
    mb[n:2 * n] = loop._mb
    b = G[0] * r_per_rad * ca.DM(mb)
    if st.integral:
        e = np.zeros(N)
        e[2 * n + len(st.rate)] = float(loop.plant.T[0, 0])
        b = b + ca.DM(e)
    c = ca.MX.zeros(1, N)
    for j, k in enumerate(loop.i_bil):
        c = c + G[0] * G[int(k)] * ca.DM(loop.law_rows[j]).T
    Aa = ca.vertcat(ca.horzcat(A, b), ca.MX.zeros(1, N + 1))
    return Aa, ca.horzcat(c, G[0] * r_per_rad)


def _squarings(loop, G0, h) -> int:
    Aa, _ = _augmented(loop, np.asarray(G0, dtype=float), np)
    nrm = float(np.linalg.norm(Aa, 1)) * h
    return max(0, int(math.ceil(math.log2(max(nrm, 1e-300) * 64.0)))) if nrm > 0 else 0


def _expm_mx(Aa, h, s):
    """Taylor-plus-squaring expm(Aa h) in MX (s squarings)."""
    m = Aa.shape[0]
    X = Aa * (h / 2.0 ** s)
    E = ca.MX.eye(m)
    term = ca.MX.eye(m)
    for k in range(1, TAYLOR_ORDER + 1):
        term = ca.mtimes(term, X) / k
        E = E + term
    for _ in range(s):
        E = ca.mtimes(E, E)
    return E


def response_function(loop, pc: dict, G0) -> ca.Function:
    """CasADi Function G (all gains of ``loop``) -> u (samples of V_a), exact derivatives by AD."""
    G = ca.MX.sym("G", loop.n_gains)
    Aa, ca_row = _augmented(loop, [G[i] for i in range(loop.n_gains)], ca)
    z = ca.MX(ca.DM(_initial(loop, pc)))
    zs = [z]
    for h, n in sample_steps(pc):
        Phi = _expm_mx(Aa, h, _squarings(loop, G0, h))
        for _ in range(n):
            z = ca.mtimes(Phi, z)
            zs.append(z)
    return ca.Function("peak_command", [G], [ca.mtimes(ca_row, ca.horzcat(*zs)).T])


def peak_rows(problem, G_sym, G0):
    """(rows (MX), lbg, ubg) for the NLP builder: the V_a samples of the nominal plant."""
    pc = problem.peak_command
    f = response_function(problem.loop, pc, G0)
    rows = f(ca.vertcat(*G_sym))
    k = int(rows.numel())
    v = pc["v_max"] * (1.0 - V_MARGIN)
    return rows, [-v] * k, [v] * k, f


def response(loop, G, pc: dict, refine: int = 1):
    """(t, V_a(t)) by scipy's expm (independent of the CasADi rows), ``refine`` times finer."""
    from scipy.linalg import expm
    Aa, c = _augmented(loop, np.asarray(G, dtype=float), np)
    z = _initial(loop, pc)
    u = [c @ z]
    for h, n in sample_steps(pc, refine):
        Phi = expm(Aa * h)
        for _ in range(n):
            z = Phi @ z
            u.append(c @ z)
    return sample_times(pc, refine), np.array(u)


def peak_command_v(loop, G, pc: dict, refine: int = 1) -> float:
    """max_k |V_a(t_k)| of the manoeuvre's linear response (scipy expm)."""
    return float(np.max(np.abs(response(loop, G, pc, refine)[1])))
