"""The outer loop's tasks gate: lift on the target, no forgetting beyond noise elsewhere."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from shared.evaluation.gate import judge, p_worse, task_counts


def scores(**counts: tuple[int, int]) -> dict[str, float]:
    out = {"success_rate": 0.0}
    for task, (k, n) in counts.items():
        out |= {f"successes/{task}": float(k), f"trials/{task}": float(n)}
    return out


def test_the_issue_measurements_are_decided_as_stated() -> None:
    base = scores(near=(7, 30), seen_cube=(14, 20), seen_block=(13, 20))
    # target-only training: lifts the target, forgets block_on_mat (13/20 -> 0/20)
    forgot = judge(base, scores(near=(19, 30), seen_cube=(15, 20), seen_block=(0, 20)), ["near"])
    assert not forgot.publish and "seen_block 13/20 -> 0/20" in forgot.reason and "FAIL" in forgot.reason
    # the plain mix: 13/20 -> 5/20 on a guard task is forgetting too (p ~ 0.01)
    assert not judge(base, scores(near=(10, 30), seen_cube=(14, 20), seen_block=(5, 20)), ["near"]).publish
    # a lift with guard tasks within noise is published
    kept = judge(base, scores(near=(16, 30), seen_cube=(13, 20), seen_block=(11, 20)), ["near"])
    assert kept.publish, kept.reason
    # no lift on the target: 0 against 0 (or equal counts) is not better
    assert not judge(scores(near=(0, 30)), scores(near=(0, 30)), ["near"]).publish


def test_too_few_trials_or_missing_tasks_publish_nothing() -> None:
    few = judge(scores(a=(0, 6)), scores(a=(6, 6)), ["a"])
    assert not few.publish and "fewer than 20 trials" in few.reason
    assert not judge(scores(a=(1, 20)), scores(b=(5, 20)), ["a"]).publish
    assert not judge(scores(a=(1, 20), b=(5, 20)), scores(a=(5, 20)), ["a"]).publish  # a guard task went missing
    untargeted = judge(scores(a=(1, 20)), scores(a=(20, 20)), [])
    assert not untargeted.publish and "no target task" in untargeted.reason


@given(k=st.integers(0, 30), n_extra=st.integers(0, 20))
def test_an_unchanged_guard_task_always_passes(k: int, n_extra: int) -> None:
    n = max(20, k + n_extra)
    v = judge(scores(t=(0, 20), g=(k, n)), scores(t=(1, 20), g=(k, n)), ["t"])
    assert v.publish and p_worse((k, n), (k, n)) >= 0.05


@given(kb=st.integers(0, 20), kc=st.integers(0, 20), drop=st.integers(1, 20))
def test_p_worse_grows_with_the_candidate_successes(kb: int, kc: int, drop: int) -> None:
    lower = max(0, kc - drop)
    assert p_worse((kb, 20), (lower, 20)) <= p_worse((kb, 20), (kc, 20)) + 1e-12


def test_task_counts_read_only_complete_pairs() -> None:
    s = scores(a=(3, 20)) | {"successes/b": 2.0, "score/a": 50.0}
    assert task_counts(s) == {"a": (3, 20)}
