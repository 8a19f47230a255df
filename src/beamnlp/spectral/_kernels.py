"""Compiled (numba) kernels of the eigenvalue derivatives the design NLP needs at every point.

The design NLP evaluates, at every IPOPT iterate, the second derivatives of every eigenvalue,
the exact Hessian of the sensitivity PI (third eigenvalue derivatives) and the exact
Hessians of the estimator eigenvalues' participation shares. At the thesis's sizes (11 to 45
states, 11 gains) these are many small complex array operations, and in numpy their cost
is mostly the per-call overhead of each operation. The kernels below compute the same
quantities with the formulas of ``spectral.eigen`` (second and third derivatives) and
``design.nlp_model._share_hessians`` (shares) as plain loops, in one call each.

Two of them also do less arithmetic than the numpy forms:

* ``pi_parts`` never forms the third derivatives d3[e, i, k, l] (p^3 numbers per
  eigenvalue): the PI Hessian needs only their contraction sum_i u_i d3[e, i, k, l] with
  u_i = a_ie / r_e, and by the linearity of the formula in the first gain index that is the
  same expression with the first-index quantities replaced by their u-weighted sums
  (derivation in ``pi_parts``), O(p N^2 + p^2 N) per eigenvalue instead of O(p^2 N^2 + p^3 N);
* the share kernel works on one estimator eigenvalue at a time, with no (p, p, N, N) array.

Second derivatives of A are given as the nonzero pairs (``pk[q]``, ``pl[q]``, ``Mt[q]`` =
W d2A/dG_k dG_l V), as ``ClosedLoop.d2A_pairs`` lists them (k <= l).

Numbers agree with the numpy forms to rounding (tests/test_kernels.py); the numpy forms stay
the reference. ``error_model="numpy"``: a division by a zero eigenvalue gap gives inf/nan as
in numpy (repeated eigenvalues are flagged by the caller), not an exception.
"""
from __future__ import annotations

import numpy as np
from numba import njit

#: LLVM may reassociate sums and fuse multiply-adds (vectorised reductions); no assumption
#: about NaN or inf (they still propagate: a repeated eigenvalue's NaN is the caller's signal)
FAST = {"reassoc", "contract"}


def complex_spectrum(spec):
    """(values, right, left) of a ``spectral.eigen.Spectrum`` as contiguous complex arrays, the
    kernels' types (an all-real spectrum comes from LAPACK as float arrays)."""
    return (np.ascontiguousarray(spec.values, dtype=complex), np.ascontiguousarray(spec.right, dtype=complex),
            np.ascontiguousarray(spec.left, dtype=complex))


def pair_arrays(pairs, N):
    """(Ms, pk, pl): the d2A pairs [(k, l, M), ...] (``ClosedLoop.d2A_pairs``) as the kernels'
    arrays, Ms (npairs, N, N) real and the gain indices pk, pl."""
    return (np.array([M for _, _, M in pairs], dtype=float).reshape(len(pairs), N, N),
            np.array([k for k, _, _ in pairs], dtype=np.int64),
            np.array([l for _, l, _ in pairs], dtype=np.int64))


@njit(cache=True, error_model="numpy", fastmath=FAST)
def modal_pairs(W, V, Ms):
    """Mt[q] = W Ms[q] V (complex) for a stack Ms (n, N, N) of real matrices: the d2A pairs'
    matrices, or dA itself (then the first derivatives of A in the eigenvector basis)."""
    n = Ms.shape[0]
    N = V.shape[0]
    out = np.empty((n, N, N), dtype=np.complex128)
    for q in range(n):
        out[q] = np.dot(np.dot(W, Ms[q].astype(np.complex128)), V)
    return out


