"""Assembly and Newton-Raphson continuation for a `Model` (see geometry.py).

Total potential: beams + membrane + hinges - P V - f_dead . (x - X), minimised over the
reduced DOFs (free nodes: 3 translations + 3 spins for beam nodes; the master node of the
rigid top cap: 6, the slaves x_s = x_c + R_c (X_s - X_c) eliminated by a transformation
whose second-order term enters the tangent). The -P V potential is the follower pressure
on the closed surface (tube + caps) in conservative form, so the tangent is symmetric.

(About 650 lines, over the 600 goal: assembly, the Newton step with its GMRES on a kept LU
and the continuation share the Problem's state; the GMRES could go to a module of its own.)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from simulator import mechanics as mech
from simulator.geometry import Model

GROW_ITS = 4  # grow the load step after a step that converged within this many iterations
# Newton's linear solve by GMRES on the last LU: the relative linear residual asked for (an
# inexact Newton step; the nonlinear test is unchanged) and the products allowed before
# a fresh factorisation is cheaper (a product is a gradient and a triangular solve, about
# a tenth of an assembled tangent and its LU)
KRYLOV_RTOL = 1e-2
KRYLOV_MAXIT = 8


def _gmres(matvec, precond, b: np.ndarray, rtol: float, maxit: int):
    """Right-preconditioned GMRES from x = 0 (no restart): (x, products) with
    |b - A x| <= rtol |b|, or (None, products) when maxit products do not get there.

    Right preconditioning keeps the true residual (not the preconditioned one) the
    measure; the small Hessenberg least-squares problem is solved afresh each step."""
    beta = float(np.linalg.norm(b))
    if beta == 0.0:
        return np.zeros_like(b), 0
    V = [b / beta]
    Z = []
    H = np.zeros((maxit + 1, maxit))
    for j in range(maxit):
        z = precond(V[j])
        Z.append(z)
        w = matvec(z)
        for i in range(j + 1):  # modified Gram-Schmidt
            H[i, j] = w @ V[i]
            w = w - H[i, j] * V[i]
        H[j + 1, j] = np.linalg.norm(w)
        e = np.zeros(j + 2)
        e[0] = beta
        y = np.linalg.lstsq(H[: j + 2, : j + 1], e, rcond=None)[0]
        res = np.linalg.norm(H[: j + 2, : j + 1] @ y - e)
        if not np.isfinite(res):
            return None, j + 1
        if res <= rtol * beta or H[j + 1, j] <= 1e-14 * beta:
            return np.column_stack(Z) @ y, j + 1
        V.append(w / H[j + 1, j])
    return None, maxit


def factorize(K, perm: np.ndarray | None = None, permuted: bool = False):
    """Sparse LU of the symmetric tangent (symmetric ordering, diagonal pivots first).

    Without `perm` SuperLU orders the matrix itself (minimum degree on A^T + A); with
    `perm` (a fill-reducing symmetric permutation of the same pattern, e.g. the column
    order of an earlier factorisation) the ordering step is skipped; `permuted`: K is
    P^T K P already."""
    if perm is None:
        return spla.splu(
            K,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.01,
            options={"SymmetricMode": True},
        )
    Kp = K if permuted else K[:, perm][perm, :]
    return _PermutedLU(
        spla.splu(
            Kp,
            permc_spec="NATURAL",
            diag_pivot_thresh=0.01,
            options={"SymmetricMode": True},
        ),
        perm,
    )


class _PermutedLU:
    """The LU of P^T K P solving K x = b."""

    def __init__(self, lu, perm: np.ndarray) -> None:
        self.lu = lu
        self.perm = perm

    def solve(self, b: np.ndarray) -> np.ndarray:
        x = np.empty_like(b)
        x[self.perm] = self.lu.solve(b[self.perm])
        return x


@dataclass
class State:
    x: np.ndarray  # (N, 3)
    R: np.ndarray  # (N, 3, 3)

    def copy(self) -> State:
        return State(self.x.copy(), self.R.copy())


def _dof_idx(nodes: np.ndarray, rot: bool = False) -> np.ndarray:
    """Full DOF indices (ne, 3 * k) of a (ne, k) node array: translations (or spins)."""
    off = 3 if rot else 0
    return (6 * nodes[..., None] + off + np.arange(3)).reshape(len(nodes), 3 * nodes.shape[1])


class Problem:
    """One model with its supports and loads; evaluates energy, gradient and tangent."""

    def __init__(
        self,
        model: Model,
        *,
        hold_master_translation: bool = False,
        held_dofs: np.ndarray | None = None,
        f_dead: np.ndarray | None = None,
        pressure_per_load: float = 1e-3,
    ) -> None:
        m = self.model = model
        N = m.n_nodes
        self.N = N
        self.nfull = 6 * N
        self.pressure_per_load = pressure_per_load  # MPa per unit load parameter (kPa)
        self.f_dead = np.zeros(self.nfull) if f_dead is None else np.asarray(f_dead, float)
        has_rot = m.has_rot.copy()
        slave = np.zeros(N, bool)
        if m.master is not None:
            slave[m.slaves] = True
            has_rot[m.master] = True
        self.has_rot = has_rot
        self.slave = slave
        free = np.zeros(self.nfull, bool)
        node_free = ~m.fixed & ~slave
        for a in range(3):
            free[6 * np.flatnonzero(node_free) + a] = True
            free[6 * np.flatnonzero(node_free & has_rot) + 3 + a] = True
        if hold_master_translation and m.master is not None:
            free[6 * m.master + np.arange(3)] = False
        if held_dofs is not None:
            free &= ~np.asarray(held_dofs, bool)
        self.free = free
        self.red_of = -np.ones(self.nfull, np.int64)
        self.red_of[free] = np.arange(free.sum())
        self.nred = int(free.sum())
        # element data
        b = m.beams
        self.beam_p = {
            "l0": m.beam_l0,
            "EA": m.EA,
            "GJ": m.GJ,
            "EIy": m.EIy,
            "EIz": m.EIz,
            "b": m.beam_b,
            "t": m.beam_t,
        }
        Dinv, A0 = mech.membrane_setup(m.X, m.tris)
        self.mem_p = {"Dinv": Dinv, "A0": A0, "muT": m.muT}
        X = m.X
        self.hinge_p = {
            "k": m.hinge_k,
            "theta0": mech.hinge_angle(*(X[m.hinges[:, i]] for i in range(4))),
        }
        self.fam_idx = [
            np.concatenate([_dof_idx(b), _dof_idx(b, rot=True)], axis=1),
            _dof_idx(m.tris),
            _dof_idx(m.hinges),
            _dof_idx(m.vol_tris),
        ]
        rows = [np.repeat(ix, ix.shape[1], axis=1).ravel() for ix in self.fam_idx]
        cols = [np.tile(ix, (1, ix.shape[1])).ravel() for ix in self.fam_idx]
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        # fixed sparsity pattern of the full tangent: sum duplicates once, reuse the map
        key = rows * self.nfull + cols
        uniq, inv = np.unique(key, return_inverse=True)
        self._pat_inv = inv
        self._pat_rows = uniq // self.nfull
        self._pat_cols = uniq % self.nfull
        self._nnz = len(uniq)
        # keys are sorted row-major, so the CSR structure is known once and for all
        self._pat_indptr = np.searchsorted(self._pat_rows, np.arange(self.nfull + 1))
        self.n_iterations = 0
        self.n_factorizations = 0
        self._perm = None  # the fill-reducing order of the tangent, found once (fixed pattern)
        self._perm_map = None  # (indptr, indices) of K, and P^T K P's data map, indices, indptr
        self._lu = None  # the last factorised tangent: Newton's preconditioner (see newton)
        self.n_krylov = 0  # GMRES products J v

    # ------------------------------------------------------------------ state
    def reference(self) -> State:
        N = self.N
        return State(self.model.X.copy(), np.broadcast_to(np.eye(3), (N, 3, 3)).copy())

    def _beam_state(self, s: State):
        b = self.model.beams
        F = self.model.beam_frame
        return s.x[b[:, 0]], s.x[b[:, 1]], s.R[b[:, 0]] @ F, s.R[b[:, 1]] @ F

    def _pts(self, s: State, elems: np.ndarray):
        return [s.x[elems[:, i]] for i in range(elems.shape[1])]

    def volume(self, s: State) -> float:
        return float(np.sum(mech.volume_energy(*self._pts(s, self.model.vol_tris), None)))

    def energy(self, s: State, load: float) -> float:
        m = self.model
        P = load * self.pressure_per_load
        e = np.sum(mech.beam_energy(*self._beam_state(s), self.beam_p))
        e += np.sum(mech.membrane_energy(*self._pts(s, m.tris), self.mem_p))
        if len(m.hinges):
            e += np.sum(mech.hinge_energy(*self._pts(s, m.hinges), self.hinge_p))
        if P:
            e -= P * self.volume(s)
        if load and self.f_dead.any():
            e -= load * np.dot(
                self.f_dead[: self.nfull].reshape(-1, 6)[:, :3].ravel(), (s.x - m.X).ravel()
            )
        return float(e)

    def _full(self, s: State, load: float, with_hessian: bool = True):
        m = self.model
        P = load * self.pressure_per_load
        bs = self._beam_state(s)
        out_g, out_H = [], []
        if with_hessian:
            _, g, H = mech.beam_hessian(*bs, self.beam_p)
        else:
            g, H = mech.beam_grad(*bs, self.beam_p), None
        out_g.append(g)
        out_H.append(H)
        for fam, grad_fn, p, scale, inv in (
            (m.tris, mech.membrane_grad, self.mem_p, 1.0, True),
            (m.hinges, mech.hinge_grad, self.hinge_p, 1.0, True),
            (m.vol_tris, mech.volume_grad, None, -P, False),
        ):
            xs = self._pts(s, fam)
            if scale == 0.0 or len(fam) == 0:
                out_g.append(np.zeros((len(fam), 3 * fam.shape[1])))
                out_H.append(np.zeros((len(fam), 3 * fam.shape[1], 3 * fam.shape[1])))
                continue
            out_g.append(scale * grad_fn(*xs, p))
            out_H.append(scale * mech.point_hessian(grad_fn, xs, p, inv) if with_hessian else None)
        gfull = np.zeros(self.nfull)
        self._ext_norm = np.linalg.norm(out_g[3]) * 3.0 + abs(load) * np.linalg.norm(self.f_dead)
        for ix, g in zip(self.fam_idx, out_g):
            gfull += np.bincount(ix.ravel(), weights=g.ravel(), minlength=self.nfull)
        if load and self.f_dead.any():
            gfull -= load * self.f_dead
        K = None
        if with_hessian:
            vals = np.concatenate([H.ravel() for H in out_H])
            data = np.bincount(self._pat_inv, weights=vals, minlength=self._nnz)
            K = sp.csr_matrix((data, self._pat_cols, self._pat_indptr), shape=(self.nfull,) * 2)
        return gfull, K

    def _transform(self, s: State, gfull: np.ndarray):
        """T (nfull x nred) and the master's second-order term."""
        m = self.model
        rows = np.flatnonzero(self.free)
        cols = self.red_of[rows]
        vals = np.ones(len(rows))
        G = None
        if m.master is not None and len(m.slaves):
            c = m.master
            sl = m.slaves
            r = s.x[sl] - s.x[c]
            ct = self.red_of[6 * c + np.arange(3)]
            cr = self.red_of[6 * c + 3 + np.arange(3)]
            rr, cc, vv = [rows], [cols], [vals]
            for a in range(3):  # (a held master translation has no column)
                if ct[a] >= 0:
                    rr.append(6 * sl + a)
                    cc.append(np.full(len(sl), ct[a]))
                    vv.append(np.ones(len(sl)))
            if cr[0] >= 0:  # the master's rotation is free (held by a clamped fixture)
                S = mech.skew(r)
                for a in range(3):
                    for b in range(3):
                        rr.append(6 * sl + a)
                        cc.append(np.full(len(sl), cr[b]))
                        vv.append(-S[:, a, b])
                rot = sl[self.has_rot[sl]]
                for a in range(3):
                    rr.append(6 * rot + 3 + a)
                    cc.append(np.full(len(rot), cr[a]))
                    vv.append(np.ones(len(rot)))
                f = gfull.reshape(-1, 6)[sl, :3]
                G = 0.5 * (np.einsum("si,sj->ij", f, r) + np.einsum("si,sj->ij", r, f))
                G -= np.einsum("si,si->", f, r) * np.eye(3)
                G = (cr, G)
            rows, cols, vals = np.concatenate(rr), np.concatenate(cc), np.concatenate(vv)
        T = sp.csr_matrix((vals, (rows, cols)), shape=(self.nfull, self.nred))
        return T, G

    def _reduce(self, s: State, gfull: np.ndarray) -> np.ndarray:
        """T^T gfull without building T (the gradient-only assembly, Newton's GMRES
        products): the free DOFs' entries, the slaves' forces summed on the master's
        translations and their moments about it (r x f, and the slaves' own spin
        gradients) on its rotation."""
        g = gfull[self.free]
        m = self.model
        if m.master is not None and len(m.slaves):
            c, sl = m.master, m.slaves
            f = gfull.reshape(-1, 6)[sl, :3]
            ct = self.red_of[6 * c + np.arange(3)]
            cr = self.red_of[6 * c + 3 + np.arange(3)]
            held = ct >= 0
            g[ct[held]] += f.sum(axis=0)[held]
            if cr[0] >= 0:
                rot = sl[self.has_rot[sl]]
                mom = mech._cross(s.x[sl] - s.x[c], f).sum(axis=0)
                g[cr] += mom + gfull.reshape(-1, 6)[rot, 3:].sum(axis=0)
        return g

    def assemble(self, s: State, load: float, with_hessian: bool = True):
        gfull, Kfull = self._full(s, load, with_hessian)
        if not with_hessian:
            return self._reduce(s, gfull), None
        T, G = self._transform(s, gfull)
        g = T.T @ gfull
        K = (T.T @ Kfull @ T).tocsc()
        if G is not None:
            cr, Gm = G
            K = K + sp.csc_matrix((Gm.ravel(), (np.repeat(cr, 3), np.tile(cr, 3))), shape=K.shape)
        return g, K

    def factorize(self, K, s: State):
        """LU of the tangent K at state s (`.solve(b)`); the fill-reducing order is found
        once (the pattern is fixed).

        The first factorisation lets SuperLU order (minimum degree on A^T + A) the full
        structural pattern: every entry the element families and the cap transformation
        can fill, kept as explicit zeros where they happen to vanish (the reference
        state), so that the order suits every later tangent, which reuse it."""
        if self._perm is not None:
            return factorize(self._permuted(K), self._perm, permuted=True)
        T, G = self._transform(s, np.zeros(self.nfull))
        T.data[:] = 1.0
        Kf = sp.csr_matrix(
            (np.ones(self._nnz), self._pat_cols, self._pat_indptr), shape=(self.nfull,) * 2
        )
        Ks = (T.T @ Kf @ T).tocoo()
        rows, cols = [Ks.row], [Ks.col]
        if G is not None:
            cr = G[0]
            rows.append(np.repeat(cr, 3))
            cols.append(np.tile(cr, 3))
        Kc = K.tocoo()
        rows, cols = np.concatenate([Kc.row] + rows), np.concatenate([Kc.col] + cols)
        vals = np.concatenate([Kc.data, np.zeros(len(rows) - Kc.nnz)])
        lu = factorize(sp.csc_matrix((vals, (rows, cols)), shape=K.shape))
        self._perm = np.argsort(lu.perm_c)
        return lu

    def _permuted(self, K):
        """P^T K P (CSC, sorted) for the fixed order; a gather of K's data when K has the
        pattern seen before (the usual case), else by indexing."""
        pm = self._perm_map
        if (
            pm is not None
            and K.nnz == len(pm[2])
            and np.array_equal(K.indptr, pm[0])
            and np.array_equal(K.indices, pm[1])
        ):
            return sp.csc_matrix((K.data[pm[2]], pm[3], pm[4]), shape=K.shape)
        q = self._perm  # (assemble's K has no duplicate entries; its indices may be unsorted)
        Ki = sp.csc_matrix((np.arange(1.0, K.nnz + 1.0), K.indices, K.indptr), shape=K.shape)
        Kp = Ki[:, q][q, :]
        Kp.sort_indices()
        dmap = Kp.data.astype(np.int64) - 1
        self._perm_map = (K.indptr.copy(), K.indices.copy(), dmap, Kp.indices, Kp.indptr)
        return sp.csc_matrix((K.data[dmap], Kp.indices, Kp.indptr), shape=K.shape)

    def reaction(self, s: State, load: float, nodes_dofs: np.ndarray) -> np.ndarray:
        """Generalised forces (gradient of the potential) at given full DOFs."""
        gfull, _ = self._full(s, load, with_hessian=False)
        return gfull[nodes_dofs]

    # ------------------------------------------------------------------ updates
    def apply(self, s: State, d: np.ndarray, alpha: float = 1.0) -> State:
        m = self.model
        t = s.copy()
        inc = np.zeros(self.nfull)
        inc[self.free] = alpha * d
        inc = inc.reshape(-1, 6)
        t.x += inc[:, :3]
        rotn = np.flatnonzero(np.any(inc[:, 3:] != 0, axis=1))
        if len(rotn):
            t.R[rotn] = mech.rotvec_to_matrix(inc[rotn, 3:]) @ t.R[rotn]
        if m.master is not None and len(m.slaves):
            c, sl = m.master, m.slaves
            t.x[sl] = t.x[c] + (t.R[c] @ (m.X[sl] - m.X[c]).T).T
            t.R[sl] = t.R[c]
        return t

    def secant(self, s_old: State, s_new: State) -> np.ndarray:
        """Reduced increment that took s_old to s_new (translations, spins)."""
        dx = s_new.x - s_old.x
        w = mech.matrix_to_rotvec(s_new.R @ np.swapaxes(s_old.R, 1, 2))
        full = np.concatenate([dx, w], axis=1).ravel()
        return full[self.free]

    # ------------------------------------------------------------------ Newton
    def newton(self, s: State, load: float, maxit: int = 25, rtol: float = 1e-6):
        """Returns (state, converged, iterations, message).

        Newton with an energy line search. The step solves J d = -g, J the tangent at s,
        by GMRES preconditioned with the last LU (kept across iterations and load steps;
        products J v as forward differences of the gradient, a gradient each): a step
        costs a few gradients instead of an assembled tangent and a factorisation. Only
        when GMRES does not reach KRYLOV_RTOL within KRYLOV_MAXIT products (the old LU
        no longer resembles the tangent) is the tangent assembled and factorised (a full
        Newton step). The convergence test is the same gradient norm either way."""
        scale = None
        fresh = False  # the kept LU is of this state's tangent (no GMRES needed)
        for it in range(1, maxit + 1):
            g, _ = self.assemble(s, load, with_hessian=False)
            if scale is None:
                scale = 1e-3 + self._ext_norm
            rn = np.linalg.norm(g)
            if it == 1:
                rn0 = rn
            if not np.isfinite(rn) or rn > 1e8 * (rn0 + scale):
                self.n_iterations += it
                return s, False, it, "Newton diverged"
            if rn <= rtol * scale:
                self.n_iterations += it - 1
                return s, True, it - 1, "converged"
            d = None
            if self._lu is not None and not fresh:
                d, k = _gmres(
                    lambda v, s=s, g=g: self._jac_vec(s, load, g, v),
                    self._lu.solve,
                    -g,
                    KRYLOV_RTOL,
                    KRYLOV_MAXIT,
                )
                self.n_krylov += k
            fresh = False
            if d is None:
                g, K = self.assemble(s, load)
                try:
                    self._lu = self.factorize(K, s)
                except RuntimeError as exc:
                    self._lu = None
                    return s, False, it, f"singular tangent ({exc})"
                self.n_factorizations += 1
                d = -self._lu.solve(g)
            if not np.all(np.isfinite(d)):
                self._lu = None
                return s, False, it, "singular tangent"
            # limit the step: translations to a quarter of the model size, spins to 0.5 rad
            dd = np.zeros(self.nfull)
            dd[self.free] = d
            dd = dd.reshape(-1, 6)
            big_t = np.max(np.abs(dd[:, :3])) / (0.25 * self._length_scale())
            big_r = np.max(np.abs(dd[:, 3:])) / 0.5
            alpha = 1.0 / max(1.0, big_t, big_r)
            slope = float(g @ d)
            if slope > 0 and rn > 1e-4 * scale:
                # an indefinite tangent gave an ascent direction: go downhill instead
                d, slope = -d, -slope
            if slope < 0 and rn > 1e-4 * scale:
                e0 = self.energy(s, load)
                for _ in range(8):
                    t = self.apply(s, d, alpha)
                    e1 = self.energy(t, load)
                    if e1 <= e0 + 1e-4 * alpha * slope:
                        break
                    alpha *= 0.5
            else:
                t = self.apply(s, d, alpha)
            s = t
        self.n_iterations += maxit
        return s, False, maxit, f"Newton did not converge in {maxit} iterations"

    def _jac_vec(self, s: State, load: float, g: np.ndarray, v: np.ndarray) -> np.ndarray:
        """J v: the forward difference of the reduced gradient along the increment v
        (spins applied as in `apply`); the step moves no DOF by more than 1e-6 (mm or
        rad), about sqrt(machine epsilon) of the model's coordinates."""
        vmax = float(np.max(np.abs(v)))
        if vmax == 0.0:
            return np.zeros_like(v)
        h = 1e-6 / vmax
        gh, _ = self.assemble(self.apply(s, v, h), load, with_hessian=False)
        return (gh - g) / h

    def _length_scale(self) -> float:
        X = self.model.X
        return float(np.max(np.ptp(X, axis=0)))

    def lowest_eigenvalue(self, s: State, load: float) -> float:
        _, K = self.assemble(s, load)
        try:
            vals = spla.eigsh(K, k=1, sigma=0, which="LM", return_eigenvectors=False)
            return float(vals[0])
        except Exception:  # noqa: BLE001 - a diagnostic only
            return float("nan")


