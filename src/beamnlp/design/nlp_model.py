"""The numpy side of the gain-design NLP: every nonlinear function with its exact gradient.

Decision vector x = the free gains (those not in ``gains.fixed``, see ``nlp.free_gains``);
G = embed(x) puts them into the full gain vector of the ``ClosedLoop``. Every function of
this module returns its value and d/dx and is cached by x, because IPOPT asks for f, g,
grad f and jac g at the same point one after another.

Eigenvalue constraint rows (per plant): the real parts of ALL closed-loop eigenvalues,
sorted descending. "Every Re lambda <= max_real" is invariant to the order of the
eigenvalues; the sorted vector is a continuous function of the gains even where eigenvalues
swap, coalesce or a complex pair turns into two real ones (that is why the Im < 0 member of
a pair keeps its row instead of being dropped: dropping it makes the vector jump when the
pair splits). A conjugate pair gives two identical rows; IPOPT turns every inequality into
g(x) - s = 0 with a slack s, so the Jacobian [J, -I] keeps full row rank anyway and only the
multipliers of the pair are non-unique. Where eigenvalues coincide, the single derivatives
do not exist but the derivative of their mean does (the trace of A on their invariant
subspace): each member of such a cluster gets the cluster's mean derivative.
"""
from __future__ import annotations

import numpy as np

from ..spectral import _kernels as K
from ..spectral._kernels import complex_spectrum
from ..spectral.eigen import Derivatives, derivatives, eigen, modal_second, sensitivity, third_derivatives
from .nlp_noise import NOISE_BANDWIDTH_RAD_S, POT, STRAIN, noise_gain


def estimator_mask(loop) -> np.ndarray:
    """Boolean mask of the estimator states of ``loop`` (the share rule's numerator)."""
    mask = np.zeros(loop.n_states, dtype=np.bool_)
    mask[loop.estimator_state_slice()] = True
    return mask


def _finite(H, infinite=None):
    """``np.nan_to_num(H)`` (with ``infinite`` for +-inf when given), without its cost when
    every entry is finite already (nearly always)."""
    H = np.asarray(H)
    if np.isfinite(H).all():
        return H
    if infinite is None:
        return np.nan_to_num(H)
    return np.nan_to_num(H, nan=0.0, posinf=infinite, neginf=infinite)


def _clusters(lam, tol=1e-6):
    """Groups of indices of (nearly) coincident eigenvalues (only groups of two or more)."""
    scale = np.maximum(1.0, np.abs(lam))
    close = np.abs(lam[:, None] - lam[None, :]) <= tol * np.maximum(scale[:, None], scale[None, :])
    if np.count_nonzero(close) == len(lam):          # the usual case: all distinct
        return []
    groups, used = [], np.zeros(len(lam), dtype=bool)
    for i in range(len(lam)):
        if used[i]:
            continue
        grp = np.flatnonzero(close[i] & ~used)
        used[grp] = True
        if len(grp) > 1:
            groups.append(grp)
    return groups


def _share_and_grad(spec, j, est_slice, dA, At=None):
    """Share s_j = sum_{i in est} |pi_ij| / sum_i |pi_ij| of eigenvalue j, pi_ij = w_ji v_ij
    (left row j of W = V^-1, right column j of V), and ds_j / dx (dA: (nx, N, N)).

    Eigenvector derivatives of a simple eigenvalue: dv_j = sum_{m != j} B_mj / (lam_j - lam_m) v_m,
    dw_j = sum_{m != j} B_jm / (lam_j - lam_m) w_m, B = W dA V; pi is invariant to the scaling
    of v_j (w_j scales inversely), so the normalisation terms cancel. ``At`` = W dA V when the
    caller has it (``modal_derivatives``)."""
    lam, V, W = spec.values, spec.right, spec.left
    pi = W[j] * V[:, j]
    a = np.abs(pi)
    mask = np.zeros(len(lam), dtype=bool)
    mask[est_slice] = True
    E, T = float(a[mask].sum()), float(a.sum())
    den = lam[j] - lam
    den[j] = 1.0
    if At is None:
        At = W[None] @ dA @ V[None]                        # (nx, N, N): W dA_k V
    c = At[:, :, j] / den[None, :]                         # B[m, j] = w_m dA v_j
    d = At[:, j, :] / den[None, :]                         # B[j, m] = w_j dA v_m
    c[:, j] = 0.0
    d[:, j] = 0.0
    dv = c @ V.T                                           # (nx, N): d v_ij
    dw = d @ W                                             # (nx, N): d w_ji
    dpi = dw * V[:, j][None, :] + W[j][None, :] * dv
    da = np.real(np.conj(pi)[None, :] * dpi) / np.maximum(a, 1e-300)[None, :]
    dE, dT = da[:, mask].sum(axis=1), da.sum(axis=1)
    return E / T, (dE * T - E * dT) / T ** 2


