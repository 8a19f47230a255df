"""The reference solver: the thesis's Junkins–Bodden marching-epsilon iterator (seed Ch. 4).

This is the algorithm as published, the baseline every other solver is measured against; the
choices the seed leaves open are fixed here and in docs/reference_solver.md.

Constraint rows (units: 1/s for real parts, rad/s for imaginary parts), on every plant:

* ``real``: Re(lambda_j) <= -b for every distinct eigenvalue j (a conjugate pair counts once)
  that is not an estimator eigenvalue, -b = ``problem.max_real`` (eq. 4.1);
* ``est``: the estimator eigenvalues (largest normalised participation in the estimator
  states) stay in the estimator window -- the problem's ``estimator_window`` or the solver's
  (default -60 ... -30) -- split into one sub-window per estimator so that two estimator poles
  cannot meet (where the derivatives would not exist);
* ``imag``: the imaginary part of the lowest-frequency non-estimator pair: with the problem's
  ``min_imag_lowest`` the floor Im >= min_imag_lowest (counted only when violated); without it
  held at its value at the start (an equality row in every correction, met within 2 %), the
  thesis's guard against bifurcation;
* ``share``: with an estimator window, each estimator eigenvalue's share of participation in
  the estimator states stays >= 0.51 (the docs/formats.md section 2 rule; ``share_rows``);
* ``pairim``: every other pair keeps Im >= 0.1 x its Im where it was first seen (tracked by
  matching eigenvalues from step to step); a correction that changes the number of complex
  pairs is refused. These two keep pairs off the real axis, the failure the thesis's imaginary
  constraint is for (an implementation guard: not counted as a thesis constraint);
* ``stiff``: B1 G_sys G_th G_pot >= min_stiffness (lb in / rad) when the problem asks for it.

Only violated rows count (residual 0 when satisfied, eq. 4.7), except the held ``imag`` row.

Stage one (meet the constraints). The marching family Y(eps) = eps Y_D + (1 - eps) Y(G0)
(eq. 4.9) is followed re-based at the current point: going from eps to eps' = eps + h asks
every violated row to move the fraction f = (eps' - eps)/(1 - eps) of its remaining distance to
its bound (exactly eq. 4.9 when the previous level was met). A level is met by repeated
minimum weighted-norm corrections (eq. 4.14)

    dG = W^-1 Q^T (Q W^-1 Q^T)^-1 dY,      Q rows = d Re(lambda)/dG (d Im, d stiffness),

on the rows violated at the current iterate (eigenvalues matched to the level's start by a
minimum-distance assignment, so each keeps its own intermediate target), computed as
W^-1/2 pinv(Q W^-1/2) dY (eq. 4.14 whenever Q has full row rank). Step rule: a level met within
``easy_corrections`` (2) corrections doubles h; a level that fails (violation more than 3x its
start and above the point's whole violation, a correction longer than 2 (1 + ||G||), a trial
point with repeated eigenvalues, non-finite gains, a bifurcation, or not met in 20 corrections)
is discarded and h is halved. h below 1e-4: "stalled" (status infeasible when the evidence of
``nlp.infeasibility_evidence`` -- the best max Re(lambda) from >= 10 starts above max_real --
holds, else not_converged; "diverged", status not_converged, when the gains ran away). From small gains this gives the approximate
minimum-gain-norm solution; from a given start, the local solution near it.

Stage two (``objective: sensitivity``; eq. 4.16). Q is augmented with the gradient of the
normalised sensitivity PI (``sensitivity().grad``) and the targets with a marching PI target
PI (1 - s); the eigenvalue rows within ``active_tol`` (0.2 1/s) of their bound, the violated
rows and the held imag row are held at their bounds ("hard" constraints). After the step up to
``restore_iter`` (10) constraint-only corrections bring back any row that moved out. The step is
accepted when all constraints hold and the PI decreased; s doubles after an easy step (achieved
>= 75 % of the asked decrease), halves after a failed one. The stage stops -- "when the
algorithm can no longer iterate" -- when s falls below ``pi_step_min`` (1e-3) or when
``pi_patience`` (5) accepted steps in a row each lowered the PI by less than ``pi_rtol`` (1e-4,
relative): status ``optimal`` -- but only when the last refusal was "PI did not decrease"; a
stop on constraints that could not be restored certifies nothing and is ``feasible``; the
iteration cap gives ``feasible``. Within a stage-one level, rows once violated stay in the
corrections (``sticky_rows``); a correction or step that leaves an estimator eigenvalue with at
most half of its participation in the estimator states is refused (the window rule). If the free gains are not
more than the constraints + 1 (constraints = distinct eigenvalues + imag + stiffness rows: the
Ch. 8 partial structure has 7 gains and 6), the PI row cannot be added (G_sys is redundant, so
Q has a null direction and the augmented system has no freedom left): the stage-one solution
is returned as ``feasible`` with that reason.

Statuses are rechecked independently by ``make_result``: ``optimal`` (stage two's "PI did not
decrease", or stage one's "constraints met" for min gain norm) also needs the independent KKT
test of ``kkt.kkt_check``, since neither stop is a KKT test; without it the point is ``feasible``. A failed solve is a result, never a crash.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, fields

import numpy as np

from ..spectral import _kernels as K
from ..spectral._kernels import complex_spectrum
from ..spectral.eigen import Derivatives, derivatives, eigen, sensitivity
from .nlp_model import _share_and_grad, estimator_mask
from .problem import DesignProblem, DesignResult, Stage, estimator_eigenvalues, make_result

log = logging.getLogger(__name__)

#: the share rows' bound (``Options.share_rows``): > 1/2 with a margin, as IPOPT's ``nlp.SHARE_MIN``
SHARE_MIN = 0.51
#: default estimator window when the problem gives none (the thesis's poles sit at -37 ... -50)
DEFAULT_WINDOW = (-60.0, -30.0)


@dataclass
class Options:
    """Settings of the iterator (``solver_options`` of the design config, or keywords)."""

    #: maximum linearised steps (accepted + rejected) in stage one
    max_iter: int = 1000
    #: first epsilon increment h, its bounds; a step below ``eps_step_min`` means "stalled"
    eps_step: float = 0.1
    eps_step_min: float = 1e-4
    eps_step_max: float = 1.0
    #: an accepted step with achieved/predicted decrease >= this doubles the step (stage two)
    grow_ratio: float = 0.75
    #: corrections allowed per epsilon level; a level met within ``easy_corrections`` doubles h
    inner_iter: int = 20
    #: a level fails at once when a correction leaves its violation above this multiple of
    #: the level's starting violation and above the accepted point's whole violation (a row
    #: may become violated on the way, so a small rise is allowed)
    growth_limit: float = 3.0
    #: ... and above this absolute violation (1/s)
    growth_floor: float = 0.05
    easy_corrections: int = 2
    #: an intermediate level counts as met when its violation fell below this fraction
    level_tol: float = 0.05
    #: targets sit this far inside their bounds (1/s), so the final point meets them exactly
    margin: float = 1e-4
    #: band factor kappa of the imaginary-part guard on the lowest-frequency pair:
    #: omega_ref / kappa <= Im(lambda_low) <= kappa omega_ref, omega_ref its value at the start;
    #: a value <= 1 switches the guard off
    imag_band: float = 4.0
    #: the guard's mode: ``hold`` (default) puts the row in every correction, aimed at omega_ref
    #: (feasible within the relative ``imag_tol``); ``band`` counts it only when it leaves
    #: [omega_ref / imag_band, imag_band omega_ref]; ``off``
    imag_mode: str = "hold"
    imag_tol: float = 0.02
    #: estimator window (lo, hi) in 1/s when the problem has none; None uses DEFAULT_WINDOW
    estimator_window: tuple | None = None
    #: weights W of the correction norm dG^T W dG, by gain name (default 1)
    weights: dict | None = None
    #: relative singular-value cut-off of the pseudo-inverse in eq. 4.14. None: 1e-12 (eq. 4.14
    #: itself), or 1e-6 when the problem has ``min_stiffness``, whose row is nearly parallel to
    #: the hub eigenvalue's on the example system (the cut merges them instead of a huge step)
    rcond: float | None = None
    #: reject a correction longer than this times (1 + ||G||_2)
    max_rel_step: float = 2.0
    #: gains beyond this norm mean the iteration diverged
    diverge_norm: float = 1e6
    #: stage two: first PI-target fraction s, its bounds, the stopping rule
    pi_step: float = 0.1
    pi_step_min: float = 1e-3
    pi_step_max: float = 0.5
    pi_rtol: float = 1e-4
    pi_patience: int = 5
    max_iter_pi: int = 400
    restore_iter: int = 10
    #: an eigenvalue row within this distance (1/s) of its bound is held in stage two
    active_tol: float = 0.2
    #: reject a correction that changes the number of complex pairs (a pair falling onto the
    #: real axis and splitting there: the bifurcation the thesis's Ch. 4 guards against)
    forbid_bifurcation: bool = True
    #: every other non-estimator pair keeps Im >= pair_floor times its Im where it was first
    #: seen (tracked by matching), counted only when violated, so that no pair is driven onto
    #: the real axis; 0 switches it off
    pair_floor: float = 0.1
    #: within one epsilon level, a row once violated stays in the corrections (aimed at its
    #: bound) so that rows on their bounds do not take turns being violated
    sticky_rows: bool = True
    #: with an estimator window, one row per estimator eigenvalue: its share of participation in
    #: the estimator states >= ``SHARE_MIN`` (the window rule of docs/formats.md section 2, as IPOPT's
    #: share rows), counted only when violated; without it the iterator can only refuse steps
    #: that break the rule, and stalls where the path rides share 1/2 (the Ch. 8 partial structure)
    share_rows: bool = True
    #: split the estimator window into one sub-window per estimator (see ``_subwindows``)
    estimator_split: bool = True
    #: spread equal estimator gains of the start (x 1, 1.125, 1.25 ..) when the start has repeated
    #: eigenvalues (there the derivatives do not exist)
    spread_start: bool = True
    #: a stall claims ``infeasible`` with the evidence of ``nlp.infeasibility_evidence`` (10 NLP
    #: runs); off: ``not_converged`` at once (a multistart gathers the evidence once for all starts)
    infeasibility_evidence: bool = True
    #: progress lines on stderr
    verbose: bool = False

    @classmethod
    def build(cls, problem: DesignProblem, options: dict):
        """Options from the config's ``solver_options`` and the keywords of ``solve``.

        ``solver_options`` is shared by every solver: a ``reference:`` sub-mapping is used
        when present, else the top-level keys that name fields here; the others belong to
        other solvers and are returned as ignored. Keywords must all be fields.
        Returns (options, ignored key names).
        """
        known = {f.name for f in fields(cls)}
        so = dict(problem.solver_options or {})
        if isinstance(so.get("reference"), dict):
            mine, ignored = dict(so["reference"]), sorted(k for k in so if k != "reference")
        else:
            mine = {k: v for k, v in so.items() if k in known}
            ignored = sorted(k for k in so if k not in known)
        unknown = sorted((set(mine) | set(options)) - known)
        if unknown:
            raise ValueError(f"unknown reference solver option(s): {', '.join(unknown)}")
        mine.update(options)
        o = cls(**mine)
        if o.rcond is None:
            o.rcond = 1e-6 if problem.min_stiffness is not None else 1e-12
        if o.imag_mode not in ("hold", "band", "floor", "off"):
            raise ValueError(f"imag_mode must be hold | band | floor | off, not {o.imag_mode!r}")
        return o, ignored


# ---------------------------------------------------------------------- linear algebra
def min_norm_correction(Q, dY, weights=None, rcond: float = 1e-12) -> np.ndarray:
    """Minimum weighted-norm dG solving Q dG = dY (eq. 4.14): W^-1 Q^T (Q W^-1 Q^T)^-1 dY.

    ``weights`` is the diagonal of W (default all 1). Computed through the pseudo-inverse of
    Q W^-1/2, so that a rank-deficient Q gives the least-squares minimum-norm correction
    instead of an exception.
    """
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    dY = np.asarray(dY, dtype=float)
    w = np.ones(Q.shape[1]) if weights is None else np.asarray(weights, dtype=float)
    s = 1.0 / np.sqrt(w)
    return s * (np.linalg.pinv(Q * s[None, :], rcond=rcond) @ dY)


def next_step(h: float, accepted: bool, ratio: float, opts: Options) -> float:
    """The adaptive rule of the stage-two PI step (stage one's epsilon step follows the same
    double/keep/halve pattern, with "easy" meaning few corrections).

    Accepted with achieved/predicted >= ``grow_ratio``: double (capped by the caller); accepted
    otherwise: keep; rejected: halve.
    """
    if not accepted:
        return 0.5 * h
    if ratio >= opts.grow_ratio:
        return 2.0 * h
    return h


# ---------------------------------------------------------------------- points and rows
@dataclass
class Rows:
    """Constraint rows at one gain point: value y, bounds [lo, hi], gradient (rows x gains)."""

    kind: list
    y: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    grad: np.ndarray
    #: the eigenvalue of each row (NaN for the imag and stiffness rows), for matching
    lam: np.ndarray
    #: held rows (the imag guard in ``hold`` mode) are in every correction, aimed at this value;
    #: NaN for the others (which count only when violated)
    center: np.ndarray = None

    @property
    def held(self) -> np.ndarray:
        return np.isfinite(self.center) if self.center is not None else np.zeros(len(self.y), bool)

    def aim(self, margin, lo, hi) -> np.ndarray:
        """Targets of a correction: the violated (or nearest) bound, or the held value."""
        t = self.bound_target(margin, lo, hi)
        return np.where(self.held, self.center, t) if self.center is not None else t

    def violation(self, lo=None, hi=None) -> np.ndarray:
        lo = self.lo if lo is None else lo
        hi = self.hi if hi is None else hi
        return np.maximum(0.0, self.y - hi) + np.maximum(0.0, lo - self.y)

    def bound_target(self, margin: float = 0.0, lo=None, hi=None) -> np.ndarray:
        """The bound each row is pushed to (the one it violates or is nearest to), moved
        ``margin`` inside so that a converged step meets the bound itself."""
        lo = self.lo if lo is None else lo
        hi = self.hi if hi is None else hi
        up = np.abs(self.y - hi) <= np.abs(self.y - lo)
        return np.where(self.y > hi, hi - margin, np.where(self.y < lo, lo + margin,
                                                           np.where(up, hi - margin, lo + margin)))


@dataclass
class _Row:
    """One constraint row while a point's rows are gathered (``_stack`` makes them ``Rows``)."""

    kind: str
    y: float
    lo: float
    hi: float
    grad: np.ndarray
    #: the eigenvalue the row follows (NaN for the share, imag and stiffness rows)
    lam: complex = np.nan
    #: the value a held row is aimed at (NaN: the row counts only when violated)
    center: float = np.nan


