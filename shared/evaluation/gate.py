"""The publish gate of the outer loop: better on the target tasks, not worse beyond noise on any other.

A candidate and its base are evaluated on the same seeds per task (``successes/<task>`` of
``trials/<task>``, as `outer.HarnessEvaluate` reports them). The candidate is published when

- every task was tried on at least `min_trials` seeds (fewer cannot tell a lift from noise: at 6 seeds a
  95% interval spans about 40 points);
- on every target task it succeeds more often than the base (strictly: 0 against 0 is no lift);
- on every other task a one-sided Fisher exact test cannot say it is worse: p(worse) >= `alpha`. A drop
  from 13/20 to 5/20 (p = 0.01) is forgetting; 14/20 to 12/20 (p = 0.37) is noise.

Fisher's test ignores the pairing of seeds; it is the conservative choice and needs only the counts
the registry keeps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from scipy.stats import fisher_exact


@dataclass(frozen=True)
class TaskComparison:
    task: str
    target: bool
    base: tuple[int, int]
    """(successes, trials) of the base"""
    candidate: tuple[int, int]
    p_worse: float
    """one-sided Fisher exact p-value of "the candidate succeeds less often than the base\""""
    passed: bool

    def describe(self) -> str:
        (kb, nb), (kc, nc) = self.base, self.candidate
        kind = "target" if self.target else f"guard, p(worse) {self.p_worse:.3f}"
        return f"{self.task} {kb}/{nb} -> {kc}/{nc} ({kind}): {'ok' if self.passed else 'FAIL'}"


@dataclass(frozen=True)
class Verdict:
    publish: bool
    reason: str
    tasks: tuple[TaskComparison, ...]


def task_counts(scores: Mapping[str, float]) -> dict[str, tuple[int, int]]:
    """task -> (successes, trials) from an evaluation's ``successes/<task>`` and ``trials/<task>``."""
    tasks = [key.removeprefix("successes/") for key in scores if key.startswith("successes/")]
    return {t: (int(scores[f"successes/{t}"]), int(scores[f"trials/{t}"])) for t in tasks if f"trials/{t}" in scores}


def p_worse(base: tuple[int, int], candidate: tuple[int, int]) -> float:
    """One-sided Fisher exact p-value that the candidate's success rate is below the base's."""
    (kb, nb), (kc, nc) = base, candidate
    return float(fisher_exact([[kc, nc - kc], [kb, nb - kb]], alternative="less").pvalue)


def judge(
    base: Mapping[str, float],
    candidate: Mapping[str, float],
    targets: Sequence[str],
    *,
    alpha: float = 0.05,
    min_trials: int = 20,
) -> Verdict:
    if not targets:
        return Verdict(False, "no target task: nothing a candidate must lift", ())
    b, c = task_counts(base), task_counts(candidate)
    missing = sorted(set(targets) - set(c)) or sorted(set(b) ^ set(c))
    if missing:
        return Verdict(False, f"no comparable scores for {missing}", ())
    rows = []
    for task in sorted(c):
        target = task in targets
        p = p_worse(b[task], c[task])
        passed = c[task][0] > b[task][0] if target else p >= alpha
        rows.append(TaskComparison(task, target, b[task], c[task], p, passed))
    few = [r.task for r in rows if min(r.base[1], r.candidate[1]) < min_trials]
    if few:
        return Verdict(False, f"fewer than {min_trials} trials on {few}", tuple(rows))
    ok = all(r.passed for r in rows)
    return Verdict(ok, "; ".join(r.describe() for r in rows), tuple(rows))
