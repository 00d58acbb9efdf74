"""The Otter USV in the horizontal plane: Fossen's model, 3 DOF (surge, sway, yaw).

The Maritime Robotics Otter (L = 2 m, B = 1.08 m, two pontoons, two fixed propellers that can
reverse) as modelled in T. I. Fossen's PythonVehicleSimulator, `vehicles/otter.py` at commit
61a8f411a53b5d666a8b8a4b906df3742e5771c8 (2024-03-11), with `lib/gnc.py` for `Smtrx`,
`Hmtrx`, `m2c`, `Hoerner` and `crossFlowDrag`. Written here from its equations, restricted to
w = p = q = 0 (no heave, roll or pitch): the surge, sway and yaw rows and columns.

Frames and velocities as in `nmpc_jax.model.vector_field` (NED; {B}: x forward, y starboard, r > 0
turns to starboard). ν_r = [u, v, r] is the velocity relative to the water; a constant current ν_f
in {I} enters only through η̇ = J(ψ) ν_r + ν_f. That is otter.py's own form: it integrates
ν̇ = ν̇_c + M⁻¹(…) with ν̇_c = −S(ω)ν_c, i.e. ν̇_r = M⁻¹(…) with every term evaluated at ν_r
(its C_RB depends only on the angular velocity, which the current does not change).

    M ν̇_r = τ(n) − C_RB(ν_r) ν_r − C_A(ν_r) ν_r + D ν_r + N_rr |r| r e₃ + τ_cf(ν_r)

How each number follows from otter.py (ρ = 1025 kg/m³ there for the displacement, g = 9.81):

* Mass. Hull m₀ = 55 kg with its CG at [0.2, 0, −0.2] m, payload m_p = 25 kg at
  r_p = [0.05, 0, −0.35] m: m = 80 kg and the CG r_g = (m₀ r_g0 + m_p r_p)/m =
  [0.153125, 0, −0.246875] m, so x_g = 0.153125 m, y_g = 0.
* Inertia. otter.py's I_g = m₀ diag(R44², R55², R66²) − m₀ S(r_g)² − m_p S(r_p)², with
  R66 = 0.25 L = 0.5 m (−S(a)² = |a|² I − a aᵀ), used as the inertia about the CG:
  I_z = I_g[2, 2] = 55·0.25 + 55·0.153125² + 25·0.05² = 15.102099609375 kg m².
* Rigid body about the origin. M_RB = H(r_g)ᵀ diag(m I₃, I_g) H(r_g), H(r) = [[I, S(r)ᵀ], [0, I]]
  (`Hmtrx`); its surge/sway/yaw block is [[m, 0, −m y_g], [0, m, m x_g], [−m y_g, m x_g,
  I_z + m (x_g² + y_g²)]]: m x_g = 12.25 kg m, M_RB[yaw, yaw] = 16.977880859375 kg m².
* Added mass (otter.py's "best practice"): X_u̇ = −0.1 m₀ = −5.5 kg, Y_v̇ = −1.5 m₀ = −82.5 kg,
  N_ṙ = −1.7 I_g[2, 2] = −25.673569 kg m²; M_A = −diag(X_u̇, Y_v̇, N_ṙ). Hence

      M = M_RB + M_A = [[85.5, 0, 0], [0, 162.5, 12.25], [0, 12.25, 42.651450]].

* Coriolis. C_RB = H(r_g)ᵀ diag(m S(ω), −S(I_g ω)) H(r_g) with ω = [0, 0, r] gives
  C_RB ν_r = [−m (v r + x_g r²), m u r, m x_g u r] (the I_g products of inertia drop out at
  p = q = 0). C_A = m2c(M_A, ν_r) = [[0, −S(M_A,11 ν₁)], [−S(M_A,11 ν₁), −S(M_A,22 ν₂)]] gives
  C_A ν_r = [Y_v̇ v r, −X_u̇ u r, (X_u̇ − Y_v̇) u v] (the last is the Munk moment).
* Linear damping D = diag(X_u, Y_v, N_r): X_u = −24.4 g / U_max with U_max = 6 knots =
  6·0.5144 m/s (24.4 kgf of bollard thrust at top speed), X_u = −77.554432 N s/m;
  Y_v = −M[sway, sway]/T_sway = −162.5 N s/m and N_r = −M[yaw, yaw]/T_yaw = −42.651450 N m s
  with T_sway = T_yaw = 1 s. Nonlinear yaw damping: otter.py subtracts 10 D₆₆ |r| r, i.e.
  N_rr = 10 N_r = −426.51450 N m s².
* Cross-flow drag (strip theory, `crossFlowDrag(L, B_pont, T, ν_r)`): draft
  T = ∇ / (2 C_b B_pont L) with ∇ = m/ρ, C_b = 0.4, B_pont = 0.25 m: T = 0.195122 m;
  C_d = Hoerner(B_pont, T), the 2-D coefficient at B_pont/(2T) = 0.640625 interpolated
  between Hoerner's table points (0.5585, 1.0836) and (0.6464, 0.9986): C_d = 1.0041845;
  ρ = 1026 kg/m³ there. With N strips (N = 20), dx = L/N and x_i = −L/2 + i dx, i = 0…N
  (N + 1 points, each weighted dx, as gnc.py sums them):

      Y_cf = −½ ρ T C_d Σ_i |v + x_i r| (v + x_i r) dx,   N_cf = −½ ρ T C_d Σ_i x_i |…|(…) dx.

* Propellers. n = [n_port, n_starboard] (otter.py's n1 "left", n2 "right", rad/s). Thrust
  T_i = k_pos n_i|n_i| for n_i > 0, k_neg n_i|n_i| otherwise, k_pos = 0.02216/2,
  k_neg = 0.01289/2 N/(rad/s)² (one propeller). Lever arms l1 = −0.395 m (port),
  l2 = +0.395 m (starboard) in y, and τ_N = −l1 T_port − l2 T_stbd:

      τ = [T_port + T_stbd, 0, y_p (T_port − T_stbd)],   y_p = 0.395 m.

  Limits: n_max = √(½·24.4 g / k_pos) = 103.930864 rad/s (half the 24.4 kgf bollard pull per
  propeller), n_min = −√(½·13.6 g / k_neg) = −101.736666 rad/s (13.6 kgf astern).
  Propeller lag ṅ = (n_cmd − n)/T_n, T_n = 0.1 s.
* Restoring forces and the payload's weight have no surge, sway or yaw component at
  z = φ = θ = 0 (G's columns x, y, ψ vanish; the payload gives a pitch moment only).

Model coefficients (`model_coefficients`: what a perturbed plant scales, `perturb_vehicle`,
and what the Monte Carlo campaign draws, one factor each in this order): the hydrodynamic
ones, X_u̇, Y_v̇, N_ṙ (added mass), X_u, Y_v, N_r (linear damping), N_rr (nonlinear yaw
damping), C_d (cross-flow drag), and the thrust coefficients k_pos, k_neg. Not perturbed:
the rigid body (m, x_g, I_z: weighed, not identified), the geometry (L, draft, y_p), ρ, the
limits and T_n (the plant's lag has its own key). The pessimistic signs (`mismatch_signs`):
+1 for the hydrodynamic ones (more added mass, more damping and drag than the model), −1 for
k_pos and k_neg (weaker propellers), as the catamaran's.

The smooth saturation ε (not in otter.py, which clips n hard) is this project's: 0.01 n_max.
Not included: heave, roll, pitch, wind, a wave response of its own (waves enter only as spec
§10's surrogate, `nmpc_jax.model.waves`: `length` = L for the orbital average, the drift force
through `force_acceleration` = M⁻¹τ). The vehicle interface (`nmpc_jax.model.craft`) is
implemented by the methods of `Otter`, backed by its own modules: the forces, equations and
saturation (`nmpc_jax.model.otter.forces`) and the trims (`nmpc_jax.model.otter.trim`).
"""