def _stack(rows: list) -> Rows:
    """The rows as arrays, in their order."""
    return Rows([r.kind for r in rows], np.array([r.y for r in rows]),
                np.array([r.lo for r in rows]), np.array([r.hi for r in rows]),
                np.array([r.grad for r in rows]), np.array([r.lam for r in rows], dtype=complex),
                np.array([r.center for r in rows], dtype=float))


@dataclass
class Point:
    G: np.ndarray
    rows: Rows | None
    V: float
    pi: float
    pi_grad: np.ndarray | None
    ok: bool
    why: str = ""
    #: smallest share of an estimator eigenvalue in the estimator states (nominal plant); the
    #: window rule of docs/formats.md section 2 asks each to have more than half
    est_share: float = 1.0

    @classmethod
    def failed(cls, G, why: str) -> "Point":
        """A point where the rows could not be formed (infinite violation, no PI)."""
        return cls(G, None, np.inf, np.nan, None, False, why)


def estimator_indices(loop, spec) -> list:
    """Distinct-eigenvalue indices of the estimator eigenvalues.

    Participation of state k in eigenvalue j: p_kj = |left_jk right_kj|, normalised over k for
    each eigenvalue (so the shares of one eigenvalue sum to 1). The estimator eigenvalues are
    the ``n_est`` distinct eigenvalues with the largest share in the estimator states (the docs/formats.md
    section 2 rule asks for more than half; on the thesis's designs the shares are near 1).
    Normalising matters: unnormalised, a strongly non-normal plant pole can out-weigh the
    estimator pole in an estimator state.
    """
    return estimator_eigenvalues(loop, spec)[0]


