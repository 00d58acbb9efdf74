"""The Otter USV (Fossen's model, 3 DOF): its parameters and craft interface (`parameters`),
its forces, equations and saturation (`forces`) and its trims (`trim`). Imports only
`nmpc_jax._util` and the craft-free modules of `nmpc_jax.model`."""