@njit(cache=True, error_model="numpy", fastmath=FAST)
def second_all(lam, At, Mt, pk, pl):
    """d2[e, k, l] = d2 lambda_e / dG_k dG_l for every eigenvalue e (``spectral.eigen.derivatives``):
    (W A_kl V)[e, e] + sum_{m != e} (At_k[e, m] At_l[m, e] + At_l[e, m] At_k[m, e]) / (lambda_e - lambda_m)."""
    p, N = At.shape[0], At.shape[1]
    d2 = np.zeros((N, p, p), dtype=np.complex128)
    inv = np.empty(N, dtype=np.complex128)
    for e in range(N):
        for m in range(N):
            inv[m] = 0.0 if m == e else 1.0 / (lam[e] - lam[m])
        for k in range(p):
            for l in range(k, p):
                s = 0.0j
                for m in range(N):
                    s += (At[k, e, m] * At[l, m, e] + At[l, e, m] * At[k, m, e]) * inv[m]
                d2[e, k, l] = s
                d2[e, l, k] = s
        for q in range(Mt.shape[0]):
            k, l = pk[q], pl[q]
            d2[e, k, l] += Mt[q, e, e]
            if k != l:
                d2[e, l, k] += Mt[q, e, e]
    return d2


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _d3_contracted(e, u, lam, At, Mt, pk, pl):
    """T[k, l] = Re sum_i u_i d3 lambda_e / dG_i dG_k dG_l (the third derivatives of
    ``spectral.eigen.third_derivatives`` contracted over their first index with real u).

    With c_i = dv_e/dG_i (c_i[m] = At_i[m, e] / (lambda_e - lambda_m)), R_i = row e of At_i,
    B_ik = row e of A~_ik, v_kl = d2 v_e / dG_k dG_l,
        d3[i, k, l] = B_ik c_l + B_il c_k + B_kl c_i + R_i v_kl + R_k v_il + R_l v_ik,
    and every term is linear in the quantities of index i, so the u-weighted sum replaces them
    by Bu_k = sum_i u_i B_ik, c_u, R_u and v_ul = sum_i u_i v_il (v_ul needs A~_u = sum_i u_i
    A~_i); R_u v_kl = q . (col e of A~_kl + A~_k c_l + A~_l c_k - d_k c_l - d_l c_k) with
    q = R_u / (lambda_e - lambda), so v_kl itself is never formed."""
    p, N = At.shape[0], At.shape[1]
    inv = np.empty(N, dtype=np.complex128)
    for m in range(N):
        inv[m] = 0.0 if m == e else 1.0 / (lam[e] - lam[m])
    c = np.empty((p, N), dtype=np.complex128)
    d1 = np.empty(p, dtype=np.complex128)
    for k in range(p):
        d1[k] = At[k, e, e]
        for m in range(N):
            c[k, m] = At[k, m, e] * inv[m]
    Ru = np.zeros(N, dtype=np.complex128)
    cu = np.zeros(N, dtype=np.complex128)
    d1u = 0.0j
    Au = np.zeros((N, N), dtype=np.complex128)
    for i in range(p):
        ui = u[i]
        if ui == 0.0:
            continue
        d1u += ui * d1[i]
        for m in range(N):
            Ru[m] += ui * At[i, e, m]
            cu[m] += ui * c[i, m]
            for n in range(N):
                Au[m, n] += ui * At[i, m, n]
    q = Ru * inv
    # X = Bu + q A~ (rows), vu = v_u (rows); Bu and the column sums of the pairs directly
    X = np.zeros((p, N), dtype=np.complex128)
    BuCol = np.zeros((p, N), dtype=np.complex128)
    for t in range(Mt.shape[0]):
        k, l = pk[t], pl[t]
        for m in range(N):
            X[l, m] += u[k] * Mt[t, e, m]
            BuCol[l, m] += u[k] * Mt[t, m, e]
            if k != l:
                X[k, m] += u[l] * Mt[t, e, m]
                BuCol[k, m] += u[l] * Mt[t, m, e]
    vu = np.empty((p, N), dtype=np.complex128)
    qc = np.zeros(p, dtype=np.complex128)
    for k in range(p):
        for n in range(N):
            s = 0.0j
            for m in range(N):
                s += q[m] * At[k, m, n]
            X[k, n] += s
        for m in range(N):
            s1 = 0.0j
            s2 = 0.0j
            for n in range(N):
                s1 += Au[m, n] * c[k, n]
                s2 += At[k, m, n] * cu[n]
            vu[k, m] = (BuCol[k, m] + s1 + s2 - d1u * c[k, m] - d1[k] * cu[m]) * inv[m]
            qc[k] += q[m] * c[k, m]
    # Y[k, l] = X_k . c_l + R_k . vu_l - d_k (q . c_l); T = Re (Y + Y^T) + the pairs' own terms
    Y = np.empty((p, p), dtype=np.complex128)
    for k in range(p):
        for l in range(p):
            s = 0.0j
            for m in range(N):
                s += X[k, m] * c[l, m] + At[k, e, m] * vu[l, m]
            Y[k, l] = s - d1[k] * qc[l]
    T = np.empty((p, p))
    for k in range(p):
        for l in range(k, p):
            v = (Y[k, l] + Y[l, k]).real
            T[k, l] = v
            T[l, k] = v
    for t in range(Mt.shape[0]):          # B_kl . c_u + q . (column e of A~_kl)
        k, l = pk[t], pl[t]
        s = 0.0j
        for m in range(N):
            s += Mt[t, e, m] * cu[m] + q[m] * Mt[t, m, e]
        T[k, l] += s.real
        if k != l:
            T[l, k] += s.real
    return T