class _Evaluator:
    """Spectra, constraint rows, PI and its gradient at a gain vector."""

    def __init__(self, problem: DesignProblem, opts: Options):
        self.p = problem
        self.o = opts
        win = problem.estimator_window or opts.estimator_window or DEFAULT_WINDOW
        self.window = (float(win[0]), float(win[1]))
        self.omega_ref = None
        self.nfev = 0
        self._kpairs = {}          # plant index -> (Ms, pk, pl) of its d2A pairs, for the kernels

    def _subwindows(self, n):
        """The window, split into n equal sub-windows (highest first) when ``estimator_split``:
        the k-th estimator eigenvalue from the right stays in the k-th, so that estimator
        poles cannot collide (where their derivatives would not exist)."""
        lo, hi = self.window
        if not self.o.estimator_split or n <= 1:
            return [(lo, hi)] * n
        edges = np.linspace(hi, lo, n + 1)
        return [(float(edges[k + 1]), float(edges[k])) for k in range(n)]

    def _low_pair(self, spec, est):
        lam = spec.values
        cand = [j for j in spec.distinct if j not in est and lam[j].imag > 1e-9]
        if not cand:
            return None
        return min(cand, key=lambda j: lam[j].imag)

    def point(self, G, second: bool = False) -> Point:
        """Spectra, constraint rows and PI at the gains G (PI's gradient when ``second``).

        A point where the rows cannot be formed (non-finite or run-away gains, non-finite
        matrices or derivatives, repeated eigenvalues) is returned with ``ok`` False and why.
        """
        self.nfev += 1
        G = np.asarray(G, dtype=float)
        if not np.all(np.isfinite(G)):
            return Point.failed(G, "non-finite gains")
        if np.linalg.norm(G) > self.o.diverge_norm:
            return Point.failed(G, f"gains diverged (||G|| > {self.o.diverge_norm:g})")
        rows: list[_Row] = []
        pi, pi_grad = np.nan, None
        est_share = 1.0
        for li, loop in enumerate(self.p.loops):
            A = loop.A(G)
            if not np.all(np.isfinite(A)):
                return Point.failed(G, "non-finite closed-loop matrix")
            spec = eigen(A)
            if spec.repeated:
                return Point.failed(G, "repeated eigenvalues (their derivatives do not exist): "
                                    + ", ".join(f"{spec.values[i]:.4g}"
                                                for i, _ in spec.repeated[:3]))
            # dA in the eigenvector basis once, for the derivatives and the share rows alike
            dAl = loop.dA(G)
            At = spec.left[None] @ dAl @ spec.right[None]
            if second and li == 0:
                # the second derivatives from the compiled kernel (spectral._kernels)
                At = np.ascontiguousarray(At, dtype=complex)
                if li not in self._kpairs:
                    self._kpairs[li] = K.pair_arrays(loop.d2A_pairs(), loop.n_states)
                Ms, pk, pl = self._kpairs[li]
                lam, Vc, Wc = complex_spectrum(spec)
                Mt = K.modal_pairs(Wc, Vc, Ms)
                der = Derivatives(spec, np.diagonal(At, axis1=1, axis2=2).T.copy(),
                                  K.second_all(lam, At, Mt, pk, pl))
            else:
                der = derivatives(spec, dAl, loop.d2A_pairs(), second=False, modal=(At, None))
            if li == 0:
                sens = sensitivity(G, spec, der, gradient=second)
                pi, pi_grad = sens.pi, sens.grad
            est, share = estimator_eigenvalues(loop, spec)
            if li == 0 and est:
                est_share = float(min(share[j] for j in est))
            rows += self._loop_rows(li, loop, G, spec, der, est, At)
        rows += self._stiffness_rows(G)
        R = _stack(rows)
        if not (np.all(np.isfinite(R.y)) and np.all(np.isfinite(R.grad))):
            return Point.failed(G, "non-finite eigenvalue derivatives")
        return Point(G, R, float(np.sum(R.violation())), float(pi), pi_grad, True,
                     est_share=est_share)

    def _loop_rows(self, li, loop, G, spec, der, est, At=None) -> list[_Row]:
        """The rows of plant ``li`` (0 = nominal), in the order the corrections see them:
        eigenvalue rows, share rows, pair floors, then the imag row (``At``: W dA V at G)."""
        rows = self._eigen_rows(li, spec, der, est)
        if li == 0 and est and self.o.share_rows and self.p.estimator_window is not None:
            rows += self._share_rows(loop, G, spec, est, At)
        if self.o.pair_floor > 0:
            rows += self._pair_rows(li, spec, der, est)
        if li == 0:
            rows += self._imag_rows(G, spec, der, est)
        return rows

    def _eigen_rows(self, li, spec, der, est) -> list[_Row]:
        """``real``: Re(lambda) <= -b for each distinct non-estimator eigenvalue; ``est``: each
        estimator eigenvalue in its sub-window (the k-th from the right in the k-th)."""
        b = self.p.max_real
        lam = spec.values
        sub = self._subwindows(len(est))
        rank = {j: r for r, j in enumerate(sorted(est, key=lambda j: -lam[j].real))}
        rows = []
        for j in spec.distinct:
            if j in est:
                wlo, whi = sub[rank[j]]
                kind, lo, hi = f"est[{li}]", wlo, min(whi, b)
            else:
                kind, lo, hi = f"real[{li}]", -np.inf, b
            # the offset keeps plants apart when matching
            rows.append(_Row(kind, lam[j].real, lo, hi, der.d1[j].real, lam=lam[j] + 1e6 * li))
        return rows

    def _share_rows(self, loop, G, spec, est, At=None) -> list[_Row]:
        """``share``: each estimator eigenvalue's participation in the estimator states
        >= SHARE_MIN (the window rule)."""
        if At is not None:
            # values and gradients of every estimator eigenvalue in one compiled call
            N = len(spec.values)
            lam, Vc, Wc = complex_spectrum(spec)
            Ms, pk, pl = K.pair_arrays([], N)          # no Hessians: no pairs needed
            vals, grads, _ = K.shares(lam, Vc, Wc, np.ascontiguousarray(At, dtype=complex),
                                      Ms.astype(complex), pk, pl, np.asarray(est, dtype=np.int64),
                                      estimator_mask(loop), False)
            return [_Row("share", float(v), SHARE_MIN, np.inf, g) for v, g in zip(vals, grads)]
        rows = []
        for j in est:
            v, g = _share_and_grad(spec, j, loop.estimator_state_slice(), loop.dA(G), None)
            rows.append(_Row("share", v, SHARE_MIN, np.inf, g))
        return rows

    def _pair_rows(self, li, spec, der, est) -> list[_Row]:
        """``pairim``: every other oscillatory pair keeps Im >= floor (only counted when
        violated); its own start frequency sets the floor, carried along by ``_level``."""
        lam = spec.values
        jl0 = self._low_pair(spec, est)
        rows = []
        for j in spec.distinct:
            if j in est or j == jl0 or lam[j].imag <= 1e-9:
                continue
            rows.append(_Row(f"pairim[{li}]", lam[j].imag, self.o.pair_floor * lam[j].imag,
                             np.inf, der.d1[j].imag,
                             lam=np.conj(lam[j]) + 1e6 * li))   # its own slot in the matching
        return rows

    def _imag_rows(self, G, spec, der, est) -> list[_Row]:
        """``imag`` on the nominal plant's lowest-frequency pair: the configured floor
        ``min_imag_lowest`` when the problem has one, else the bifurcation guard of
        ``imag_mode`` (which fixes ``omega_ref`` at the first point it sees a pair)."""
        jl = self._low_pair(spec, est)
        if self.p.min_imag_lowest is not None:
            # the configured floor (docs/formats.md section 2): |Im lambda_low| >= min_imag_lowest,
            # counted only when violated, like every other inequality row
            lo, hi, center = float(self.p.min_imag_lowest), np.inf, np.nan
        elif self.o.imag_mode != "off":
            # the bifurcation guard: Im(lambda_low) in [omega_ref / kappa, kappa omega_ref],
            # omega_ref its value where the stage started
            if self.omega_ref is None and jl is not None:
                self.omega_ref = float(spec.values[jl].imag)
            if self.omega_ref is None:
                return []
            lo, hi, center = self._guard_bounds()
        else:
            return []
        if jl is None:            # no pair left (it fell onto the real axis): violated
            y, g = 0.0, np.zeros_like(G)
        else:
            y, g = spec.values[jl].imag, der.d1[jl].imag
        return [_Row("imag", y, lo, hi, g, center=center)]

    def _guard_bounds(self):
        """(lo, hi, center) of the bifurcation guard's row around ``omega_ref``: ``floor``
        and ``band`` count only when violated (center NaN); ``hold`` aims at omega_ref."""
        w, o = self.omega_ref, self.o
        if o.imag_mode == "floor":
            return w * (1.0 - o.imag_tol), np.inf, np.nan
        if o.imag_mode == "hold":
            return w * (1.0 - o.imag_tol), w * (1.0 + o.imag_tol), w
        return w / o.imag_band, w * o.imag_band, np.nan

    def _stiffness_rows(self, G) -> list[_Row]:
        """``stiff``: B1 G_sys G_th G_pot >= min_stiffness, when the problem asks for it and
        the structure feeds back Thm."""
        if self.p.min_stiffness is None:
            return []
        loop = self.p.loop
        if "Thm" not in loop.structure.position:
            return []
        jt = loop.i_pos[loop.structure.position.index("Thm")]
        c = float(loop.plant.B[0] * loop.plant.T[0, 0])
        g = np.zeros_like(G)
        g[0], g[jt] = c * G[jt], c * G[0]
        return [_Row("stiff", loop.position_stiffness(G), self.p.min_stiffness, np.inf, g)]