from __future__ import annotations

import dataclasses
import math
from types import MappingProxyType

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import is_int, is_number, require
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.model.otter.forces import (
    otter_acceleration,
    otter_force_acceleration,
    otter_saturate,
)
from nmpc_jax.model.otter.trim import otter_project_trim, otter_trim, otter_trim_unchecked


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Otter:
    """Parameters of the 3-DOF Otter (SI units, Fossen's signs: added masses and damping < 0).

    Every field but `strips` is a leaf: changing it never recompiles and is differentiable.
    Construction with concrete values validates them (ValueError naming the field).
    """

    m: float  # total mass, hull + payload [kg]
    x_g: float  # CG ahead of the origin [m]
    I_z: float  # yaw inertia about the CG [kg m²]
    X_udot: float  # surge added mass [kg]
    Y_vdot: float  # sway added mass [kg]
    N_rdot: float  # yaw added inertia [kg m²]
    X_u: float  # linear surge damping [N s/m]
    Y_v: float  # linear sway damping [N s/m]
    N_r: float  # linear yaw damping [N m s]
    N_rr: float  # quadratic yaw damping [N m s²]
    L: float  # length of the strips' hull [m]
    draft: float  # draft T [m]
    C_d: float  # Hoerner 2-D cross-flow drag coefficient [-]
    rho: float  # water density in the cross-flow drag [kg/m³]
    y_p: float  # lateral lever arm of each propeller [m]
    k_pos: float  # thrust coefficient ahead, one propeller [N/(rad/s)²]
    k_neg: float  # thrust coefficient astern, one propeller [N/(rad/s)²]
    n_min: float  # lowest propeller speed (astern) [rad/s]
    n_max: float  # highest propeller speed [rad/s]
    T_n: float  # propeller time constant [s]
    eps: float  # smooth-saturation transition length [rad/s]
    strips: int = static(20)  # number of strips N of the cross-flow sum (N + 1 points)

    def __post_init__(self):
        if not any(isinstance(getattr(self, f.name), jax.core.Tracer) for f in _FIELDS):
            validate_otter(self)

    # ---- the vehicle interface (`nmpc_jax.model.craft.Craft`): inputs [n_port, n_stbd] [rad/s].
    # No hand-derived Jacobians: `nmpc_jax.model.craft` takes them by forward-mode AD.

    input_dim = 2
    input_names = ("n_port", "n_stbd")
    # what a perturbed plant scales, in this order (module docstring); k_pos, k_neg weaker
    model_coefficients = (
        "X_udot", "Y_vdot", "N_rdot", "X_u", "Y_v", "N_r", "N_rr", "C_d", "k_pos", "k_neg",
    )  # fmt: skip
    mismatch_signs = MappingProxyType({"k_pos": -1.0, "k_neg": -1.0})

    @property
    def actuator_time_constant(self):
        """T_n: the plant's propeller lag (`nmpc_jax.Plant` uses it unless told another)."""
        return self.T_n

    @property
    def length(self):
        """L: the hull length [m] of the cross-flow strips, and of the waves' orbital average."""
        return self.L

    def acceleration(self, nu_r, n):
        return otter_acceleration(self, nu_r, n)

    def force_acceleration(self, tau):
        """M⁻¹τ for an external force τ = [X, Y, N] in {B} (a wave drift force)."""
        return otter_force_acceleration(self, tau)

    def saturate(self, n):
        return otter_saturate(self, n)

    def actuator_speeds(self, n):
        return jnp.asarray(n)

    def actuator_inputs(self, speeds):
        return jnp.asarray(speeds)

    def actuator_limits(self):
        """Each propeller in [n_min, n_max] (both reverse)."""
        return self.n_min, self.n_max

    def trim_unchecked(self, speed, yaw_rate):
        return otter_trim_unchecked(self, speed, yaw_rate)

    def trim(self, speed, yaw_rate):
        return otter_trim(self, speed, yaw_rate)

    def project_trim(self, trim, diagnostics, xp=jnp):
        return otter_project_trim(self, trim, diagnostics, xp)

    def invalid_commands(self, commands):
        """(K,) bool: commands with a propeller outside [n_min, n_max]."""
        return jnp.any((commands < self.n_min) | (commands > self.n_max), axis=1)

    def validate(self) -> None:
        validate_otter(self)