@njit(cache=True, error_model="numpy", fastmath=FAST)
def pi_parts(G, lam, At, d2, Mt, pk, pl, idx, hessian):
    """(PI, dPI/dG, d2PI/dG2) of the sensitivity PI (``spectral.eigen.sensitivity`` with its
    ``d3``), over all gains, for the eigenvalues ``idx`` (the distinct ones); the Hessian only
    when ``hessian`` (else zeros). ``d2`` is ``second_all``'s."""
    p = At.shape[0]
    J = idx.shape[0]
    r = np.empty(J)
    d = np.empty((p, J))
    D = np.empty((J, p, p))
    for j in range(J):
        e = idx[j]
        r[j] = lam[e].real
        for i in range(p):
            d[i, j] = At[i, e, e].real
            for k in range(p):
                D[j, i, k] = d2[e, i, k].real
    S = np.empty((p, J))
    pi = 0.0
    for i in range(p):
        for j in range(J):
            S[i, j] = G[i] * d[i, j] / r[j]
            pi += S[i, j] ** 2
    # term[i, j, k] = dS_ij / dG_k
    term = np.empty((p, J, p))
    for i in range(p):
        for j in range(J):
            for k in range(p):
                term[i, j, k] = G[i] * D[j, i, k] / r[j] - G[i] * d[i, j] / r[j] ** 2 * d[k, j]
            term[i, j, i] += d[i, j] / r[j]
    grad = np.zeros(p)
    for k in range(p):
        s = 0.0
        for i in range(p):
            for j in range(J):
                s += S[i, j] * term[i, j, k]
        grad[k] = 2.0 * s
    H = np.zeros((p, p))
    if not hessian:
        return pi, grad, H
    for k in range(p):
        for l in range(k, p):
            s = 0.0
            for i in range(p):
                for j in range(J):
                    s += term[i, j, k] * term[i, j, l]
            H[k, l] = s
    for k in range(p):
        for l in range(k):
            H[k, l] = H[l, k]
    # uk[i, j, k] = D_jik / r_j - d_ij d_kj / r_j^2
    for k in range(p):
        for l in range(p):
            s = 0.0
            for j in range(J):
                uk_kl = D[j, k, l] / r[j] - d[k, j] * d[l, j] / r[j] ** 2
                uk_lk = D[j, l, k] / r[j] - d[l, j] * d[k, j] / r[j] ** 2
                s += S[k, j] * uk_kl + S[l, j] * uk_lk
            H[k, l] += s
    u = np.empty(p)
    b = np.zeros(J)
    M = np.zeros((J, p))
    for j in range(J):
        for i in range(p):
            a = S[i, j] * G[i]
            u[i] = a / r[j]
            b[j] += a * d[i, j] / r[j] ** 2
            for k in range(p):
                M[j, k] += a * D[j, i, k] / r[j] ** 2
        H += _d3_contracted(idx[j], u, lam, At, Mt, pk, pl)
    for k in range(p):
        for l in range(p):
            s = 0.0
            for j in range(J):
                s += -M[j, k] * d[l, j] - M[j, l] * d[k, j] - b[j] * D[j, k, l] \
                    + 2.0 * d[k, j] * (b[j] / r[j]) * d[l, j]
            H[k, l] += s
    return pi, grad, 2.0 * H