# ---------------------------------------------------------------------- the solver
def _progress(opts, msg):
    if opts.verbose:
        log.info("reference: %s", msg)


def _free_and_weights(problem, opts):
    names = problem.names
    lo, hi = problem.bounds_arrays()
    free = np.array([not (lo[i] == hi[i]) for i in range(len(names))])
    w = np.ones(len(names))
    for k, v in (opts.weights or {}).items():
        w[names.index(k)] = float(v)
    return free, w, lo, hi


def _step(G, Q, dY, free, w, lo, hi, rcond=1e-12):
    dG = np.zeros_like(G)
    dG[free] = min_norm_correction(Q[:, free], dY, w[free], rcond)
    return np.clip(G + dG, lo, hi), dG


def match_rows(ref: Rows, new: Rows) -> np.ndarray:
    """For each row of ``new``, the index of the row of ``ref`` it continues, or -1.

    Eigenvalue rows are paired by the assignment that minimises sum |lambda_new - lambda_ref|
    (eigenvalues move continuously over one small step); when a complex pair split into two
    real eigenvalues (or two merged), the rows left over get -1 and use their final bounds.
    The imag and stiffness rows keep their kind.
    """
    from scipy.optimize import linear_sum_assignment

    ea = np.flatnonzero(np.isfinite(ref.lam))
    eb = np.flatnonzero(np.isfinite(new.lam))
    out = np.full(len(new.kind), -1)
    cost = np.abs(new.lam[eb][:, None] - ref.lam[ea][None, :])
    r, c = linear_sum_assignment(cost)
    out[eb[r]] = ea[c]
    for i in np.flatnonzero(~np.isfinite(new.lam)):
        if new.kind[i] in ref.kind:
            out[i] = ref.kind.index(new.kind[i])
    return out


