"""The crafts behind one interface: the protocol and its dispatchers (`craft`), the catamaran
(`catamaran`, `saturation`, `trim`), the Otter (`otter`, `otter_trim`), and the fixed-step
integrators (`integrators`). Imports only `nmpc_jax._util`."""
