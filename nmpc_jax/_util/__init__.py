"""Helpers every layer may use: frozen pytrees (`pytree`) and the named checks (`checks`)."""