def _n_pairs(rows: Rows) -> int:
    """Number of complex pairs among the eigenvalue rows."""
    lam = rows.lam[np.isfinite(rows.lam)]
    return int(np.sum(np.abs(lam.imag) > 1e-9))


def _follow(ref: Point, tp: Point) -> Point:
    """Carry the pair floors of ``ref`` to the trial point and recompute its violation."""
    if tp.ok:
        _carry_floors(match_rows(ref.rows, tp.rows), ref.rows, tp.rows)
        tp.V = float(np.sum(tp.rows.violation()))
    return tp


def _carry_floors(mp, ref: Rows, rows: Rows):
    """Pair floors follow their pair: a matched pair keeps the floor set at its first sight."""
    for i, k in enumerate(rows.kind):
        if k.startswith("pairim") and mp[i] >= 0 and ref.kind[mp[i]].startswith("pairim"):
            rows.lo[i] = ref.lo[mp[i]]


def _carry(mp, lo_a, hi_a, rows: Rows):
    """The level's bounds carried to a new point's rows (final bounds for unmatched rows)."""
    ok = mp >= 0
    lo = np.where(ok, lo_a[np.maximum(mp, 0)], rows.lo)
    hi = np.where(ok, hi_a[np.maximum(mp, 0)], rows.hi)
    return lo, hi


