"""Prototype (not used by the package): the eigenpair formulation of the min-PI NLP in CasADi SX.

Measured and rejected in docs/nlp.md ("Formulations tried"). Variables: the free gains, a real
block-diagonalisation A(G) V = V D (D: 2x2 blocks for every complex pair and for pairs of real
eigenvalues, one 1x1 block when N is odd, so pairs may turn real and back), W = V^-1 as
variables (W V = I) and the gauge C_b V_b = I (C = W at the start). Per 2x2 block the
constraint "both eigenvalues have Re <= c" is smooth: tr(D_b - cI) <= 0, det(D_b - cI) >= 0.
The PI is written from the blocks (eigenvalue derivatives from W_b A_k V_b), so IPOPT gets
exact Hessians by algorithmic differentiation, with no Python in the loop.

Usage: python benchmarks/eigenpair_prototype.py     (about 15 s)
"""
import time

import casadi as ca
import numpy as np

from beamnlp.design.nlp import DEFAULT_GAIN_BOUND, _bounds, free_gains
from beamnlp.design.problem import problem_from_config


def blocks_from(A):
    lam, V = np.linalg.eig(A)
    N = len(lam)
    # real block-diagonal form: complex pairs -> [Re v, Im v]; reals paired by closeness
    comp = [i for i in range(N) if lam[i].imag > 1e-9]
    reals = sorted([i for i in range(N) if abs(lam[i].imag) <= 1e-9], key=lambda i: lam[i].real)
    Vr = []
    Db = []
    for i in comp:
        v = V[:, i]; s, w = lam[i].real, lam[i].imag
        Vr += [v.real, v.imag]
        # A [a b] = [a b] [[s, w], [-w, s]]
        Db.append(np.array([[s, w], [-w, s]]))
    # odd count: most negative real alone
    if len(reals) % 2 == 1:
        i = reals.pop(0)
        Vr.append(V[:, i].real); Db.append(np.array([[lam[i].real]]))
    for a, b in zip(reals[0::2], reals[1::2]):
        Vr += [V[:, a].real, V[:, b].real]
        Db.append(np.diag([lam[a].real, lam[b].real]))
    Vm = np.array(Vr).T
    sizes = [d.shape[0] for d in Db]
    Dm = np.zeros((N, N)); k = 0
    for d in Db:
        s = d.shape[0]; Dm[k:k+s, k:k+s] = d; k += s
    W = np.linalg.inv(Vm)
    return Vm, W, Dm, sizes