def _share_hessians(spec, js, est_slice, modal):
    """Exact Hessians (len(js), p, p) of the shares s_j, j in ``js``, of ``_share_and_grad``
    from the second derivatives of the right and left eigenvectors (second-order perturbation in the modal
    basis, the expansion ``spectral.eigen.third_derivatives`` uses; A is quadratic in the
    gains; ``modal`` = (At, Akl) of ``spectral.eigen.modal_derivatives`` over the free gains).

    v(x) = v_j + sum_{m != j} c_m(x) v_m and w(x) = w_j + sum_{m != j} e_m(x) w_m are smooth
    eigenvector families (their own-mode coefficient is held); the share is invariant to the
    scaling of either, so any such family gives its derivatives. With At_k = W dA_k V:
      c_k[m] = At_k[m, j] / (lam_j - lam_m),  e_k[m] = At_k[j, m] / (lam_j - lam_m),
      c_kl[m] = (At_kl[m, j] + (At_k c_l)[m] + (At_l c_k)[m] - lam_k c_l[m] - lam_l c_k[m]) / (lam_j - lam_m),
      e_kl[m] = (At_kl[j, m] + (e_l At_k)[m] + (e_k At_l)[m] - lam_k e_l[m] - lam_l e_k[m]) / (lam_j - lam_m),
    pi = w * v (elementwise), a = |pi|, s = E / T with E the sum of a over the estimator states.
    Every eigenvalue j is one slice of a leading axis (batched matrix products, no loop).
    """
    lam, V, W = spec.values, spec.right, spec.left
    At, Akl = modal
    N, p = len(lam), At.shape[0]
    js = np.asarray(js, dtype=int)
    J = len(js)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / (lam[js, None] - lam[None, :])                  # (J, N)
        inv[np.arange(J), js] = 0.0
        l1 = At[:, js, js].T                                        # (J, p)
        C = At[:, :, js].transpose(2, 0, 1) * inv[:, None, :]       # (J, p, N): c
        Ee = At[:, js, :].transpose(1, 0, 2) * inv[:, None, :]      # (J, p, N): e
        Ac = (C.reshape(J * p, N) @ At.transpose(0, 2, 1)).reshape(p, J, p, N).transpose(1, 0, 2, 3)
        eA = (Ee.reshape(J * p, N) @ At).reshape(p, J, p, N).transpose(1, 0, 2, 3)
        ckl = (Akl[:, :, :, js].transpose(3, 0, 1, 2) + Ac + Ac.transpose(0, 2, 1, 3)
               - l1[:, :, None, None] * C[:, None, :, :] - l1[:, None, :, None] * C[:, :, None, :]) * inv[:, None, None, :]
        ekl = (Akl[:, :, js, :].transpose(2, 0, 1, 3) + eA + eA.transpose(0, 2, 1, 3)
               - l1[:, :, None, None] * Ee[:, None, :, :] - l1[:, None, :, None] * Ee[:, :, None, :]) * inv[:, None, None, :]
        v, w = V[:, js].T, W[js]                                    # (J, N)
        dv, dw = C @ V.T, Ee @ W                                    # (J, p, N)
        d2v, d2w = ckl @ V.T, ekl @ W                               # (J, p, p, N)
        pi = w * v
        dpi = dw * v[:, None] + w[:, None] * dv
        d2pi = (d2w * v[:, None, None] + dw[:, :, None] * dv[:, None] + dw[:, None] * dv[:, :, None]
                + w[:, None, None] * d2v)
        a = np.maximum(np.abs(pi), 1e-300)
        re1 = np.real(np.conj(pi)[:, None] * dpi)                   # (J, p, N)
        da = re1 / a[:, None]
        a3 = a[:, None, None]
        d2a = (np.real(np.conj(dpi)[:, :, None] * dpi[:, None]) + np.real(np.conj(pi)[:, None, None] * d2pi)) / a3 \
            - re1[:, :, None] * re1[:, None] / a3 ** 3
    mask = np.zeros(N, dtype=bool)
    mask[est_slice] = True
    E, T = a[:, mask].sum(axis=1)[:, None, None], a.sum(axis=1)[:, None, None]
    dE, dT = da[:, :, mask].sum(axis=2), da.sum(axis=2)
    d2E, d2T = d2a[..., mask].sum(axis=3), d2a.sum(axis=3)
    H = d2E / T - (dE[:, :, None] * dT[:, None, :] + dT[:, :, None] * dE[:, None, :]) / T ** 2 - E * d2T / T ** 2 \
        + 2.0 * E * dT[:, :, None] * dT[:, None, :] / T ** 3
    return np.real(0.5 * (H + H.transpose(0, 2, 1)))