def _level_targets(R: Rows, f: float):
    """Intermediate bounds of one epsilon level: violated rows move the fraction f of their
    distance to the final bound (eq. 4.9 re-based at the current point); satisfied rows keep
    the final bound (only violated constraints count)."""
    lo_t, hi_t = R.lo.copy(), R.hi.copy()
    up = R.y > R.hi
    dn = R.y < R.lo
    hi_t[up] = R.y[up] + f * (R.hi[up] - R.y[up])
    lo_t[dn] = R.y[dn] + f * (R.lo[dn] - R.y[dn])
    return lo_t, hi_t


def _level(ev, acc: Point, f: float, opts, free, w, lo, hi):
    """Meet one epsilon level by repeated min-norm corrections from the accepted point.

    Returns (point, corrections, reason); point is None when the level failed (the linearised
    corrections stopped reducing the level's violation, a correction was too long, a trial point
    had repeated eigenvalues or non-finite gains, or the eigenvalue set bifurcated).
    """
    lo_a, hi_a = _level_targets(acc.rows, f)
    exact = f >= 1.0
    cur = acc
    lo_c, hi_c = lo_a, hi_a
    v0 = float(np.sum(cur.rows.violation(lo_c, hi_c)))
    vcur = v0
    # rows (of acc) violated at some correction of this level stay in the corrections, aimed
    # at their bound: without it two rows on their bounds take turns (fixing one pushes the
    # other out) and the level is never met however small the step (``sticky_rows``)
    sticky = np.zeros(len(acc.rows.y), dtype=bool)
    mp = np.arange(len(acc.rows.y))
    for k in range(1, opts.inner_iter + 1):
        R = cur.rows
        viol = (R.violation(lo_c, hi_c) > 0) | R.held
        if opts.sticky_rows:
            sticky[mp[(mp >= 0) & viol]] = True
            viol |= (mp >= 0) & sticky[np.maximum(mp, 0)]
        dY = R.aim(opts.margin, lo_c, hi_c)[viol] - R.y[viol]
        Gt, dG = _step(cur.G, R.grad[viol], dY, free, w, lo, hi, opts.rcond)
        if not np.all(np.isfinite(dG)) or \
                np.linalg.norm(dG) > opts.max_rel_step * (1.0 + np.linalg.norm(cur.G)):
            return None, k, "linearised correction too long"
        tp = ev.point(Gt)
        if not tp.ok:
            return None, k, tp.why
        if opts.forbid_bifurcation and _n_pairs(tp.rows) != _n_pairs(acc.rows):
            return None, k, "a complex pair split onto the real axis (or two real eigenvalues merged)"
        if _lost_estimator(ev, acc, tp):
            return None, k, "an estimator eigenvalue mixed with a plant mode (share <= 1/2)"
        mp = match_rows(acc.rows, tp.rows)
        _carry_floors(mp, acc.rows, tp.rows)
        tp.V = float(np.sum(tp.rows.violation()))
        lo_c, hi_c = _carry(mp, lo_a, hi_a, tp.rows)
        vt = float(np.sum(tp.rows.violation(lo_c, hi_c)))
        if vt > max(opts.growth_limit * v0, acc.V, opts.growth_floor):
            return None, k, "linearised corrections increased the violation"
        cur, vcur = tp, vt
        if vt <= 0.0 or (not exact and vt <= opts.level_tol * v0):
            return cur, k, ""
    return None, opts.inner_iter, f"linearised corrections did not meet the level in {opts.inner_iter}"


def _lost_estimator(ev, ref: Point, tp: Point) -> bool:
    """With an estimator window, the trial point's estimator eigenvalues must keep more than
    half of their participation in the estimator states (docs/formats.md section 2), or at least not
    lose more of it when the reference point already broke the rule."""
    if ev.p.estimator_window is None or not tp.ok:
        return False
    return tp.est_share <= 0.5 and tp.est_share < ref.est_share