@njit(cache=True, error_model="numpy", fastmath=FAST)
def shares(lam, V, W, At, Mt, pk, pl, js, mask, hessian):
    """(values, gradients, Hessians) of the estimator shares s_j = sum_{est} |pi_nj| / sum |pi_nj|,
    pi_nj = w_jn v_nj, for the eigenvalues ``js`` (``design.nlp_model._share_and_grad`` and
    ``_share_hessians``; ``At``, ``Mt``, ``pk``, ``pl`` over the free gains; ``mask`` the
    estimator states). Hessians (symmetrised) only when ``hessian``.

    The Hessians need the second derivatives of pi only in two weighted sums over the states,
    sum_n g_n d2pi_kl[n] with g_n = conj(pi_n) / |pi_n| over all states (T) or the estimator
    states (E); with d2v_kl = sum_m c_kl[m] v_m and d2w_kl = sum_m e_kl[m] w_m (the eigenvector
    expansion of ``_share_hessians``) these are sums over m of c_kl[m] z_v[m] and e_kl[m] z_w[m]
    with fixed z_v, z_w, and the A~_k c_l and e_l A~_k products inside c_kl, e_kl then reduce to
    (z A~_k) . c_l and e_l . (A~_k z): O(p N^2 + p^2 N) per eigenvalue, no (p, p, N) array."""
    p, N = At.shape[0], At.shape[1]
    nj = js.shape[0]
    vals = np.empty(nj)
    grads = np.zeros((nj, p))
    hess = np.zeros((nj, p, p))
    inv = np.empty(N, dtype=np.complex128)
    C = np.empty((p, N), dtype=np.complex128)
    Ee = np.empty((p, N), dtype=np.complex128)
    l1 = np.empty(p, dtype=np.complex128)
    dv = np.empty((p, N), dtype=np.complex128)
    dw = np.empty((p, N), dtype=np.complex128)
    dpi = np.empty((p, N), dtype=np.complex128)
    re1 = np.empty((p, N))
    a = np.empty(N)
    pi = np.empty(N, dtype=np.complex128)
    gam = np.empty(N, dtype=np.complex128)
    zeta = np.empty(N, dtype=np.complex128)
    xi = np.empty(N, dtype=np.complex128)
    zA = np.empty((p, N), dtype=np.complex128)
    Ax = np.empty((p, N), dtype=np.complex128)
    zc = np.empty(p, dtype=np.complex128)
    xe = np.empty(p, dtype=np.complex128)
    d2 = np.empty((2, p, p))
    for t in range(nj):
        j = js[t]
        for m in range(N):
            inv[m] = 0.0 if m == j else 1.0 / (lam[j] - lam[m])
        for k in range(p):
            l1[k] = At[k, j, j]
            for m in range(N):
                C[k, m] = At[k, m, j] * inv[m]
                Ee[k, m] = At[k, j, m] * inv[m]
        for k in range(p):
            for n in range(N):
                s1 = 0.0j
                s2 = 0.0j
                for m in range(N):
                    s1 += C[k, m] * V[n, m]
                    s2 += Ee[k, m] * W[m, n]
                dv[k, n] = s1
                dw[k, n] = s2
        E = 0.0
        T = 0.0
        for n in range(N):
            pi[n] = W[j, n] * V[n, j]
            a[n] = max(abs(pi[n]), 1e-300)
            T += a[n]
            if mask[n]:
                E += a[n]
        vals[t] = E / T
        dE = np.zeros(p)
        dT = np.zeros(p)
        for k in range(p):
            for n in range(N):
                dpi[k, n] = dw[k, n] * V[n, j] + W[j, n] * dv[k, n]
                re1[k, n] = (np.conj(pi[n]) * dpi[k, n]).real
                da = re1[k, n] / a[n]
                dT[k] += da
                if mask[n]:
                    dE[k] += da
            grads[t, k] = (dE[k] * T - E * dT[k]) / T ** 2
        if not hessian:
            continue
        for variant in range(2):                      # 0: all states (T), 1: estimator states (E)
            for n in range(N):
                sel = variant == 0 or mask[n]
                gam[n] = np.conj(pi[n]) / a[n] if sel else 0.0j
            for m in range(N):                        # z_v, z_w, times 1/(lambda_j - lambda_m)
                s1 = 0.0j
                s2 = 0.0j
                for n in range(N):
                    s1 += V[n, m] * gam[n] * W[j, n]
                    s2 += W[m, n] * gam[n] * V[n, j]
                zeta[m] = s1 * inv[m]
                xi[m] = s2 * inv[m]
            for k in range(p):
                s3 = 0.0j
                s4 = 0.0j
                for n in range(N):
                    s1 = 0.0j
                    s2 = 0.0j
                    for m in range(N):
                        s1 += zeta[m] * At[k, m, n]
                        s2 += At[k, n, m] * xi[m]
                    zA[k, n] = s1
                    Ax[k, n] = s2
                    s3 += zeta[n] * C[k, n]
                    s4 += xi[n] * Ee[k, n]
                zc[k] = s3
                xe[k] = s4
            for k in range(p):
                for l in range(k, p):
                    s = 0.0j
                    r = 0.0
                    for n in range(N):
                        s += (zA[k, n] * C[l, n] + zA[l, n] * C[k, n] + Ee[l, n] * Ax[k, n]
                              + Ee[k, n] * Ax[l, n]
                              + gam[n] * (dw[k, n] * dv[l, n] + dw[l, n] * dv[k, n]))
                        if variant == 0 or mask[n]:
                            r += (np.conj(dpi[k, n]) * dpi[l, n]).real / a[n] \
                                - re1[k, n] * re1[l, n] / a[n] ** 3
                    s -= l1[k] * (zc[l] + xe[l]) + l1[l] * (zc[k] + xe[k])
                    h = r + s.real
                    d2[variant, k, l] = h
                    d2[variant, l, k] = h
            for q in range(Mt.shape[0]):              # the second derivatives of A
                k, l = pk[q], pl[q]
                s = 0.0j
                for m in range(N):
                    s += zeta[m] * Mt[q, m, j] + xi[m] * Mt[q, j, m]
                d2[variant, k, l] += s.real
                if k != l:
                    d2[variant, l, k] += s.real
        for k in range(p):
            for l in range(p):
                hess[t, k, l] = d2[1, k, l] / T - (dE[k] * dT[l] + dT[k] * dE[l]) / T ** 2 \
                    - E * d2[0, k, l] / T ** 2 + 2.0 * E * dT[k] * dT[l] / T ** 3
    return vals, grads, hess


