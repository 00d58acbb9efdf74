"""LQR about a trim: the linearised error model and the discrete algebraic Riccati equation.

For the LQR gain-switching baseline (one gain per trim, u = −K x) and for a Riccati terminal
weight P. About a trim ξ = [V_c, r_c] with a constant reference (ref_i = ref_{i+1}, so no
re-referencing term), x = 0, u = 0 is an equilibrium of the error model when the predictor's
current ν̂_f is zero, and

    x_{k+1} ≈ A x_k + B u_k,   A = ∂f/∂x (n_x, n_x),   B = ∂f/∂u = [0; I₂] (n_x, 2).

The linearisation is time invariant along the trim: the reference heading ψ_c,i = ψ0 + r_c i T_s
only enters f through the current term J(ψ_e + ψ_c)ᵀ ν̂_f, which vanishes for ν̂_f = 0.

DARE (R SPD, (A, B) stabilisable, (A, Q^½) detectable; the stabilising solution P ⪰ 0):

    P = AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q,   K = (R + BᵀPB)⁻¹ BᵀPA: (2, n_x),

and A − BK is Schur stable; under u = −Kx the cost Σ_k x_kᵀQx_k + u_kᵀRu_k is x_0ᵀPx_0.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.ocp.cost import check_spd
from nmpc_jax.ocp.error_model import StageReference, error_step

_MAX_DOUBLINGS = 64


class DareSolution(NamedTuple):
    """P: (n, n) the stabilising solution (symmetric); residual: ‖DARE(P) − P‖_F / ‖P‖_F;
    change: the relative change ‖H_{k+1} − H_k‖_F / ‖H_{k+1}‖_F of the last doubling step;
    iterations: doubling steps taken; converged: change ≤ tol and everything finite."""

    P: jax.Array
    residual: jax.Array
    change: jax.Array
    iterations: jax.Array
    converged: jax.Array


class LQRGain(NamedTuple):
    """K: (m, n) the gain of u = −K x; P: (n, n) the Riccati solution; the rest as DareSolution."""

    K: jax.Array
    P: jax.Array
    residual: jax.Array
    iterations: jax.Array
    converged: jax.Array


def linearize(prob, trim, psi=0.0):
    """(A, B) = (∂f/∂x, ∂f/∂u) at x = 0, u = 0 of the problem's `error_step` (vehicle,
    sample_time, current, integral) about `trim` (nu: (3,), n: (2,)), with the constant
    reference ref_i = ref_next = (trim.nu, trim.n, psi), by `jax.jacfwd`. A: (n_x, n_x),
    B: (n_x, 2) = [0; I₂]. Independent of psi when prob.current is zero (module docstring)."""
    nu = jnp.asarray(trim.nu)
    return _linearize(prob, nu, jnp.asarray(trim.n, dtype=nu.dtype), jnp.asarray(psi, nu.dtype))


@jax.jit
def _linearize(prob, nu, n, psi):
    ref = StageReference(nu=nu, n=n, psi=psi)

    def f(x, u):
        return error_step(prob.vehicle, prob.sample_time, prob.current, prob.integral, x, u,
                          ref, ref)  # fmt: skip

    x0 = jnp.zeros(prob.state_dim, dtype=nu.dtype)
    u0 = jnp.zeros(prob.input_dim, dtype=nu.dtype)
    return jax.jacfwd(f, argnums=(0, 1))(x0, u0)


def _sym(M):
    return 0.5 * (M + M.T)


def _sda(A, G, H, max_iter, tol):
    """Structure-preserving doubling (Chu, Fan, Lin 2005) for X = AᵀX(I + GX)⁻¹A + H with
    G = BR⁻¹Bᵀ: with W_k = I + G_k H_k,

        A_{k+1} = A_k W_k⁻¹ A_k,   G_{k+1} = G_k + A_k W_k⁻¹ G_k A_kᵀ,
        H_{k+1} = H_k + A_kᵀ H_k W_k⁻¹ A_k,

    H_k → P quadratically (error ~ ρ(A − BK)^(2^(k+1))). Stops at relative change ≤ tol."""
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)

    def cond(state):
        _, _, _, change, k = state
        return (k < max_iter) & (change > tol)

    def body(state):
        Ak, Gk, Hk, _, k = state
        WA_WG = jnp.linalg.solve(eye + Gk @ Hk, jnp.concatenate([Ak, Gk], axis=1))
        WA, WG = WA_WG[:, :n], WA_WG[:, n:]
        H_new = _sym(Hk + Ak.T @ Hk @ WA)
        change = jnp.linalg.norm(H_new - Hk) / jnp.maximum(jnp.linalg.norm(H_new), tiny)
        change = jnp.where(jnp.isfinite(change), change, jnp.inf)
        return Ak @ WA, _sym(Gk + Ak @ WG @ Ak.T), H_new, change, k + 1

    tiny = jnp.finfo(A.dtype).tiny
    init = (A, G, H, jnp.asarray(jnp.inf, A.dtype), jnp.asarray(0, jnp.int32))
    _, _, P, change, k = jax.lax.while_loop(cond, body, init)
    return P, change, k


def _stein(Ac, C):
    """X = AcᵀXAc + C by one Kronecker solve, (I − Acᵀ ⊗ Acᵀ) vec X = vec C (row-major vec);
    O(n⁶), meant for the small n_x (≤ 10) of the error model."""
    n = Ac.shape[0]
    M = jnp.eye(n * n, dtype=Ac.dtype) - jnp.kron(Ac.T, Ac.T)
    return _sym(jnp.linalg.solve(M, C.reshape(-1)).reshape(n, n))


def _gain(A, B, R, P):
    return jnp.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def _dare(A, B, Q, R, max_iter, tol):
    return _sda(A, _sym(B @ jnp.linalg.solve(R, B.T)), Q, max_iter, tol)


@_dare.defjvp
def _dare_jvp(tol, primals, tangents):
    """Implicit derivative at the solution (K held at its optimum, where ∂/∂K vanishes):
    dP = A_cᵀ dP A_c + dQ + KᵀdR K + A_cᵀP dA_c + dA_cᵀP A_c,  A_c = A − BK, dA_c = dA − dB K."""
    A, B, Q, R, max_iter = primals
    dA, dB, dQ, dR, _ = tangents
    P, change, k = _dare(A, B, Q, R, max_iter, tol)
    K = _gain(A, B, R, P)
    Ac = A - B @ K
    X = Ac.T @ P @ (dA - dB @ K)
    dP = _stein(Ac, dQ + K.T @ dR @ K + X + X.T)
    return (P, change, k), (dP, jnp.zeros_like(change), np.zeros(k.shape, jax.dtypes.float0))


@functools.partial(jax.jit, static_argnames=("tol",))
def _solve(A, B, Q, R, max_iter, tol):
    dtype = jnp.result_type(A, B, Q, R)
    A, B = jnp.asarray(A, dtype=dtype), jnp.asarray(B, dtype=dtype)
    Q, R = _sym(jnp.asarray(Q, dtype=dtype)), _sym(jnp.asarray(R, dtype=dtype))
    tol = 1e3 * float(jnp.finfo(dtype).eps) if tol is None else float(tol)
    P, change, k = _dare(A, B, Q, R, jnp.asarray(max_iter, dtype=jnp.int32), tol)
    K = _gain(A, B, R, P)
    residual = jnp.linalg.norm(_sym(A.T @ P @ (A - B @ K) + Q) - P) / jnp.maximum(
        jnp.linalg.norm(P), jnp.finfo(dtype).tiny
    )
    converged = (change <= tol) & jnp.all(jnp.isfinite(P)) & jnp.isfinite(residual)
    return K, DareSolution(P, residual, change, k, converged)


def solve_dare(A, B, Q, R, max_iter: int = _MAX_DOUBLINGS, tol=None) -> DareSolution:
    """The stabilising solution of the DARE (module docstring) by SDA: at most max_iter
    doubling steps, stopping at relative change ≤ tol (a Python float, default 1000 eps).
    A: (n, n), B: (n, m), Q: (n, n) symmetric PSD, R: (m, m) SPD (Q, R symmetrised).
    Pure JAX, jitted, dtype generic; differentiable in A, B, Q, R (forward and reverse
    mode) through the implicit-function derivative of `_dare_jvp`, one Stein solve."""
    return _solve(A, B, Q, R, max_iter, tol)[1]


def dare_operator(A, B, Q, R, P):
    """AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q: (n, n), equal to P at a solution."""
    PB = P @ B
    return _sym(A.T @ P @ A - A.T @ PB @ jnp.linalg.solve(R + B.T @ PB, PB.T @ A) + Q)


def lqr_gain(A, B, Q, R, max_iter: int = _MAX_DOUBLINGS, tol=None) -> LQRGain:
    """The infinite-horizon LQR gain K = (R + BᵀPB)⁻¹ BᵀPA: (m, n) of u = −K x, with P from
    `solve_dare` (shapes and arguments as there)."""
    K, sol = _solve(A, B, Q, R, max_iter, tol)
    return LQRGain(K, sol.P, sol.residual, sol.iterations, sol.converged)


def check_gain(A, B, gain: LQRGain, where: str = "LQR", residual_tol: float = 1e-8) -> float:
    """Host-side check (numpy, outside jit) that raises ValueError, prefixed by `where`, if
    (A, B) is not stabilisable (PBH test on the modes |λ| ≥ 1), the Riccati solve did not
    converge (flag, non-finite P, or residual > residual_tol), or A − BK is not Schur stable.
    Returns the spectral radius ρ(A − BK) < 1."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    scale = max(np.linalg.norm(np.hstack([A, B]), 2), 1e-300)
    eig = np.linalg.eigvals(A)
    for lam in eig[np.abs(eig) >= 1.0 - 1e-9]:
        pbh = np.hstack([A - lam * np.eye(A.shape[0]), B])
        if np.linalg.svd(pbh, compute_uv=False)[-1] <= 1e-9 * scale:
            raise ValueError(
                f"{where}: (A, B) is not stabilisable: the mode λ = {lam:.6g} "
                f"(|λ| = {abs(lam):.6g} ≥ 1) is uncontrollable, so no LQR gain exists"
            )
    P, residual = np.asarray(gain.P), float(gain.residual)
    if not (bool(gain.converged) and np.all(np.isfinite(P)) and residual <= residual_tol):
        raise ValueError(
            f"{where}: the Riccati solve did not converge ({int(gain.iterations)} doubling "
            f"steps, relative residual {residual:.3g})"
        )
    rho = float(np.max(np.abs(np.linalg.eigvals(A - B @ np.asarray(gain.K)))))
    if not rho < 1.0:
        raise ValueError(f"{where}: the closed loop A − BK is not Schur stable (ρ = {rho:.6g})")
    return rho


def trim_gain(prob, trim, Q=None, R=None) -> LQRGain:
    """The LQR gain about `trim` for `prob`'s error model: `linearize` then `lqr_gain`, with
    Q: (n_x, n_x), R: (2, 2) SPD defaulting to prob.weights.Q, prob.weights.R. Checked on the
    host by `check_gain`: raises ValueError naming the trim (speed, yaw rate) if Q, R are bad,
    the pair is not stabilisable, the solve did not converge, or A − BK is not Schur stable.
    With a nonzero prob.current, x = 0 is not an equilibrium and this linearises at ψ_c = 0."""
    where = (f"trim_gain(speed={float(trim.speed):g} m/s, "
             f"yaw_rate={math.degrees(float(trim.yaw_rate)):g} deg/s)")  # fmt: skip
    Q = prob.weights.Q if Q is None else Q
    R = prob.weights.R if R is None else R
    try:
        check_spd("Q", Q, prob.state_dim)
        check_spd("R", R, prob.input_dim)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
    A, B = linearize(prob, trim)
    gain = lqr_gain(A, B, jnp.asarray(Q, dtype=A.dtype), jnp.asarray(R, dtype=A.dtype))
    check_gain(A, B, gain, where)
    return gain
