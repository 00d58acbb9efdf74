"""The solver result codes are a record format: trajectories, Monte Carlo records and their
summaries (`result_codes`, counted over range(N_CODES)) store the integers, so each code keeps
its number and its name, as listed here by hand."""

from __future__ import annotations

import numpy as np

import nmpc_jax as nj

CODES = {"RUNNING": -1, "CONVERGED": 0, "MAX_ITERATIONS": 1, "LINE_SEARCH_FAILED": 2,
         "NONFINITE": 3, "MAX_EVALUATIONS": 4, "SKIPPED": 5}  # fmt: skip


def test_each_result_code_keeps_its_number_and_name():
    got = {k: v for k, v in vars(nj.Result).items() if k.isupper()}
    assert got == CODES
    for name, code in CODES.items():
        assert nj.result_name(code) == name
        assert nj.result_name(np.int32(code)) == name
    assert nj.result_name(6) == "UNKNOWN(6)"