@njit(cache=True, error_model="numpy", fastmath=FAST)
def repeated_pairs(lam, V, W, tol):
    """Index pairs (i, m), i < m, of (nearly) coincident eigenvalues, as ``spectral.eigen.eigen``
    finds them: relative gap below ``tol``, or below 1e-4 when the eigenvector basis is
    ill-conditioned (kappa_1(V) = ||V||_1 ||W||_1 > 1e12, or W not finite). Sorted."""
    N = lam.shape[0]
    finite = True
    cv = 0.0
    cw = 0.0
    for j in range(N):
        sv = 0.0
        sw = 0.0
        for i in range(N):
            sv += abs(V[i, j])
            sw += abs(W[i, j])
            if not np.isfinite(W[i, j].real) or not np.isfinite(W[i, j].imag):
                finite = False
        cv = max(cv, sv)
        cw = max(cw, sw)
    lim = tol
    if not finite or cv * cw > 1e12:
        lim = max(tol, 1e-4)
    out = np.empty((N * (N - 1) // 2, 2), dtype=np.int64)
    n = 0
    for i in range(N):
        si = max(1.0, abs(lam[i]))
        for m in range(i + 1, N):
            g = abs(lam[i] - lam[m]) / max(si, max(1.0, abs(lam[m])))
            if g < lim:
                out[n, 0] = i
                out[n, 1] = m
                n += 1
    return out[:n]


@njit(cache=True, error_model="numpy", fastmath=FAST)
def pi_value(G, lam, V, W, dA, idx):
    """The sensitivity PI alone (a line-search trial point): sum_ij (G_i d_ij / r_j)^2 with
    d_ij = Re (W dA_i V)[j, j] over the eigenvalues ``idx``, without the full W dA V."""
    p, N = dA.shape[0], dA.shape[1]
    pi = 0.0
    for t in range(idx.shape[0]):
        e = idx[t]
        r = lam[e].real
        for i in range(p):
            s = 0.0j
            for m in range(N):
                wm = W[e, m]
                acc = 0.0j
                for n in range(N):
                    acc += dA[i, m, n] * V[n, e]
                s += wm * acc
            pi += (G[i] * s.real / r) ** 2
    return pi
