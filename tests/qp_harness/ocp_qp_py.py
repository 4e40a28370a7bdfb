"""Build and call the C stage-wise QP solver through ctypes; reference solvers for tests.

Problem arrays follow the C header (codegen/runtime/ocp_qp.h) but are kept as
numpy arrays in natural (row-major, stage-first) shape here:
A (N,nx,nx), B (N,nx,nu), b (N,nx), Q (N+1,nx,nx), S (N,nu,nx), R (N,nu,nu),
q (N+1,nx), r (N,nu), C[t] (ng_t,nx) for t = 0..N (C[0] empty), lg/ug/w lists
like C, lbu/ubu (N,nu), lbx/ubx (N+1,nx).
"""

from __future__ import annotations

import ctypes
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[2]
RUNTIME = ROOT / "codegen" / "runtime"
HARNESS = Path(__file__).resolve().parent
SOURCES = [RUNTIME / "ocp_qp.c", RUNTIME / "dense.c"]

UG, BOXU, BOXX, ELASTIC = 1, 2, 4, 8
SOLVED, MAX_ITER, INFEASIBLE, NUMERICAL, DEADLINE, ERR_INPUT, ERR_DIMS = 0, 1, 2, 3, 4, -1, -2
HIST_COLS = 5

_dp = ctypes.POINTER(ctypes.c_double)


class Dims(ctypes.Structure):
    _fields_ = [("N", ctypes.c_int), ("nx", ctypes.c_int), ("nu", ctypes.c_int),
                ("ng", ctypes.POINTER(ctypes.c_int)), ("flags", ctypes.c_int)]


class Data(ctypes.Structure):
    _fields_ = [*((n, _dp) for n in ("A", "B", "b", "Q", "S", "R", "q", "r", "C", "lg", "ug", "w",
                                     "lbu", "ubu", "lbx", "ubx")),
                ("rows", ctypes.POINTER(ctypes.c_int)), ("n_rows", ctypes.c_int)]


SOL_FIELDS = ("u", "x", "pi", "s", "lam_lg", "lam_ug", "lam_s", "lam_lbu", "lam_ubu", "lam_lbx",
              "lam_ubx")


class Sol(ctypes.Structure):
    _fields_ = [(n, _dp) for n in SOL_FIELDS]


CLOCK = ctypes.CFUNCTYPE(ctypes.c_double)  # settings.clock: double (*)(void)


class Settings(ctypes.Structure):
    _fields_ = [("max_iter", ctypes.c_int), ("tol_stat", ctypes.c_double),
                ("tol_eq", ctypes.c_double), ("tol_comp", ctypes.c_double),
                ("mu0", ctypes.c_double), ("warm_thr", ctypes.c_double), ("objective", ctypes.c_int),
                ("deadline", ctypes.c_double), ("clock", CLOCK), ("screen", ctypes.c_double),
                ("stall_iter", ctypes.c_int)]


class Stats(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("iter", ctypes.c_int), ("res_stat", ctypes.c_double),
                ("res_eq", ctypes.c_double), ("res_comp", ctypes.c_double),
                ("obj", ctypes.c_double), ("hist", _dp), ("hist_cap", ctypes.c_int),
                ("rows", ctypes.c_int), ("rounds", ctypes.c_int)]


