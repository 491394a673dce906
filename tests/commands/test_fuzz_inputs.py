"""Property test (hypothesis) of issue 15's promise: every mutated scene, shard or proposals file
ends, in every command that reads it (validate, score, feasibility, the fit data path), in a
clean one-line error or a sane output; never a traceback, a hang, a silently accepted broken
file or an unpickled pickle. The mutations and the oracle are in `tests.commands.fuzz`."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.commands.fuzz import Case, cases, run_case

_SETTINGS = dict(deadline=None, database=None, suppress_health_check=list(HealthCheck))


def _check(case: Case, nan_policy: str, dtype: str) -> None:
    with tempfile.TemporaryDirectory(prefix="feax-fuzz-") as d:
        res = run_case(case, Path(d), nan_policy, dtype)
    bad = {cmd: r for cmd, r in res.items() if r[0] not in ("ok", "error")}
    assert not bad, f"{case.target} {case.mutation} ({case.detail}): {bad}"


@settings(max_examples=12, derandomize=True, **_SETTINGS)
@given(case=cases(), nan_policy=st.sampled_from(["raise", "fail"]), dtype=st.sampled_from(["float64", "float32"]))
def test_mutated_files_end_in_a_clean_error_or_a_sane_output(case, nan_policy, dtype):
    _check(case, nan_policy, dtype)


@pytest.mark.slow
@settings(max_examples=500, derandomize=False, **_SETTINGS)
@given(
    case=cases(big=True), nan_policy=st.sampled_from(["raise", "fail"]), dtype=st.sampled_from(["float64", "float32"])
)
def test_many_mutated_files_with_full_size_bombs(case, nan_policy, dtype):
    _check(case, nan_policy, dtype)