def stage_one(ev: _Evaluator, G0, opts: Options, free, w, lo, hi, history):
    """March the constraints from Y(G0) to Y_D. Returns (point, status, message, iterations).

    ``iterations`` counts linearised corrections (accepted or not).
    """
    pt = ev.point(G0)
    if not pt.ok:
        return pt, "not_converged", f"start point: {pt.why}", 0
    eps, h = 0.0, opts.eps_step
    it, levels = 0, 0
    while it < opts.max_iter:
        if pt.V <= 0.0:
            return pt, "optimal", "constraints met", it
        eps_new = min(1.0, eps + h)
        f = (eps_new - eps) / (1.0 - eps) if eps < 1.0 else 1.0
        tp, k, why = _level(ev, pt, f, opts, free, w, lo, hi)
        it += k
        accepted = tp is not None
        history.append({"stage": 1, "iteration": it, "eps": eps_new if accepted else eps, "f": f,
                        "corrections": k, "accepted": accepted,
                        "violation": tp.V if accepted else pt.V, "reason": why})
        if accepted:
            pt, eps = tp, eps_new
            levels += 1
            if k <= opts.easy_corrections:
                h = min(opts.eps_step_max, 2.0 * h)
        else:
            h = 0.5 * h
            if h < opts.eps_step_min:
                st = "not_converged" if ("diverged" in why or "non-finite" in why) else "infeasible"
                head = "diverged" if st == "not_converged" else "stalled"
                return pt, st, (f"{head} at eps = {eps:.4g}: the epsilon step was halved "
                                f"below {opts.eps_step_min:g} ({why}); violation {pt.V:.4g}"), it
        if levels and levels % 10 == 0 and accepted:
            _progress(opts, f"stage 1: eps {eps:.3f}, violation {pt.V:.4g}, {it} corrections")
    if pt.V <= 0.0:
        return pt, "optimal", "constraints met", it
    return pt, "not_converged", f"iteration cap {opts.max_iter} reached at eps = {eps:.4g}; violation {pt.V:.4g}", it


def count_constraints(pt: Point) -> int:
    """Constraints of the thesis's count: one per distinct eigenvalue, plus imag and stiffness rows
    (the pair floors of ``pair_floor`` and the share rows are guards of this implementation, not counted)."""
    return sum(1 for k in pt.rows.kind if not (k.startswith("pairim") or k == "share"))


def stage_two(ev: _Evaluator, pt: Point, opts: Options, free, w, lo, hi, history):
    """Lower the PI with the hard constraints held. Returns (point, status, message, iterations)."""
    n_free = int(np.sum(free))
    n_con = count_constraints(pt)
    if n_free <= n_con + 1:
        return pt, "feasible", (f"stage two cannot add the PI row: {n_free} free gains and {n_con} "
                                f"constraints (needs more than constraints + 1; G_sys is redundant)"), 0
    pt = ev.point(pt.G, second=True)
    if not pt.ok or pt.pi_grad is None:
        return pt, "not_converged", f"stage two start: {pt.why or 'no PI gradient'}", 0
    s = opts.pi_step
    it, slow = 0, 0
    last_why = ""
    while it < opts.max_iter_pi:
        it += 1
        R = pt.rows
        blo, bhi = R.lo, R.hi
        viol = R.violation(blo, bhi)
        bt = R.aim(opts.margin, blo, bhi)
        # active_tol is a distance in 1/s or rad/s: a share row (dimensionless) is held only when violated
        near = (np.abs(R.y - bt) <= opts.active_tol) & (np.array(R.kind) != "share")
        act = (viol > 0) | near | R.held
        pi_t = pt.pi * (1.0 - s)
        Q = np.vstack([R.grad[act], pt.pi_grad[None, :]])
        dY = np.concatenate([bt[act] - R.y[act], [pi_t - pt.pi]])
        Gt, dG = _step(pt.G, Q, dY, free, w, lo, hi, opts.rcond)
        accepted, ratio = False, 0.0
        if np.linalg.norm(dG) > opts.max_rel_step * (1.0 + np.linalg.norm(pt.G)):
            last_why = "linearised correction too long"
        else:
            tp = _follow(pt, ev.point(Gt, second=True))
            for _ in range(opts.restore_iter):
                if not tp.ok:
                    break
                tlo, thi = tp.rows.lo, tp.rows.hi
                v = tp.rows.violation(tlo, thi) > 0
                if not np.any(v):
                    break
                v |= tp.rows.held
                Gr, _ = _step(tp.G, tp.rows.grad[v],
                              tp.rows.aim(opts.margin, tlo, thi)[v] - tp.rows.y[v],
                              free, w, lo, hi, opts.rcond)
                tp = _follow(pt, ev.point(Gr, second=True))
            if not tp.ok:
                last_why = tp.why
            elif _lost_estimator(ev, pt, tp):
                last_why = "an estimator eigenvalue mixed with a plant mode (share <= 1/2)"
            elif tp.V > 0:
                last_why = f"constraints not restored (violation {tp.V:.3g})"
            elif not tp.pi < pt.pi:
                last_why = "PI did not decrease"
            else:
                accepted = True
                ratio = (pt.pi - tp.pi) / (pt.pi - pi_t)
        history.append({"stage": 2, "iteration": it, "pi_target": pi_t, "s": s,
                        "pi": tp.pi if accepted else pt.pi, "accepted": accepted})
        if accepted:
            rel = (pt.pi - tp.pi) / pt.pi
            pt = tp
            slow = slow + 1 if rel < opts.pi_rtol else 0
            if slow >= opts.pi_patience:
                return pt, "optimal", (f"PI stopped decreasing: {opts.pi_patience} steps in a row "
                                       f"below {opts.pi_rtol:g} relative"), it
        s = min(opts.pi_step_max, next_step(s, accepted, ratio, opts))
        if s < opts.pi_step_min:
            # the convergence test: even the smallest PI step, with the constraints restored,
            # does not lower the PI. Stopping because the constraints could not be restored
            # (or any other refusal) certifies nothing: the point is feasible, not optimal
            st = "optimal" if last_why == "PI did not decrease" else "feasible"
            return pt, st, (f"can no longer iterate: PI target step halved below "
                            f"{opts.pi_step_min:g} ({last_why})"), it
        if it % 25 == 0:
            _progress(opts, f"stage 2 it {it}: PI {pt.pi:.5g}, step {s:.3g}")
    return pt, "feasible", f"stage two iteration cap {opts.max_iter_pi} reached", it