def compile_library(out_dir: Path, extra_sources: list[Path] = (), flags: list[str] = ("-O2",),
                    name: str = "libocpqp.so") -> Path:
    """gcc -fPIC -shared the solver (plus extra sources) into out_dir/name."""
    out = Path(out_dir) / name
    cmd = ["gcc", "-std=c99", *flags, "-Wall", "-Wextra", "-pedantic", "-Werror", "-fPIC",
           "-shared", f"-I{RUNTIME}", *map(str, SOURCES), *map(str, extra_sources), "-o",
           str(out), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out


def load_library(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    lib.csqp_qp_create.restype = ctypes.c_void_p
    lib.csqp_qp_create.argtypes = [ctypes.POINTER(Dims)]
    lib.csqp_qp_free.argtypes = [ctypes.c_void_p]
    lib.csqp_qp_workspace_size.restype = ctypes.c_size_t
    lib.csqp_qp_workspace_size.argtypes = [ctypes.POINTER(Dims)]
    lib.csqp_qp_default_settings.argtypes = [ctypes.POINTER(Settings)]
    lib.csqp_qp_solve.restype = ctypes.c_int
    lib.csqp_qp_feedback_gain.restype = ctypes.c_int
    lib.csqp_qp_feedback_gain.argtypes = [ctypes.c_void_p, ctypes.POINTER(Data), _dp]
    lib.csqp_qp_solve.argtypes = [ctypes.c_void_p, ctypes.POINTER(Data), ctypes.POINTER(Settings),
                                  ctypes.POINTER(Sol), ctypes.POINTER(Sol), ctypes.POINTER(Stats)]
    return lib


@dataclass
class Problem:
    A: np.ndarray
    B: np.ndarray
    b: np.ndarray
    Q: np.ndarray
    S: np.ndarray
    R: np.ndarray
    q: np.ndarray
    r: np.ndarray
    C: list[np.ndarray]
    lg: list[np.ndarray]
    ug: list[np.ndarray] | None = None
    w: list[np.ndarray] | None = None
    lbu: np.ndarray | None = None
    ubu: np.ndarray | None = None
    lbx: np.ndarray | None = None
    ubx: np.ndarray | None = None
    rows: np.ndarray | None = None  # data.rows: flat indices of the rows that may bind

    @property
    def N(self) -> int:
        return self.A.shape[0]

    @property
    def nx(self) -> int:
        return self.A.shape[1]

    @property
    def nu(self) -> int:
        return self.B.shape[2]

    @property
    def ng(self) -> list[int]:
        return [c.shape[0] for c in self.C]

    @property
    def flags(self) -> int:
        return ((UG if self.ug is not None else 0) | (BOXU if self.lbu is not None else 0)
                | (BOXX if self.lbx is not None else 0) | (ELASTIC if self.w is not None else 0))


@dataclass
class Result:
    status: int
    iter: int
    res_stat: float
    res_eq: float
    res_comp: float
    obj: float
    sol: dict[str, np.ndarray]
    hist: np.ndarray = field(default_factory=lambda: np.zeros((0, HIST_COLS)))
    rows: int = 0  # general rows in use at the end (settings.screen)
    rounds: int = 1  # interior-point runs


def _colmajor(blocks: np.ndarray) -> np.ndarray:
    """Stage-stacked matrices (T, rows, cols) -> contiguous column-major blocks."""
    return np.ascontiguousarray(np.transpose(blocks, (0, 2, 1))).ravel()


def pack(prob: Problem) -> dict[str, np.ndarray]:
    """Flat float64 arrays in the C layout (kept alive by the caller)."""
    cat = lambda parts: np.ascontiguousarray(np.concatenate([np.ravel(p) for p in parts]) if parts else np.zeros(0), dtype=float)  # noqa: E731
    arrays = {
        "A": _colmajor(prob.A), "B": _colmajor(prob.B), "b": prob.b.ravel(), "Q": _colmajor(prob.Q),
        "S": _colmajor(prob.S), "R": _colmajor(prob.R), "q": prob.q.ravel(), "r": prob.r.ravel(),
        "C": cat([c.T for c in prob.C]), "lg": cat(prob.lg),
    }
    if prob.ug is not None:
        arrays["ug"] = cat(prob.ug)
    if prob.w is not None:
        arrays["w"] = cat(prob.w)
    for name in ("lbu", "ubu", "lbx", "ubx"):
        if getattr(prob, name) is not None:
            arrays[name] = getattr(prob, name).ravel()
    out = {k: np.ascontiguousarray(v, dtype=float) for k, v in arrays.items()}
    for k in ("C", "lg"):  # ctypes needs a valid pointer even for empty arrays
        if out[k].size == 0:
            out[k] = np.zeros(1)
    return out


def _ptr(a: np.ndarray | None):
    return a.ctypes.data_as(_dp) if a is not None else None


def _data(prob: Problem, arrays: dict[str, np.ndarray]) -> tuple[Data, np.ndarray | None]:
    """The C data struct over `arrays`, and the row list it points into (kept alive by the caller)."""
    data = Data(**{k: _ptr(v) for k, v in arrays.items()})
    rows = None
    if prob.rows is not None:
        rows = np.ascontiguousarray(prob.rows, dtype=np.int32)
        data.rows, data.n_rows = rows.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), rows.size
    return data, rows


class Solver:
    """One C workspace for a fixed problem shape (dims + flags)."""

    def __init__(self, lib: ctypes.CDLL, N: int, nx: int, nu: int, ng: list[int], flags: int):
        self.lib, self.N, self.nx, self.nu, self.flags = lib, N, nx, nu, flags
        self.ng = np.ascontiguousarray(ng, dtype=np.int32)
        self.dims = Dims(N, nx, nu, self.ng.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), flags)
        self.ws = lib.csqp_qp_create(ctypes.byref(self.dims))
        if not self.ws:
            raise ValueError("csqp_qp_create failed (invalid dims)")

    @classmethod
    def for_problem(cls, lib: ctypes.CDLL, prob: Problem) -> "Solver":
        return cls(lib, prob.N, prob.nx, prob.nu, prob.ng, prob.flags)

    def close(self) -> None:
        if self.ws:
            self.lib.csqp_qp_free(self.ws)
            self.ws = None

    def __del__(self):
        self.close()

    def settings(self, **overrides) -> Settings:
        s = Settings()
        self.lib.csqp_qp_default_settings(ctypes.byref(s))
        for k, v in overrides.items():
            setattr(s, k, v)
        return s

    def feedback_gain(self, prob: Problem) -> tuple[int, np.ndarray]:
        """(status, K) with du_0 = K dx_0 (nu x nx) after a solve of prob."""
        arrays = pack(prob)
        data, _rows = _data(prob, arrays)
        K = np.zeros(self.nu * self.nx)
        status = self.lib.csqp_qp_feedback_gain(self.ws, ctypes.byref(data), _ptr(K))
        return status, K.reshape(self.nx, self.nu).T

    def sizes(self) -> dict[str, int]:
        N, nx, nu, ngt = self.N, self.nx, self.nu, int(self.ng.sum())
        return {"u": N * nu, "x": (N + 1) * nx, "pi": N * nx, "s": ngt, "lam_lg": ngt,
                "lam_ug": ngt, "lam_s": ngt, "lam_lbu": N * nu, "lam_ubu": N * nu,
                "lam_lbx": (N + 1) * nx, "lam_ubx": (N + 1) * nx}

    def solve(self, prob: Problem, guess: dict[str, np.ndarray] | None = None,
              hist_cap: int = 0, **settings) -> Result:
        arrays = pack(prob)
        data, _rows = _data(prob, arrays)
        out = {k: np.zeros(n) for k, n in self.sizes().items()}
        sol = Sol(**{k: _ptr(v) for k, v in out.items()})
        guess_arrays = ({k: np.ascontiguousarray(v, dtype=float) for k, v in guess.items()}
                        if guess is not None else None)
        gsol = Sol(**{k: _ptr(v) for k, v in guess_arrays.items()}) if guess_arrays else None
        hist = np.zeros((max(hist_cap, 1), HIST_COLS))
        stats = Stats(hist=_ptr(hist), hist_cap=hist_cap)
        status = self.lib.csqp_qp_solve(self.ws, ctypes.byref(data),
                                        ctypes.byref(self.settings(**settings)),
                                        ctypes.byref(gsol) if gsol else None, ctypes.byref(sol),
                                        ctypes.byref(stats))
        out["u"] = out["u"].reshape(self.N, self.nu)
        out["x"] = out["x"].reshape(self.N + 1, self.nx)
        out["pi"] = out["pi"].reshape(self.N, self.nx)
        return Result(status, stats.iter, stats.res_stat, stats.res_eq, stats.res_comp, stats.obj,
                      out, hist[: min(stats.iter, hist_cap)], stats.rows, stats.rounds)


