"""The catamaran (the DELFIMx surrogate): its parameters and craft interface (`parameters`), its
equations and their Jacobians (`dynamics`), its intrinsic saturation (`saturation`) and its
trims (`trim`). Imports only `nmpc_jax._util` and the craft-free modules of `nmpc_jax.model`."""