def _spread(problem, G):
    """Spread equal estimator gains (x 1, 1.125, 1.25, ...) to split repeated estimator poles
    (the default start's 4, 4, 4 becomes 4, 4.5, 5: poles near -40, -45, -50, as in the thesis)."""
    G = G.copy()
    ie = problem.loop.i_est
    fixed = {problem.names.index(k) for k in problem.fixed}
    for r, i in enumerate(ie):
        if i not in fixed:
            G[i] *= 1.0 + 0.125 * r
    return G


def _evidence(problem, G0, G, extra, msg):
    """A stalled stage one claims ``infeasible`` only with evidence (``problem.make_result``):
    the smallest max Re(lambda) from >= 10 starts, by the NLP of ``nlp.best_max_real``."""
    try:
        from .nlp import infeasibility_evidence
        extra["infeasibility_evidence"] = infeasibility_evidence(problem, [G0, G], seed=problem.seed,
                                                                 gain_bound=None)
    except (ImportError, RuntimeError) as exc:
        return "not_converged", f"{msg}; no infeasibility evidence ({exc})"
    return "infeasible", msg


def solve(problem: DesignProblem, **options) -> DesignResult:
    """Design gains for ``problem`` with the reference iterator (see the module docstring).

    Keywords override ``problem.solver_options`` (fields of ``Options``). ``objective``
    ``gain_norm`` runs stage one only, ``sensitivity`` both stages.
    """
    t0 = time.perf_counter()
    history: list = []
    try:
        opts, ignored = Options.build(problem, options)
    except (TypeError, ValueError) as exc:
        return make_result(problem, problem.start_vector(), solver="reference", status_hint="failed",
                           wall=time.perf_counter() - t0, iterations=0, message=str(exc))
    if problem.objective not in ("gain_norm", "sensitivity"):
        return make_result(problem, problem.start_vector(), solver="reference", status_hint="failed",
                           wall=time.perf_counter() - t0, iterations=0,
                           message=f"objective '{problem.objective}' is not supported by the reference "
                                   "iterator (gain_norm | sensitivity)")
    for key, hint in (("max_noise_gain", ""), ("max_pot_noise_gain", " (use ipopt)"), ("peak_command", " (use ipopt)")):
        if getattr(problem, key) is not None:
            return make_result(problem, problem.start_vector(), solver="reference", status_hint="failed",
                               wall=time.perf_counter() - t0, iterations=0,
                               message=f"{key} is not supported by the reference iterator{hint}")
    free, w, lo, hi = _free_and_weights(problem, opts)
    ev = _Evaluator(problem, opts)
    G0 = np.clip(problem.start_vector(), lo, hi)
    extra = {"estimator_window_used": list(ev.window), "options": {f.name: getattr(opts, f.name)
                                                                  for f in fields(opts)}}
    if ignored:
        extra["ignored_solver_options"] = ignored
    start_pt = ev.point(G0)
    if not start_pt.ok and "repeated" in start_pt.why and opts.spread_start:
        G1 = _spread(problem, G0)
        if ev.point(G1).ok:
            extra["start_spread"] = f"start had {start_pt.why}; estimator gains spread to " + \
                ", ".join(f"{G1[i]:.4g}" for i in problem.loop.i_est)
            G0 = G1
    extra["start_gains"] = problem.loop.gains_dict(G0)
    stages = []
    try:
        pt, status, msg, it1 = stage_one(ev, G0, opts, free, w, lo, hi, history)
        stages.append(_stage("one", problem, pt, status, msg, it1))
        extra["stage_one"] = stages[0].to_json()
        it2 = 0
        _progress(opts, f"stage 1 {status}: {msg} ({it1} iterations)")
        if status == "optimal" and problem.objective == "sensitivity":
            pt, status, msg2, it2 = stage_two(ev, pt, opts, free, w, lo, hi, history)
            stages.append(_stage("two", problem, pt, status, msg2, it2))
            msg = f"stage one: {msg}; stage two: {msg2}"
            _progress(opts, f"stage 2 {status}: {msg2} ({it2} iterations)")
        elif status != "optimal" and problem.objective == "sensitivity":
            msg = f"stage one: {msg}; stage two not run"
        G = pt.G
    except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:  # never crash
        G, status, msg, it1, it2 = G0, "failed", f"numerical failure: {exc}", 0, 0
    if status == "infeasible":
        if opts.infeasibility_evidence:
            status, msg = _evidence(problem, G0, G, extra, msg)
        else:
            status = "not_converged"
    res = make_result(problem, G, solver="reference", status_hint=status,
                      wall=time.perf_counter() - t0, iterations=it1 + it2, message=msg,
                      nfev=ev.nfev, history=history, extra=extra)
    res.stages = stages
    return res


def _stage(name, problem, pt, status, msg, iterations) -> Stage:
    """The typed record of one stage (its end point, PI, gain norm, and the gains when accepted)."""
    return Stage(name, status, msg, iterations, pt.pi, float(np.sum(np.abs(pt.G))),
                 problem.loop.gains_dict(pt.G) if pt.ok else None)