# ------------------------------------------------------------------ problems

def random_problem(rng: np.random.Generator, N: int = 20, nx: int = 14, nu: int = 7,
                   ng: int = 5, active_fraction: float = 0.3, ug: bool = False,
                   box: bool = False, elastic: bool = False, dt: float = 0.05) -> Problem:
    """Arm-like QP: double-integrator joints plus coupling noise, Gauss-Newton
    (rank-deficient) state cost, state rows C_t with about active_fraction
    of them active at the optimum."""
    nq = nx // 2
    A = np.zeros((N, nx, nx))
    B = np.zeros((N, nx, nu))
    for t in range(N):
        A[t] = np.eye(nx) + 0.02 * rng.standard_normal((nx, nx))
        A[t, :nq, nq:2 * nq] += dt * np.eye(nq)
        B[t] = 0.05 * rng.standard_normal((nx, nu))
        B[t, nq:2 * nq, :min(nu, nq)] += dt * np.eye(nq, min(nu, nq))
    b = 0.01 * rng.standard_normal((N, nx))
    # Gauss-Newton stage Hessian [R S; S' Q] = J'J + reg with a 6-row residual J
    Jx = rng.standard_normal((N + 1, 6, nx))
    Ju = 0.1 * rng.standard_normal((N + 1, 6, nu))
    Q = np.einsum("tki,tkj->tij", Jx, Jx) + 1e-3 * np.eye(nx)
    R = np.einsum("tki,tkj->tij", Ju, Ju)[:N] + 0.1 * np.eye(nu)
    S = np.einsum("tki,tkj->tij", Ju, Jx)[:N]
    Q[0] = 0.0
    S[0] = 0.0
    q = rng.standard_normal((N + 1, nx))
    q[0] = 0.0
    r = rng.standard_normal((N, nu))
    prob = Problem(A, B, b, Q, S, R, q, r, C=[np.zeros((0, nx))], lg=[np.zeros(0)])
    u_free, x_free, _ = unconstrained_solution(prob)
    # a feasible point: the unconstrained optimum with perturbed inputs
    u_max = max(0.8 * np.abs(u_free).max(), 0.1) if box else np.inf
    x_feas = np.zeros_like(x_free)
    for t in range(N):
        u_feas = np.clip(u_free[t] + rng.standard_normal(nu), -u_max, u_max)
        x_feas[t + 1] = A[t] @ x_feas[t] + B[t] @ u_feas + b[t]
    for t in range(1, N + 1):
        C = rng.standard_normal((ng, nx))
        gap = C @ (x_feas[t] - x_free[t])
        # rows that cut off the unconstrained optimum but keep x_feas: active
        active = (gap > 0) & (rng.random(ng) < 2 * active_fraction)
        lo = np.where(active, C @ x_free[t] + (0.3 + 0.6 * rng.random(ng)) * gap,
                      np.minimum(C @ x_free[t], C @ x_feas[t]) - 0.5 - rng.random(ng))
        prob.C.append(C)
        prob.lg.append(lo)
    if ug:
        prob.ug = [np.maximum(lg, c @ xf) + 0.5 + rng.random(lg.shape)
                   for lg, c, xf in zip(prob.lg, prob.C, x_feas)]
    if box:
        prob.lbu = np.full((N, nu), -u_max)
        prob.ubu = np.full((N, nu), u_max)
        prob.lbx = np.full((N + 1, nx), -np.inf)
        prob.ubx = np.full((N + 1, nx), np.inf)
        cut = x_free[1:, 0] > x_feas[1:, 0]  # bound x[0] between both points
        prob.ubx[1:, 0] = np.where(cut, 0.5 * (x_free[1:, 0] + x_feas[1:, 0]), np.inf)
    if elastic:
        prob.w = [np.full(c.shape[0], 10.0) for c in prob.C]
    return prob


