"""The horizon problems: what one is (`horizon`), the tracking error model (`error_model`),
the cost and its bounds (`cost`), the tracking problem (`problem`), the references
(`reference`), the paths (`path`) and the path-following problem (`path_model`,
`path_window`, `path_problem`), the rollout and AD gradient (`rollout`), the adjoint sweep
(`adjoint`), the objectives a solver minimises (`objective`), the stage linearisations
(`stage_model`, `linearisation`) and the LQR pieces (`lqr`).
Imports only the layers below (`model`, `_util`)."""
