"""The crafts behind one interface. Craft-free: the protocol and its dispatchers (`craft`), the
smooth saturation (`saturation`), the trims' shared pieces (`trim`), the kinematics and full
vector field (`vector_field`) and the fixed-step integrators (`integrators`). The crafts, each
a subpackage that imports only those: the catamaran (`catamaran`: `parameters`, `dynamics`,
`saturation`, `trim`) and the Otter (`otter`: `parameters`, `forces`, `trim`). Imports only
`nmpc_jax._util`."""