def unconstrained_solution(prob: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Equality-constrained LQ solve by a dense KKT system: (u (N,nu), x (N+1,nx), pi (N,nx))."""
    P, qv, Aeq, beq = _cost_and_dynamics(prob, with_slacks=False)
    n, me = P.shape[0], Aeq.shape[0]
    K = np.block([[P.toarray(), Aeq.T.toarray()], [Aeq.toarray(), np.zeros((me, me))]])
    z = np.linalg.solve(K, np.concatenate([-qv, beq]))
    u, x = split_primal(prob, z[:n])
    return u, x, z[n:].reshape(prob.N, prob.nx)


def _iu(prob: Problem, t: int) -> int:
    return t * prob.nu


def _ix(prob: Problem, t: int) -> int:
    return prob.N * prob.nu + (t - 1) * prob.nx


def split_primal(prob: Problem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    N, nx, nu = prob.N, prob.nx, prob.nu
    u = z[: N * nu].reshape(N, nu)
    x = np.vstack([np.zeros((1, nx)), z[N * nu: N * (nu + nx)].reshape(N, nx)])
    return u, x


def _cost_and_dynamics(prob: Problem, with_slacks: bool):
    """Sparse cost (P, q) and dynamics rows x_{t+1} - A x_t - B u_t = b_t over
    z = [u_0..u_{N-1}, x_1..x_N, s]."""
    N, nx, nu = prob.N, prob.nx, prob.nu
    ngt = sum(prob.ng)
    n = N * (nu + nx) + (ngt if with_slacks else 0)
    P = sp.lil_matrix((n, n))
    qv = np.zeros(n)
    for t in range(N):
        iu = _iu(prob, t)
        P[iu:iu + nu, iu:iu + nu] = prob.R[t]
        qv[iu:iu + nu] = prob.r[t]
        if t > 0:
            ix = _ix(prob, t)
            P[iu:iu + nu, ix:ix + nx] = prob.S[t]
            P[ix:ix + nx, iu:iu + nu] = prob.S[t].T
    for t in range(1, N + 1):
        ix = _ix(prob, t)
        P[ix:ix + nx, ix:ix + nx] = prob.Q[t]
        qv[ix:ix + nx] = prob.q[t]
    if with_slacks:
        qv[N * (nu + nx):] = np.concatenate(prob.w)
    Aeq = sp.lil_matrix((N * nx, n))
    for t in range(N):
        rows = slice(t * nx, (t + 1) * nx)
        ixn = _ix(prob, t + 1)
        Aeq[rows, ixn:ixn + nx] = np.eye(nx)
        iu = _iu(prob, t)
        Aeq[rows, iu:iu + nu] = -prob.B[t]
        if t > 0:
            ix = _ix(prob, t)
            Aeq[rows, ix:ix + nx] = -prob.A[t]
    return P.tocsc(), qv, Aeq.tocsc(), prob.b.ravel().copy()


def solve_osqp(prob: Problem) -> dict[str, np.ndarray | float | str]:
    """Reference solution with OSQP at tight tolerances and polishing."""
    import osqp

    N, nx, nu = prob.N, prob.nx, prob.nu
    elastic = prob.w is not None
    ngt = sum(prob.ng)
    P, qv, Aeq, beq = _cost_and_dynamics(prob, elastic)
    n = P.shape[0]
    rows, lo, hi = [Aeq], [beq], [beq]
    G = sp.lil_matrix((ngt, n))
    off = 0
    for t in range(1, N + 1):
        ng, ix = prob.ng[t], _ix(prob, t)
        G[off:off + ng, ix:ix + nx] = prob.C[t]
        off += ng
    if elastic:
        G[:, N * (nu + nx):] = sp.eye(ngt)
    rows.append(G.tocsc())
    lo.append(np.concatenate(prob.lg))
    hi.append(np.concatenate(prob.ug) if prob.ug is not None else np.full(ngt, np.inf))
    if elastic:
        rows.append(sp.hstack([sp.csc_matrix((ngt, N * (nu + nx))), sp.eye(ngt)]))
        lo.append(np.zeros(ngt))
        hi.append(np.full(ngt, np.inf))
    if prob.lbu is not None:
        rows.append(sp.eye(N * nu, n))
        lo.append(prob.lbu.ravel())
        hi.append(prob.ubu.ravel())
    if prob.lbx is not None:
        rows.append(sp.eye(N * nx, n, k=N * nu))
        lo.append(prob.lbx[1:].ravel())
        hi.append(prob.ubx[1:].ravel())
    Acon = sp.vstack(rows).tocsc()
    solver = osqp.OSQP()
    solver.setup(sp.triu(P).tocsc(), qv, Acon, np.concatenate(lo), np.concatenate(hi),
                 eps_abs=1e-9, eps_rel=1e-9, eps_prim_inf=1e-9, eps_dual_inf=1e-9,
                 polishing=True, max_iter=200000, verbose=False, polish_refine_iter=10)
    res = solver.solve(raise_error=False)
    z = res.x
    u, x = split_primal(prob, z) if z is not None else (None, None)
    obj = res.info.obj_val
    return {"status": res.info.status, "u": u, "x": x, "obj": obj,
            "s": z[N * (nu + nx):] if (elastic and z is not None) else None}


def kkt_residual(prob: Problem, sol: dict[str, np.ndarray]) -> dict[str, float]:
    """Residuals of the QP optimality conditions for a returned primal-dual
    point, written independently of the C code from the convention in ocp_qp.h."""
    N, nx, nu = prob.N, prob.nx, prob.nu
    u, x, pi = sol["u"], sol["x"], sol["pi"]
    offs = np.cumsum([0] + prob.ng)
    lam_g = sol["lam_lg"] - (sol["lam_ug"] if prob.ug is not None else 0.0)
    stat = 0.0
    for t in range(N):
        ru = prob.R[t] @ u[t] + prob.r[t] + prob.B[t].T @ pi[t]
        if t > 0:
            ru += prob.S[t] @ x[t]
        if prob.lbu is not None:
            ru -= sol["lam_lbu"][t * nu:(t + 1) * nu] - sol["lam_ubu"][t * nu:(t + 1) * nu]
        stat = max(stat, np.abs(ru).max())
    for t in range(1, N + 1):
        rx = prob.Q[t] @ x[t] + prob.q[t] - pi[t - 1] - prob.C[t].T @ lam_g[offs[t]:offs[t + 1]]
        if t < N:
            rx += prob.S[t].T @ u[t] + prob.A[t].T @ pi[t]
        if prob.lbx is not None:
            rx -= sol["lam_lbx"][t * nx:(t + 1) * nx] - sol["lam_ubx"][t * nx:(t + 1) * nx]
        stat = max(stat, np.abs(rx).max())
    s = sol["s"] if prob.w is not None else np.zeros(offs[-1])
    if prob.w is not None:
        stat = max(stat, np.abs(np.concatenate(prob.w) - sol["lam_lg"] - sol["lam_s"]).max())
    dyn = max(np.abs(prob.A[t] @ x[t] + prob.B[t] @ u[t] + prob.b[t] - x[t + 1]).max()
              for t in range(N))
    cx = np.concatenate([prob.C[t] @ x[t] for t in range(N + 1)]) + s
    lg = np.concatenate(prob.lg)
    viol = [np.maximum(lg - cx, 0.0)]
    comp = [np.abs(sol["lam_lg"] * np.where(np.isfinite(lg), cx - lg, 0.0))]
    lams = [sol["lam_lg"]]
    if prob.ug is not None:
        ug = np.concatenate(prob.ug)
        cx0 = cx - s
        viol.append(np.maximum(cx0 - ug, 0.0))
        comp.append(np.abs(sol["lam_ug"] * np.where(np.isfinite(ug), ug - cx0, 0.0)))
        lams.append(sol["lam_ug"])
    if prob.w is not None:
        viol.append(np.maximum(-s, 0.0))
        comp.append(np.abs(sol["lam_s"] * s))
        lams.append(sol["lam_s"])
    for lo_name, hi_name, v in (("lbu", "ubu", u), ("lbx", "ubx", x)):
        lo, hi = getattr(prob, lo_name), getattr(prob, hi_name)
        if lo is None:
            continue
        start = 1 if lo_name == "lbx" else 0
        vv, lo, hi = v[start:].ravel(), lo[start:].ravel(), hi[start:].ravel()
        llo = sol[f"lam_{lo_name}"][start * v.shape[1]:]
        lhi = sol[f"lam_{hi_name}"][start * v.shape[1]:]
        viol += [np.maximum(lo - vv, 0.0), np.maximum(vv - hi, 0.0)]
        comp += [np.abs(llo * np.where(np.isfinite(lo), vv - lo, 0.0)),
                 np.abs(lhi * np.where(np.isfinite(hi), hi - vv, 0.0))]
        lams += [llo, lhi]
    return {"stat": stat, "dyn": dyn, "viol": max(np.max(v, initial=0.0) for v in viol),
            "comp": max(np.max(c, initial=0.0) for c in comp),
            "lam_min": min(np.min(l, initial=0.0) for l in lams)}  # noqa: E741


def write_problem(prob: Problem, path: Path) -> None:
    """Binary problem file for qp_selftest.c: int32 header then float64 arrays."""
    arrays = pack(prob)
    head = np.array([0x5153, prob.N, prob.nx, prob.nu, prob.flags, *prob.ng], dtype=np.int32)
    names = ["A", "B", "b", "Q", "S", "R", "q", "r", "C", "lg"]
    names += [n for n, f in (("ug", UG), ("w", ELASTIC)) if prob.flags & f]
    names += ["lbu", "ubu"] if prob.flags & BOXU else []
    names += ["lbx", "ubx"] if prob.flags & BOXX else []
    with open(path, "wb") as f:
        f.write(head.tobytes())
        for n in names:
            a = arrays[n][: sum(prob.ng) * prob.nx] if n == "C" else arrays[n]
            f.write(np.ascontiguousarray(a, dtype="<f8").tobytes())


def compile_selftest(out_dir: Path, flags: list[str] = ("-O2", "-g")) -> Path:
    """The memory-check driver, with malloc/calloc/realloc wrapped for counting."""
    out = Path(out_dir) / "qp_selftest"
    cmd = ["gcc", "-std=c99", *flags, "-Wall", "-Wextra", "-pedantic", "-Werror", f"-I{RUNTIME}",
           *map(str, SOURCES), str(HARNESS / "qp_selftest.c"), "-o", str(out),
           "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc", "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out