_FIELDS = [f for f in dataclasses.fields(Otter) if f.name != "strips"]


def validate_otter(p: Otter) -> None:
    """Check the ranges of concrete parameters; raise ValueError naming the first bad field."""
    for f in _FIELDS:
        value = getattr(p, f.name)
        value = value.item() if hasattr(value, "item") and jnp.ndim(value) == 0 else value
        require(is_number(value), f"otter.{f.name}", "must be a finite real number", value)
    require(is_int(p.strips) and p.strips >= 1, "otter.strips", "must be an int ≥ 1", p.strips)

    def need(cond, field, rule):
        require(bool(cond), f"otter.{field}", f"must be {rule}", getattr(p, field))

    for name in ("m", "I_z", "L", "draft", "rho", "y_p", "k_pos", "k_neg", "n_max", "T_n"):
        need(getattr(p, name) > 0, name, "> 0")
    for name in ("X_udot", "Y_vdot", "N_rdot", "X_u", "Y_v", "N_r", "N_rr"):
        need(getattr(p, name) <= 0, name, "≤ 0 (added mass or damping, Fossen's sign)")
    need(p.C_d >= 0, "C_d", "≥ 0")
    need(p.n_min <= 0, "n_min", "≤ 0")
    # M is then positive definite for any x_g: m22 m66 − (m x_g)² = −Y_v̇ m x_g² + m22 (I_z − N_ṙ)
    span = p.n_max - p.n_min
    need(0 < p.eps <= span / 2, "eps", f"in (0, (n_max − n_min)/2 = {span / 2}]")


