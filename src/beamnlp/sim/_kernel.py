"""The simulator's step loop compiled with numba (``beamnlp.sim.engine._Sim._run_kernel``).

One call runs the steps of ``_Sim._step`` for a continuous law ("linear", "split") or the
open loop, without the nonlinear beam terms, from grid index ``k0`` on: the command, the
delayed / saturated amplifier input with its first-order-hold ramp, the stick-slip state of
the hub (stick, breakaway, Karnopp), the record at the samples, and the exact one-step map
z+ = Phi z + Gamma0 v + Gamma1[:, u] du. It stops before advancing a step that the Python
code must take: a slip step inside which theta' changes sign (the event is located by
``_Sim._event``), or a step whose length is not the standard h (its discretisation is made
on demand). The caller advances that step with ``_Sim._advance`` and calls again.

The arithmetic is that of the Python loop; only the order of the sums in the products
differs (plain loops here, BLAS there), so records agree to rounding (tests/test_sim_fast.py).
"""
from __future__ import annotations

import numpy as np
from numba import njit

# input vector layout, as in engine (IU amplifier input, IT friction torque)
IU, IT = 0, 1


@njit(cache=True, nogil=True)
def run_steps(k0, mode, friction, foh_delay, has_sat, sat, off, D, f_k, f_s, stick_v, tol,
              n, kz, cmd_const, smooth, V, grid, std, fs_j, fs_w, fe_j, fe_w,
              u_open, u_end, va_log,
              Phi_s, G0_s, G1u_s, Phi_l, G0_l, G1u_l, has_g1, tz, tb,
              rec_at, rcmd, ru, rf, rstuck, RZ,
              z, st_f, st_i, out):
    """Steps from ``k0``; returns the index of the step the caller must advance (K1 = done).

    mode: 0 linear, 1 split, 2 open. State: ``z`` (in place), ``st_f`` = [d, theta_lock],
    ``st_i`` = [lock, dptr, stuck_steps, stick, breakaway, reversal]. ``out`` receives the
    returned step's (u, ramp of u, friction torque).
    """
    K1 = grid.shape[0]
    N = z.shape[0]
    nv = V.shape[1]
    znew = np.empty(N)
    v = np.empty(nv)
    for k in range(k0, K1):
        lock = st_i[0] != 0
        d = st_f[0]
        ramp_u = 0.0
        # ---- the command and the amplifier input (_command, _amp_input, _delayed_ramp)
        if mode == 2:
            rcmd[k] = va_log[k]
            u = u_open[k]
        else:
            s = 0.0
            for i in range(N):
                s += kz[i] * z[i]
            smooth[k] = s
            vcmd = s + cmd_const[k]
            rcmd[k] = vcmd
            if mode == 0:
                u = vcmd + off
            else:
                tk = grid[k] - D
                dptr = st_i[1]
                while dptr + 1 <= k and grid[dptr + 1] <= tk + tol:
                    dptr += 1
                st_i[1] = dptr
                started = grid[0] <= tk + tol
                u = (rcmd[dptr] if started else 0.0) + off
                if has_sat:
                    u = min(max(u, -sat), sat)
                if foh_delay and k + 1 < K1 and started:
                    j = fe_j[k]
                    s_end = smooth[j]
                    w = fe_w[k]
                    if w != 0.0:
                        s_end += w * (smooth[j + 1] - s_end)
                    w = fs_w[k]
                    if w != 0.0:
                        j = fs_j[k]
                        s0 = smooth[j]
                        u = s0 + w * (smooth[j + 1] - s0) + cmd_const[j] + off
                        if has_sat:
                            u = min(max(u, -sat), sat)
                    u_fin = s_end + cmd_const[dptr] + off
                    if has_sat:
                        u_fin = min(max(u_fin, -sat), sat)
                    ramp_u = u_fin - u
        # ---- the hub friction torque (_friction, no nonlinear forces)
        tau_f = 0.0
        if friction:
            if lock:
                ta = tb * u
                acc = 0.0
                for i in range(N):
                    acc += tz[i] * z[i]
                ta += acc
                if abs(ta) > f_s:
                    lock = False
                    d = 1.0 if ta > 0 else -1.0
                    st_i[4] += 1
                    tau_f = -f_k * d
                else:
                    tau_f = -ta
            else:
                tau_f = -f_k * d
                if abs(z[n]) < stick_v:
                    acc = 0.0
                    for i in range(N):
                        acc += tz[i] * z[i]
                    ta = acc + tb * u
                    if abs(ta) <= f_s:
                        lock = True
                        z[n] = 0.0
                        st_f[1] = z[0]
                        st_i[3] += 1
                        acc = 0.0
                        for i in range(N):
                            acc += tz[i] * z[i]
                        tau_f = -(acc + tb * u)
            st_i[0] = 1 if lock else 0
            st_f[0] = d
        # ---- the record
        jr = rec_at[k]
        if jr >= 0:
            ru[k] = u
            rf[k] = tau_f
            rstuck[k] = lock
            for i in range(N):
                RZ[jr, i] = z[i]
        if k + 1 == K1:
            return K1
        out[0] = u
        out[1] = ramp_u
        out[2] = tau_f
        if not std[k]:
            return k
        # ---- one exact step (_advance)
        for i in range(nv):
            v[i] = V[k, i]
        v[IU] = u
        v[IT] = 0.0 if lock else tau_f
        if mode == 2:
            r_u = u_end[k + 1] - u_open[k]
        else:
            r_u = ramp_u
        if lock:
            Phi, G0, G1u = Phi_l, G0_l, G1u_l
        else:
            Phi, G0, G1u = Phi_s, G0_s, G1u_s
        for i in range(N):
            acc = 0.0
            for j in range(N):
                acc += Phi[i, j] * z[j]
            acc2 = 0.0
            for j in range(nv):
                acc2 += G0[i, j] * v[j]
            znew[i] = acc + acc2
        if has_g1 and r_u != 0.0:
            for i in range(N):
                znew[i] += G1u[i] * r_u
        if lock:
            znew[0] = st_f[1]
            znew[n] = 0.0
            st_i[2] += 1
        elif friction and d * znew[n] < 0.0:
            return k                # the event inside this step: the caller locates it
        for i in range(N):
            z[i] = znew[i]
    return K1


@njit(cache=True, nogil=True)
def linear_response(Ad, g0, g1, u, du, x0, X):
    """X[k] = x_k of x_k+1 = Ad x_k + g0 u_k + g1 du_k from x_0 = x0 (``rigs.ist.simulate_linear``)."""
    ns = x0.shape[0]
    x = x0.copy()
    xn = np.empty(ns)
    for k in range(u.shape[0]):
        for i in range(ns):
            X[k, i] = x[i]
        for i in range(ns):
            acc = 0.0
            for j in range(ns):
                acc += Ad[i, j] * x[j]
            xn[i] = acc + g0[i] * u[k] + g1[i] * du[k]
        for i in range(ns):
            x[i] = xn[i]