def pressure_targets(pressures_kPa) -> list[float]:
    """The distinct pressures (kPa) in increasing order: the targets of a continuation.

    ValueError for none or a negative one."""
    ps = sorted({float(p) for p in pressures_kPa})
    if not ps:
        raise ValueError("no pressures given")
    if ps[0] < 0:
        raise ValueError(f"pressures must be >= 0 kPa, got {ps[0]:g}")
    return ps


@dataclass
class Continuation:
    """The result of stepping a load parameter through a list of targets."""

    states: list[tuple[float, State]] = field(default_factory=list)  # (load, state) at targets
    converged: bool = True
    reason: str | None = None
    last_load: float = 0.0
    iterations: int = 0
    steps: int = 0
    wall_s: float = 0.0
    last_state: State | None = None  # the last converged state (at last_load)
    prev: tuple[float, State] | None = None  # the converged (load, state) before it


def continuation(
    problem: Problem,
    targets: list[float],
    *,
    state: State | None = None,
    dp0: float | None = None,
    dp_min: float | None = None,
    progress=None,
    limit_check: bool = True,
    unit: str = "",
    maxit: int = 15,
    max_failures: int | None = None,
) -> Continuation:
    """Load control with adaptive steps, landing exactly on each target.

    Steps grow after quick convergence and shrink on failure; a step starts from a
    predictor: the secant through the last two converged states, from the third converged
    step on the quadratic through the last three (Newton's divided differences of the
    increments, spins included). When the step falls below dp_min the path stops:
    a limit point (the response rate d|x|/dp has grown tenfold, or the tangent's lowest
    eigenvalue has nearly vanished) or a failed solve, said in `reason`; with
    `max_failures`, already after that many consecutive failed steps (a caller that
    continues otherwise, e.g. under volume control, need not pay for the halvings)."""
    t0 = time.perf_counter()
    out = Continuation()
    s = problem.reference() if state is None else state
    targets = sorted(float(t) for t in targets)
    top = max(targets + [0.0])
    load = 0.0
    dp = dp0 if dp0 is not None else max(top / 6.0, 1e-12)
    dp_min = dp_min if dp_min is not None else max(top * 1e-3, 1e-12)
    it_total = 0
    ti = 0
    while ti < len(targets) and targets[ti] <= 0.0:
        out.states.append((targets[ti], s.copy()))
        ti += 1
    fail_msg = None
    failures = 0  # consecutive failed steps
    prev: tuple[float, State] | None = None
    prev_d: tuple[float, np.ndarray] | None = None  # (load step, increment) before prev
    rates: list[float] = []
    first_loaded: tuple[float, State] | None = None
    while ti < len(targets):
        nxt = targets[ti]
        trial = min(load + dp, nxt)
        if nxt - trial < 0.05 * dp:
            trial = nxt
        guess = s
        if prev is not None:  # predictor: extrapolate the last two (three) converged states
            h0 = load - prev[0]
            d0 = problem.secant(prev[1], s) / h0
            inc = (trial - load) * d0
            if prev_d is not None:  # quadratic through the last three
                h1, d1 = prev_d
                inc = inc + (trial - load) * (trial - prev[0]) * (d0 - d1) / (h0 + h1)
            guess = problem.apply(s, inc)
        t, ok, its, msg = problem.newton(guess, trial, maxit=maxit)
        it_total += its
        if ok:
            failures = 0
            rates.append(float(np.linalg.norm(t.x - s.x)) / (trial - load))
            if prev is not None:
                prev_d = (load - prev[0], problem.secant(prev[1], s) / (load - prev[0]))
            prev = (load, s)
            s, load = t, trial
            if first_loaded is None:
                first_loaded = (load, s)
            out.steps += 1
            if progress:
                progress(load, s)
            if its <= GROW_ITS:
                dp *= 1.6
            elif its > 8:
                dp *= 0.6
            if abs(load - nxt) < 1e-12 * max(1.0, abs(nxt)):
                out.states.append((nxt, s.copy()))
                ti += 1
        else:
            fail_msg = msg
            failures += 1
            dp *= 0.35
            if dp < dp_min or (max_failures is not None and failures >= max_failures):
                out.converged = False
                break
    out.last_load = load
    out.last_state = s
    out.prev = prev
    out.iterations = it_total
    if not out.converged:
        reason = (
            f"no converged equilibrium beyond {load:.4g}{unit} (last Newton failure: {fail_msg})"
        )
        if limit_check:
            growth = rates[-1] / min(rates) if len(rates) >= 2 else 1.0
            ratio = float("nan")
            if growth < 10 and first_loaded is not None and first_loaded[1] is not s:
                lam = problem.lowest_eigenvalue(s, load)
                lam0 = problem.lowest_eigenvalue(first_loaded[1], first_loaded[0])
                ratio = lam / lam0 if lam0 else float("nan")
            if growth >= 10 or (np.isfinite(ratio) and ratio < 0.05):
                reason = (
                    f"limit point near {load:.4g}{unit}: the structure stiffens no more "
                    f"(response rate grew {growth:.3g}x"
                    + (
                        f", lowest tangent eigenvalue at {ratio:.2g} of its value"
                        if np.isfinite(ratio)
                        else ""
                    )
                    + "); no equilibrium above this load under load control"
                )
            else:
                reason += f"; not a limit point (response rate grew only {growth:.3g}x)"
        out.reason = reason
    out.wall_s = time.perf_counter() - t0
    return out
