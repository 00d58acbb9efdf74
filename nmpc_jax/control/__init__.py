"""Controllers: the interface (`controller`), the NMPC (`nmpc`), the LQR gain-switching
baseline (`baseline`) and the recovery supervisor (`supervisor`)."""