def build(problem, sizes, logpi=True):
    lp = problem.loop
    free, G0, _ = free_gains(problem)
    nx = len(free); N = lp.n_states
    x = ca.SX.sym("x", nx)
    G = [x[list(free).index(k)] if k in free else ca.SX(float(G0[k])) for k in range(len(G0))]
    def Amat(G):
        A = ca.SX(ca.DM(lp.A0))
        for j, k in enumerate(lp.i_bil):
            A = A + G[0] * G[int(k)] * ca.DM(lp.P[j])
        for j, k in enumerate(lp.i_lin):
            A = A + G[int(k)] * ca.DM(lp.E[j])
        return A
    A = Amat(G)
    dAl = []
    for k in free:
        M = ca.SX(N, N)
        if k == 0:
            for j, kk in enumerate(lp.i_bil): M = M + G[int(kk)] * ca.DM(lp.P[j])
        for j, kk in enumerate(lp.i_bil):
            if kk == k: M = M + G[0] * ca.DM(lp.P[j])
        for j, kk in enumerate(lp.i_lin):
            if kk == k: M = M + ca.DM(lp.E[j])
        dAl.append(M)
    V = ca.SX.sym("V", N, N); W = ca.SX.sym("W", N, N)
    dvars = []; Dm = ca.SX(N, N); k0 = 0; blk = []
    for s in sizes:
        d = ca.SX.sym(f"d{k0}", s, s); dvars.append(ca.vec(d)); Dm[k0:k0+s, k0:k0+s] = d; blk.append((k0, s, d)); k0 += s
    C = ca.SX.sym("C", N, N)   # gauge parameter: rows of W0
    g = [ca.vec(A @ V - V @ Dm), ca.vec(W @ V - ca.DM.eye(N))]
    lbg = [0.0]*(2*N*N); ubg = [0.0]*(2*N*N)
    for (k, s, d) in blk:
        g.append(ca.vec(C[k:k+s, :] @ V[:, k:k+s] - ca.DM.eye(s))); lbg += [0.0]*(s*s); ubg += [0.0]*(s*s)
    c = problem.max_real
    for (k, s, d) in blk:
        if s == 1:
            g.append(d[0, 0] - c); lbg.append(-np.inf); ubg.append(0.0)
        else:
            M = d - c * ca.DM.eye(2)
            g.append(M[0, 0] + M[1, 1]); lbg.append(-np.inf); ubg.append(0.0)
            g.append(M[0, 0]*M[1, 1] - M[0, 1]*M[1, 0]); lbg.append(0.0); ubg.append(np.inf)
    # PI
    PI = 0
    for (k, s, d) in blk:
        Wb = W[k:k+s, :]; Vb = V[:, k:k+s]
        if s == 1:
            for i, gi in enumerate(free):
                K = Wb @ dAl[i] @ Vb
                PI = PI + (G[gi] * K[0, 0] / d[0, 0])**2
            continue
        p_, q_, r_, s_ = d[0, 0], d[0, 1], d[1, 0], d[1, 1]
        tr = p_ + s_
        disc = ((p_ - s_)/2)**2 + q_*r_
        sq = ca.sqrt(ca.fmax(disc, 1e-30))
        lp_, lm_ = tr/2 + sq, tr/2 - sq
        comp = 0; real = 0
        for i, gi in enumerate(free):
            K = Wb @ dAl[i] @ Vb
            ktr = K[0, 0] + K[1, 1]
            comp = comp + (G[gi] * ktr / tr)**2
            dd = (p_ - s_)*(K[0, 0] - K[1, 1])/2 + K[0, 1]*r_ + q_*K[1, 0]
            real = real + (G[gi]*(ktr/2 + dd/(2*sq))/lp_)**2 + (G[gi]*(ktr/2 - dd/(2*sq))/lm_)**2
        PI = PI + ca.if_else(disc < 0, comp, real)
    X = ca.vertcat(x, ca.vec(V), ca.vec(W), *dvars)
    f = ca.log(PI) if logpi else PI
    lo, hi = _bounds(problem, DEFAULT_GAIN_BOUND)
    nv = X.numel() - nx
    lbx = np.concatenate([lo[free], -np.inf*np.ones(nv)]); ubx = np.concatenate([hi[free], np.inf*np.ones(nv)])
    return {"X": X, "f": f, "g": ca.vertcat(*g), "p": ca.vec(C), "lbg": np.array(lbg), "ubg": np.array(ubg),
            "lbx": lbx, "ubx": ubx, "free": free, "G0": G0, "PI": ca.Function("PI", [X], [PI])}

def main():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    p = problem_from_config(root / "configs" / "experimental.yaml")
    G_start = p.start_vector()
    lp = p.loop
    Vm, Wm, Dm, sizes = blocks_from(lp.A(G_start))
    t = time.perf_counter()
    B = build(p, sizes)
    t1 = time.perf_counter()
    S = ca.nlpsol("ep", "ipopt", {"x": B["X"], "f": B["f"], "g": B["g"], "p": B["p"]},
                  {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 500,
                   "ipopt.tol": 1e-8})
    t2 = time.perf_counter()
    print(f"experimental min PI, b = 2.5, eigenpair formulation: blocks {sizes}, "
          f"{B['X'].numel()} variables, {B['g'].numel()} constraints")
    print(f"  build: expressions {t1 - t:.3f} s, nlpsol (exact Hessian by AD) {t2 - t1:.3f} s")
    free = B["free"]
    dv, k = [], 0
    for s in sizes:
        dv.append(Dm[k:k + s, k:k + s].ravel(order="F"))
        k += s
    X0 = np.concatenate([G_start[free], Vm.ravel(order="F"), Wm.ravel(order="F"), *dv])
    t = time.perf_counter()
    sol = S(x0=X0, p=Wm.ravel(order="F"), lbx=B["lbx"], ubx=B["ubx"], lbg=B["lbg"], ubg=B["ubg"])
    dt = time.perf_counter() - t
    st = S.stats()
    Xs = np.array(sol["x"]).ravel()
    G = B["G0"].copy()
    G[free] = Xs[:len(free)]
    mr = np.max(np.linalg.eigvals(lp.A(G)).real)
    print(f"  solve: {dt:.3f} s, {st['return_status']}, {st['iter_count']} iterations, "
          f"PI {float(B['PI'](Xs)):.5g}, max Re (recomputed) {mr:.6f}")
    print(f"  of which Hessian evaluations {st['t_wall_nlp_hess_l']:.3f} s ({st['n_call_nlp_hess_l']} calls), "
          f"all function evaluations {sum(v for k, v in st.items() if k.startswith('t_wall_nlp')):.3f} s")


if __name__ == "__main__":
    main()
