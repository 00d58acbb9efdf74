"""Simulation: the plant (`plant`), the jitted closed loop (`closed_loop`), batched loops
(`batch`), the wall-clock runner (`realtime`) and compiled host calls (`host`)."""
