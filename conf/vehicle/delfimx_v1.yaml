# Version 1 of the project's surrogate DELFIMx (l = 0.75 m, N_r = -420 N m s), superseded by
# conf/vehicle/delfimx.yaml. Kept as the case of a reference the craft cannot fly: under the
# paper's current part of the paper's full circle needs a reversed propeller. These numbers must
# equal nmpc_jax.delfimx_v1(). Select it with `vehicle=delfimx_v1`.
name: delfimx_v1
m: 400.0          # mass [kg]
I_z: 326.0        # yaw inertia [kg m^2]
X_udot: -47.0     # surge added mass [kg] (Soding formula)
Y_vdot: -160.0    # sway added mass [kg] (assumed 0.4 m)
N_rdot: -163.0    # yaw added inertia [kg m^2] (strip estimate Y_vdot L^2/12)
X_u: -0.5         # [N s/m]
X_uu: -23.1       # [N s^2/m^2]
Y_v: -926.0       # [N s/m]
Y_vv: -900.0      # [N s^2/m^2]
N_r: -420.0       # [N m s] (version 1)
N_rr: -1200.0     # [N m s^2]
l: 0.75           # half distance between the propellers [m] (version 1)
k_T: 4.6e-3       # thrust coefficient [N/(rad/s)^2]
n_max: 120.0      # per-propeller speed limit [rad/s]
n_c_min: 10.0     # minimum common mode [rad/s]
n_c_max: 120.0    # maximum common mode [rad/s]
eps: 1.2          # smooth-saturation transition length, 0.01 n_max [rad/s]