class NLPModel:
    """Values and exact x-gradients of the design functions, cached per point."""

    def __init__(self, problem, free, G_fixed, omega_n=NOISE_BANDWIDTH_RAD_S):
        self.problem = problem
        self.loops = problem.loops
        self.free = np.asarray(free, dtype=int)
        self.G_fixed = np.asarray(G_fixed, dtype=float)
        self.nx = len(self.free)
        self.omega_n = omega_n
        self.n_eig = sum(lp.n_states for lp in self.loops)
        self._key = None
        self._xobj = None
        self._cache = {}
        self._ref = {}
        #: False: rows sorted by real part at every point (no tracking; for comparison only)
        self.tracking = True
        #: "exact" (third eigenvalue derivatives) or "gauss-newton" Hessian of the PI
        self.pi_hessian = "exact"
        #: called with x at every Jacobian evaluation (IPOPT's accepted iterates)
        self.on_iterate = None
        self.evals = 0            # numbers of distinct points analysed (function evaluations)
        #: True: the second derivatives, the PI's gradient and Hessian and the shares' come from
        #: the compiled kernels (``spectral._kernels``); False: from the numpy forms (the
        #: reference, and the path wherever eigenvalues repeat)
        self.kernels = True
        #: False when the NLP runs with limited-memory Hessians: the kernels then skip them
        self.need_hessians = True
        self._pairs = {}
        self._est_mask = estimator_mask(self.loops[0])     # constant: the nominal plant's

    # ----------------------------------------------------------------- helpers
    def embed(self, x) -> np.ndarray:
        G = self.G_fixed.copy()
        G[self.free] = np.asarray(x, dtype=float).ravel()
        return G

    def _point(self, x):
        """Make x the current point (a new x clears the per-point cache); its full gain vector
        (read-only: it is the point's, shared by every quantity computed there)."""
        if x is self._xobj:             # the same array again (the families of one callback)
            return self._G
        xa = np.asarray(x, dtype=float).ravel()
        key = xa.tobytes()
        if key != self._key:
            self._key = key
            self._x = xa.copy()
            self._x.flags.writeable = False
            self._cache = {}
            self.evals += 1
            self._G = self.embed(xa)
            self._G.flags.writeable = False
        # only a read-only array that owns its data cannot change behind the cache's back
        self._xobj = x if (isinstance(x, np.ndarray) and x.base is None and not x.flags.writeable) else None
        return self._G

    def cached(self, x, key, compute):
        """compute() once per point x (cached with the point's other quantities)."""
        self._point(x)
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def _dA(self, lp, G):
        """dA/dG of loop lp at the current point (cached with the point)."""
        key = ("dA", id(lp))
        if key not in self._cache:
            self._cache[key] = lp.dA(G)
        return self._cache[key]

    def _At(self, p):
        """W dA V of plant p over ALL gains (the first half of ``_modal``), cached with the
        point: the eigenvalue, share and lowest-pair gradients all start from it."""
        key = ("At", p)
        if key not in self._cache:
            G, specs = self._spectra(self._x)
            W, V = specs[p].left, specs[p].right
            self._cache[key] = W[None] @ self._dA(self.loops[p], G) @ V[None]
        return self._cache[key]

    def _modal(self, p):
        """(At, Akl) = W dA V and W d2A V of plant p over ALL gains (``modal_derivatives``),
        cached with the point, for the second and third eigenvalue derivatives (Hessians only:
        Akl is (p, p, N, N), 3.9 MB at 20 modes)."""
        key = ("modal", p)
        if key not in self._cache:
            G, specs = self._spectra(self._x)
            lp = self.loops[p]
            self._cache[key] = (self._At(p), modal_second(specs[p], lp.n_gains, lp.d2A_pairs()))
        return self._cache[key]

    def _pair_data(self, p, free: bool):
        """(Ms, pk, pl) of plant p's nonzero d2A pairs, over all gains or (``free``) over the
        free gains (positions in x); constant, so kept for the model's life."""
        key = (p, free)
        if key not in self._pairs:
            pairs = self._free_pairs(p) if free else self.loops[p].d2A_pairs()
            self._pairs[key] = K.pair_arrays(pairs, self.loops[p].n_states)
        return self._pairs[key]

    def _free_pairs(self, p):
        """Plant p's nonzero d2A pairs between free gains, numbered by their positions in x."""
        pos = {int(k): i for i, k in enumerate(self.free)}
        return [(pos[k], pos[l], M) for k, l, M in self.loops[p].d2A_pairs() if k in pos and l in pos]

    def _use_kernels(self, p) -> bool:
        """The compiled path: on, and plant p's eigenvalues distinct with a finite basis."""
        if not self.kernels:
            return False
        spec = self._spectra(self._x)[1][p]
        return not spec.repeated and bool(np.all(np.isfinite(spec.left)))

    def _kern(self, p, free: bool = False):
        """(At, Mt, pk, pl) of plant p for the kernels (contiguous complex), cached with the point."""
        key = ("kern", p, free)
        if key not in self._cache:
            spec = self._spectra(self._x)[1][p]
            At = np.ascontiguousarray(self._At_free(p) if free else self._At(p), dtype=complex)
            Ms, pk, pl = self._pair_data(p, free)
            _, Vc, Wc = complex_spectrum(spec)
            Mt = K.modal_pairs(Wc, Vc, Ms)
            self._cache[key] = (At, Mt, pk, pl)
        return self._cache[key]

    def _At_free(self, p):
        """``_At`` restricted to the free gains."""
        key = ("At_free", p)
        if key not in self._cache:
            self._cache[key] = self._At(p)[self.free]
        return self._cache[key]

    def _modal_free(self, p):
        """``_modal`` restricted to the free gains: (At, Akl), Akl from the pairs of free gains
        only (none when G_sys is fixed: A is linear in the other gains)."""
        key = ("modal_free", p)
        if key not in self._cache:
            G, specs = self._spectra(self._x)
            self._cache[key] = (self._At_free(p), modal_second(specs[p], self.nx, self._free_pairs(p)))
        return self._cache[key]

    def _spectra(self, x):
        G = self._point(x)
        if "spec" not in self._cache:
            out = []
            for lp in self.loops:
                spec = eigen(lp.A(G))
                out.append(spec)
            self._cache["spec"] = out
        return G, self._cache["spec"]

    def spectrum_at(self, x, plant: int = 0):
        """The spectrum of plant ``plant`` at x without making x the current point: the
        current point's cache (and with it the tracked row order computed there) is left as it
        is, and the evaluation count does not change. For checks outside IPOPT's evaluations
        (the stall stop's estimator rule)."""
        x = np.asarray(x, dtype=float).ravel()
        if x.tobytes() == self._key and "spec" in self._cache:
            return self._cache["spec"][plant]
        return eigen(self.loops[plant].A(self.embed(x)))

    # ----------------------------------------------------------------- eigenvalues
    def eig_values(self, x):
        """The tracked rows' values only (a line-search trial point needs nothing more)."""
        G, specs = self._spectra(x)
        if "eig_v" not in self._cache:
            orders, vals = [], []
            for p, spec in enumerate(specs):
                order = self._track(p, spec.values)
                orders.append(order)
                vals.append(spec.values.real[order])
            self._cache["order"] = orders
            self._cache["eig_v"] = np.concatenate(vals)
        return self._cache["eig_v"]

    def eig_rows(self, x):
        """(values, jac): tracked real parts of all eigenvalues of every plant, d/dx."""
        vals = self.eig_values(x)
        G, specs = self._spectra(x)
        if "eig" in self._cache:
            return self._cache["eig"]
        jacs = []
        for p, (lp, spec, order) in enumerate(zip(self.loops, specs, self._cache["order"])):
            lam, W = spec.values, spec.left
            if np.all(np.isfinite(W)):
                d1 = np.diagonal(self._At_free(p), axis1=1, axis2=2).T.real.copy()   # (N, nx)
            else:
                d1 = np.full((len(lam), self.nx), np.nan)
            for grp in _clusters(lam):
                d1[grp] = np.mean(d1[grp], axis=0)
            rows = d1[order]
            if not np.all(np.isfinite(rows)):
                rows = self._fd_rows(lp, G)
            jacs.append(rows)
        res = (vals, np.vstack(jacs))
        self._cache["eig"] = res
        return res

    def _d2(self, p):
        """Exact second derivatives (N, p_all, p_all) of plant p's eigenvalues (complex)."""
        G, specs = self._spectra(self._x)
        key = ("d2", p)
        if key not in self._cache:
            lp = self.loops[p]
            if self._use_kernels(p):
                At, Mt, pk, pl = self._kern(p)
                d1 = np.diagonal(At, axis1=1, axis2=2).T.copy()
                self._cache[key] = Derivatives(specs[p], d1, K.second_all(complex_spectrum(specs[p])[0],
                                                                          At, Mt, pk, pl))
            else:
                self._cache[key] = derivatives(specs[p], self._dA(lp, G), lp.d2A_pairs(), modal=(self._At(p), None))
        return self._cache[key]

    def eig_hess(self, x):
        """(rows, nx, nx): exact Hessians of the tracked eigenvalue rows (0 where undefined)."""
        self.eig_rows(x)
        if "eig_h" in self._cache:
            return self._cache["eig_h"]
        out = []
        f = self.free
        for p, order in enumerate(self._cache["order"]):
            d2 = self._d2(p).d2.real[order][:, f][:, :, f]
            out.append(_finite(d2, infinite=0.0))
        H = np.concatenate(out)
        self._cache["eig_h"] = H
        return H

    def reset_tracking(self):
        """Forget the eigenvalue identities (at the start of every solver run), and the current
        point's cache: a run that starts where the last one ended must set its tracking
        reference, record its first iterate and choose its window slots anew."""
        self._key, self._xobj, self._cache = None, None, {}
        self._ref = {}
        self._low_slot = None
        self._win_slots = None

    def _track(self, p, lam):
        """Row order of the eigenvalues of plant p, matched to the reference point's.

        The reference is the last point where IPOPT asked for the Jacobian, i.e. its last
        accepted iterate (trial points of a line search only get values). Each eigenvalue
        keeps its row by a minimum-distance assignment to the reference eigenvalues, so a
        row is a smooth function of the gains even when two different eigenvalues' real
        parts cross (a plain sort makes a kink there, and exactly at the optimum several
        eigenvalues sit on max_real). Values depend only on (x, reference), so IPOPT's
        stored constraint values and multipliers keep meaning the same eigenvalues.
        """
        ref = self._ref.get(p)
        if ref is None or len(ref) != len(lam) or not self.tracking:
            return np.argsort(-lam.real, kind="stable")
        from scipy.optimize import linear_sum_assignment
        cost = np.abs(ref[:, None] - lam[None, :])
        _, order = linear_sum_assignment(cost)
        return order

    def commit(self, x):
        """Make x the tracking reference (called with every Jacobian evaluation)."""
        self.eig_rows(x)
        G, specs = self._spectra(x)
        for p, (spec, order) in enumerate(zip(specs, self._cache["order"])):
            self._ref[p] = spec.values[order]

    def eig_jac(self, x):
        J = self.eig_rows(x)[1]
        self.commit(x)
        if self.on_iterate is not None:
            self.on_iterate(np.array(x, dtype=float))
        return J

    def _fd_rows(self, lp, G, h=1e-7):
        """Fallback for a defective eigenvector basis: central differences of the sorted real parts
        (rows in descending order, like ``eig_rows``)."""
        cols = []
        for k in self.free:
            e = np.zeros_like(G)
            e[k] = h * max(1.0, abs(G[k]))
            rp = np.sort(np.linalg.eigvals(lp.A(G + e)).real)[::-1]
            rm = np.sort(np.linalg.eigvals(lp.A(G - e)).real)[::-1]
            cols.append((rp - rm) / (2 * e[k]))
        return np.array(cols).T

    def penalty_value(self, x, beta) -> float:
        """The value of ``penalty`` only (eigenvalues, no derivatives)."""
        e = np.maximum(self.eig_values(x) - beta, 0.0)
        return float(np.sum(e ** 2))

    def penalty(self, x, beta):
        """(P, dP/dx, d2P/dx2) of P = sum_i max(0, Re lambda_i - beta)^2 over every eigenvalue of
        every plant: a symmetric function of the eigenvalues, so blind to their order; C1 where
        pairs turn real. The Hessian is 2 sum_active (J_i J_i^T + e_i H_i)."""
        v, J = self.eig_rows(x)
        e = np.maximum(v - beta, 0.0)
        val = float(np.sum(e ** 2))
        grad = 2.0 * e @ J
        act = e > 0
        if np.any(act):
            Ha = self.eig_hess(x)[act]
            H = 2.0 * (J[act].T @ J[act] + np.einsum("i,ikl->kl", e[act], Ha))
        else:
            H = np.zeros((self.nx, self.nx))
        return val, grad, H

    def max_real(self, x) -> float:
        return float(np.max(self.eig_rows(x)[0]))

    # ----------------------------------------------------------------- PI
    def pi_value(self, x) -> float:
        """PI of the nominal plant only (first derivatives of the eigenvalues suffice)."""
        G, specs = self._spectra(x)
        if "pi" in self._cache:
            return self._cache["pi"][0]
        if "pi_v" not in self._cache and self.kernels and not specs[0].repeated:
            spec = specs[0]
            lam, Vc, Wc = complex_spectrum(spec)
            self._cache["pi_v"] = float(K.pi_value(G, lam, Vc, Wc, self._dA(self.loops[0], G),
                                                   np.ascontiguousarray(spec.distinct, dtype=np.int64)))
        if "pi_v" not in self._cache:
            lp = self.loops[0]
            der = derivatives(specs[0], self._dA(lp, G), second=False)
            self._cache["pi_v"] = sensitivity(G, specs[0], der, gradient=False).pi
        return self._cache["pi_v"]

    def pi(self, x):
        """(PI, dPI/dx) of the nominal (first) plant; NaN where eigenvalues coincide."""
        G, specs = self._spectra(x)
        if "pi" not in self._cache and self._use_kernels(0) and self.pi_hessian == "exact":
            # value, gradient and exact Hessian in one call (the Hessian is asked for at
            # nearly every point whose gradient is)
            spec = specs[0]
            _, g, H = self._pi_kernel(G, spec, self.need_hessians)
            # the value as the trial points get it (the same sums, bit for bit)
            v = self.pi_value(x)
            self._cache["pi"] = (float(v), g[self.free] if np.isfinite(v) else np.full(self.nx, np.nan))
            if self.need_hessians:
                self._cache["pi_h"] = _finite(H[np.ix_(self.free, self.free)]).reshape(1, self.nx, self.nx)
        if "pi" not in self._cache:
            spec = specs[0]
            der = self._d2(0)
            sens = sensitivity(G, spec, der, gradient=True)
            g = sens.grad[self.free] if sens.grad is not None else np.full(self.nx, np.nan)
            # the value as the trial points get it (``pi_value``), bit for bit
            self._cache["pi"] = (float(self.pi_value(x)), g)
            self._cache["pi_parts"] = (spec, der, sens)
        return self._cache["pi"]

    def _pi_kernel(self, G, spec, hessian):
        """``spectral._kernels.pi_parts`` at the current point (all gains)."""
        At, Mt, pk, pl = self._kern(0)
        return K.pi_parts(G, complex_spectrum(spec)[0], At, self._d2(0).d2, Mt, pk, pl,
                          np.ascontiguousarray(spec.distinct, dtype=np.int64), hessian)

    def pi_hess(self, x):
        """Hessian (1, nx, nx) of PI = sum S_ij^2: exact (third eigenvalue derivatives,
        ``spectral.eigen.sensitivity(..., d3=...)``) by default; with ``pi_hessian =
        "gauss-newton"`` the PSD part 2 sum_ij dS_ij/dx dS_ij/dx^T only (for comparison)."""
        G = self._point(x)
        self.pi(x)
        if "pi_h" not in self._cache and self.pi_hessian == "exact" and "pi_parts" not in self._cache:
            # the gradient came from the kernel without the Hessian (limited-memory NLP)
            H = self._pi_kernel(G, self._spectra(x)[1][0], True)[2]
            self._cache["pi_h"] = _finite(H[np.ix_(self.free, self.free)]).reshape(1, self.nx, self.nx)
        if "pi_h" not in self._cache and self.pi_hessian == "exact":
            spec, der, sens = self._cache["pi_parts"]
            lp = self.loops[0]
            d3 = third_derivatives(spec, self._dA(lp, G), lp.d2A_pairs(), spec.distinct, modal=self._modal(0))
            H = sensitivity(G, spec, der, gradient=True, d3=d3).hess[np.ix_(self.free, self.free)]
            self._cache["pi_h"] = _finite(H).reshape(1, self.nx, self.nx)
        if "pi_h" not in self._cache:
            spec, der, sens = self._cache["pi_parts"]
            idx = spec.distinct
            r = spec.values.real[idx]
            d = der.d1.real[idx].T
            D = der.d2.real[idx]
            term = np.einsum("i,jik->ijk", G, D) / r[None, :, None]
            term -= (G[:, None] * d / r[None, :] ** 2)[:, :, None] * d.T[None, :, :]
            ii = np.arange(len(G))
            term[ii, :, ii] += (d / r[None, :])
            Jf = term[:, :, self.free].reshape(-1, self.nx)
            H = 2.0 * Jf.T @ Jf
            self._cache["pi_h"] = _finite(H).reshape(1, self.nx, self.nx)
        return self._cache["pi_h"]

    def log_pi_hess(self, x):
        """Hessian of log PI from the PI's: H/PI - g g^T / PI^2."""
        v, g = self.pi(x)
        H = self.pi_hess(x)[0]
        return (H / v - np.outer(g, g) / v ** 2).reshape(1, self.nx, self.nx)

    # ----------------------------------------------------------------- estimator window
    def window_rows(self, x):
        """(values, jac): Re of the estimator eigenvalues of the nominal plant (docs/formats.md section 2).

        The estimator eigenvalues are chosen once per run, at its first point, by the rule of
        ``problem.estimator_eigenvalues`` (largest share in the estimator states, as the
        recheck); from then on they are the tracked eigenvalue rows of those slots (``_track``),
        so the rows are smooth functions of the gains (re-selecting at every point makes them
        jump where two eigenvalues exchange their estimator character). Rightmost first: row k
        gets the k-th sub-window of ``window_bounds``."""
        vals, jac = self.eig_rows(x)
        slots = self._est_slots(x)
        return vals[slots], jac[slots]

    def window_values(self, x):
        """The values of ``window_rows`` only (a line-search trial point needs nothing more): no
        eigenvector products, the same numbers."""
        return self.eig_values(x)[self._est_slots(x)]

    def _est_slots(self, x):
        from .problem import estimator_eigenvalues
        self.eig_values(x)
        if getattr(self, "_win_slots", None) is None:
            G, specs = self._spectra(x)
            order = list(self._cache["order"][0])
            est = estimator_eigenvalues(self.loops[0], specs[0])[0]
            est = sorted(est, key=lambda j: -specs[0].values[j].real)     # rightmost first
            self._win_slots = [order.index(j) for j in est]
        return self._win_slots

    def window_hess(self, x):
        return self.eig_hess(x)[self._est_slots(x)]

    def share_rows(self, x):
        """(values, jac): each estimator eigenvalue's share of its participation in the
        estimator states (docs/formats.md section 2 asks > 1/2), exact first derivatives from the
        eigenvector derivatives (``_share_and_grad``)."""
        G, specs = self._spectra(x)
        if "share" not in self._cache and self._use_kernels(0):
            # values, gradients and exact Hessians in one call
            spec = specs[0]
            slots = self._est_slots(x)
            order = self._cache["order"][0]
            js = np.array([int(order[sl]) for sl in slots], dtype=np.int64)
            At, Mt, pk, pl = self._kern(0, free=True)
            lam, Vc, Wc = complex_spectrum(spec)
            vals, grads, hess = K.shares(lam, Vc, Wc, At, Mt, pk, pl, js, self._est_mask, self.need_hessians)
            # the values as the trial points get them (bit for bit: the same sums in numpy)
            self._cache["share"] = (self.share_values(x), grads)
            if self.need_hessians:
                self._cache["share_h"] = _finite(hess)
        if "share" not in self._cache:
            slots = self._est_slots(x)
            order = self._cache["order"][0]
            lp = self.loops[0]
            At = self._At_free(0)
            vals, jac = [], []
            for sl in slots:
                v, g = _share_and_grad(specs[0], int(order[sl]), lp.estimator_state_slice(), None, At)
                vals.append(v)
                jac.append(g)
            self._cache["share"] = (np.array(vals), np.array(jac).reshape(len(vals), self.nx))
        return self._cache["share"]

    def share_values(self, x):
        """The values of ``share_rows`` only (trial points): the shares of the estimator
        eigenvalues from the eigenvectors alone, with the operations of ``_share_and_grad``."""
        G, specs = self._spectra(x)
        if "share" in self._cache:
            return self._cache["share"][0]
        if "share_v" not in self._cache:
            spec = specs[0]
            slots = self._est_slots(x)
            order = self._cache["order"][0]
            mask = self._est_mask
            vals = []
            for sl in slots:
                j = int(order[sl])
                a = np.abs(spec.left[j] * spec.right[:, j])
                vals.append(float(a[mask].sum()) / float(a.sum()))
            self._cache["share_v"] = np.array(vals)
        return self._cache["share_v"]

    def share_hess(self, x):
        """(n_est, nx, nx): exact Hessians of ``share_rows`` (``_share_hessians``).

        They used to be central differences of the exact gradients: 2 nx eigen-decompositions
        and 2 nx n_est eigenvector derivatives per Hessian, 9.1 s of a 12.8 s experimental
        design with the thesis's window and 35 s of an 80 s 20-mode one (profiled); the exact
        form is a few (nx, nx, N) products."""
        G, specs = self._spectra(x)
        self.share_rows(x)
        if "share_h" not in self._cache:
            lp = self.loops[0]
            modal = self._modal_free(0)
            order = self._cache["order"][0]
            js = [int(order[sl]) for sl in self._est_slots(x)]
            H = _share_hessians(specs[0], js, lp.estimator_state_slice(), modal)
            self._cache["share_h"] = _finite(H.reshape(len(js), self.nx, self.nx))
        return self._cache["share_h"]

    def share_hess_fd(self, x, h=1e-6):
        """Central differences of the exact share gradients (the eigenvalue nearest to each
        estimator eigenvalue at x is followed): the check of ``share_hess``."""
        G, specs = self._spectra(x)
        self.share_rows(x)
        lam0 = [specs[0].values[int(self._cache["order"][0][sl])] for sl in self._est_slots(x)]
        lp = self.loops[0]
        out = np.zeros((len(lam0), self.nx, self.nx))
        for k in range(self.nx):
            e = np.zeros(self.nx)
            e[k] = h * max(1.0, abs(x[k]))
            gs = []
            for sgn in (1.0, -1.0):
                Gk = self.embed(np.asarray(x, dtype=float) + sgn * e)
                spk = eigen(lp.A(Gk))
                dA = lp.dA(Gk)[self.free]
                gs.append([_share_and_grad(spk, int(np.argmin(np.abs(spk.values - l0))),
                                           lp.estimator_state_slice(), dA)[1] for l0 in lam0])
            out[:, :, k] = (np.array(gs[0]) - np.array(gs[1])) / (2 * e[k])
        return 0.5 * (out + out.transpose(0, 2, 1))

    @staticmethod
    def window_bounds(window, n):
        """The estimator window split into n equal sub-windows, highest first (as the reference
        iterator's): estimator poles cannot pass each other and merge into a complex pair (which
        then mixes with the plant modes and loses its estimator character)."""
        lo, hi = float(window[0]), float(window[1])
        edges = np.linspace(hi, lo, n + 1)
        # (two poles can still meet on a shared edge and leave the real axis as a pair, e.g.
        # -48.3 +- 21.4j from one small start; the recheck then fails the run. A gap of 0.5 1/s
        # between the sub-windows was tried and made IPOPT fail from the default starts)
        return [float(e) for e in edges[1:]], [float(e) for e in edges[:-1]]

    # ----------------------------------------------------------------- lowest pair
    def _low(self, x):
        """(tracked row slot, eigenvalue index, sign of Im) of the lowest-frequency pair.

        The pair is chosen once per run, at its first point: the non-estimator eigenvalue with
        the smallest Im > 0 of the nominal plant. From then on it is the eigenvalue that keeps
        that row in the tracking (``_track``), so that a pair sliding onto the real axis stays
        the constrained one (its |Im| goes to 0 and the row is violated) instead of the
        constraint jumping to the next pair."""
        from .problem import estimator_eigenvalues
        self.eig_values(x)
        G, specs = self._spectra(x)
        spec, order = specs[0], self._cache["order"][0]
        lam = spec.values[order]
        if getattr(self, "_low_slot", None) is None:
            est = set(estimator_eigenvalues(self.loops[0], spec)[0])
            cand = [i for i in range(len(lam)) if order[i] not in est and lam[i].imag > 1e-9]
            self._low_slot = min(cand, key=lambda i: lam[i].imag) if cand else 0
        i = self._low_slot
        j = int(order[i])
        return i, j, (1.0 if lam[i].imag >= 0 else -1.0)

    def imag_rows(self, x):
        """(value (1,), jac (1, nx)): |Im lambda| of the tracked lowest-frequency pair."""
        G, specs = self._spectra(x)
        if "imag" not in self._cache:
            _, j, sg = self._low(x)
            spec = specs[0]
            v = abs(spec.values[j].imag)
            d = sg * self._At_free(0)[:, j, j].imag
            self._cache["imag"] = (np.array([v]), np.asarray(d, dtype=float).reshape(1, self.nx))
        return self._cache["imag"]

    def imag_value(self, x):
        """The value of ``imag_rows`` only (trial points)."""
        G, specs = self._spectra(x)
        if "imag" in self._cache:
            return self._cache["imag"][0]
        _, j, _ = self._low(x)
        return np.array([abs(specs[0].values[j].imag)])

    def imag_hess(self, x):
        """(1, nx, nx): exact Hessian of ``imag_rows`` (second eigenvalue derivatives)."""
        _, j, sg = self._low(x)
        f = self.free
        H = sg * self._d2(0).d2.imag[j][f][:, f]
        return _finite(H).reshape(1, self.nx, self.nx)

    # ----------------------------------------------------------------- noise
    def noise_gains(self, x, channels=STRAIN, order: int = 1):
        """H2 gains from the noise on ``channels`` to V_a on every plant (one row per plant) and,
        with ``order`` 1 / 2, d/dx and d2/dx2 (``noise_gain``): (values,), (values, jac) or
        (values, jac, hess), cached per point and order (a trial point asks for values only)."""
        G = self._point(x)
        channels = tuple(channels)
        key = ("noise", channels, order)
        if key not in self._cache:
            outs = [noise_gain(lp, G, self.omega_n, gradient=order >= 1, hessian=order >= 2, channels=channels)
                    for lp in self.loops]
            outs = [o if order else (o,) for o in outs]
            res = [np.array([o[0] for o in outs])]
            if order >= 1:
                res.append(np.array([o[1][self.free] for o in outs]))
            if order >= 2:
                res.append(np.array([o[2][np.ix_(self.free, self.free)] for o in outs]))
            for k in range(order + 1):          # the lower orders are the same numbers
                self._cache.setdefault(("noise", channels, k), tuple(res[:k + 1]))
        return self._cache[key]

    def pot_noise_hess(self, x):
        """(plants, nx, nx): exact Hessians of ``pot_noise`` (``noise_gain(..., hessian=True)``)."""
        return _finite(self.noise_gains(x, POT, 2)[2])