def otter() -> Otter:
    """The Otter of PythonVehicleSimulator's otter.py (module docstring for each number):
    M = [[85.5, 0, 0], [0, 162.5, 12.25], [0, 12.25, 42.65145]], n ∈ [−101.737, 103.931] rad/s,
    steady surge 3.0864 m/s (6 knots) at n_port = n_stbd = n_max."""
    g, rho_hull = 9.81, 1025.0
    m_hull, m_payload = 55.0, 25.0
    m = m_hull + m_payload
    x_g = (m_hull * 0.2 + m_payload * 0.05) / m
    length, beam_pont = 2.0, 0.25
    r66 = 0.25 * length
    # otter.py's I_g[2, 2]: hull about its radius of gyration, plus the parallel-axis terms
    # m_hull |r_g|²_xy and m_payload |r_p|²_xy (y_g = y_p = 0)
    i_z = m_hull * r66**2 + m_hull * x_g**2 + m_payload * 0.05**2
    m66_rb = i_z + m * x_g**2
    x_udot, y_vdot, n_rdot = -0.1 * m_hull, -1.5 * m_hull, -1.7 * i_z
    u_max = 6 * 0.5144
    draft = (m / rho_hull) / (2 * 0.4 * beam_pont * length)
    # Hoerner's curve between its digitised points bracketing B/(2T) = 0.640625
    (x0, c0), (x1, c1) = (0.5585, 1.0836), (0.6464, 0.9986)
    c_d = c0 + (beam_pont / (2 * draft) - x0) * (c1 - c0) / (x1 - x0)
    k_pos, k_neg = 0.02216 / 2, 0.01289 / 2
    n_max = math.sqrt(0.5 * 24.4 * g / k_pos)
    return Otter(
        m=m,
        x_g=x_g,
        I_z=i_z,
        X_udot=x_udot,
        Y_vdot=y_vdot,
        N_rdot=n_rdot,
        X_u=-24.4 * g / u_max,
        Y_v=-(m - y_vdot) / 1.0,
        N_r=-(m66_rb - n_rdot) / 1.0,
        N_rr=-10.0 * (m66_rb - n_rdot),
        L=length,
        draft=draft,
        C_d=c_d,
        rho=1026.0,
        y_p=0.395,
        k_pos=k_pos,
        k_neg=k_neg,
        n_min=-math.sqrt(0.5 * 13.6 * g / k_neg),
        n_max=n_max,
        T_n=0.1,
        eps=0.01 * n_max,
    )
