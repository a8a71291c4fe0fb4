"""The task-independent validity screen (paper Sec. "Data Preprocessing Pipeline").

`screen_episode` runs every check on one `EpisodeDigest` and returns its findings. A finding with
step spans marks those steps unusable; one without spans condemns the whole episode (a missing
channel, an unreadable instruction, actions that lag the state). An episode whose unusable steps
exceed ``max_invalid_fraction`` is removed as well. The screen never reads the generator's ground
truth: only what a real logger would have recorded.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from services.central_learner.curation import kinematics as kin
from services.central_learner.curation import visual as vis
from services.central_learner.curation.crossmodal import instruction_names_object
from services.central_learner.curation.digest import EpisodeDigest
from services.central_learner.curation.manifest import Finding, Reason, merge_spans, span_length, spans_from_mask
from services.central_learner.curation.reference import CorpusReference, episode_lag_fit, words
from shared.recording import schema as fmt

B = NDArray[np.bool_]


@dataclass(frozen=True)
class ScreenConfig:
    """Thresholds of the validity screen. Physical ones are per native block kind, per control step."""

    min_steps: int = 8
    max_invalid_fraction: float = 0.5
    """Remove an episode when more than this share of its steps is unusable."""
    gap_factor: float = 1.5
    """A log-time step longer than this many control periods is a gap."""
    skew_factor: float = 0.5
    """A channel whose log time differs from the state's by more than this many periods is out of step."""
    black_level: float = 12.0
    """A frame whose 99th-percentile luminance is below this (0..255) is black."""
    blur_ratio: float = 0.15
    """A frame less sharp than this fraction of the view's corpus median is blurred."""
    noise_ratio: float = 20.0
    """A frame rougher than this multiple of the view's corpus median (floored at 1 level) is
    corrupted (noise); rendered and camera frames are smooth almost everywhere."""
    novelty_level: float = 40.0
    """Mean absolute intensity by which a frame departs from both neighbours beyond their own difference."""
    frozen_steps: int = 3
    """A view that repeats its previous frame this many steps in a row ..."""
    frozen_depth_share: float = 0.002
    frozen_camera_motion: float = 0.6
    """... while the view's depth moves (this share of pixels per step moving >= 5 mm) or its camera
    moves this far (units of 1 cm / 0.02 rad) make a frozen view. Generated data: natural repeats
    reach 0.0003 and 0.33, frozen ones start at 0.007 and 1.2."""
    static_steps: int = 8
    """State and every view repeat the previous step this many steps in a row: a stall."""
    inactivity_s: float = 4.0
    """Every block slower than `still_speed` for this long is prolonged inactivity."""
    still_speed: Mapping[str, float] = field(
        default_factory=lambda: {"joints": 0.02, "gripper": 0.02, "points": 0.005, "position": 0.005, "rotation": 0.02}
    )
    spike: Mapping[str, float] = field(
        default_factory=lambda: {"joints": 0.6, "points": 0.06, "position": 0.12, "rotation": 0.9}
    )
    """A value that jumps this far from both neighbours (and back) in one step is an extreme value.
    Grippers are left out: their commands are step functions, and their range is narrow enough that
    `value_range` catches a wild one."""
    value_range: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: {
            "joints": (-2 * np.pi, 2 * np.pi),
            "gripper": (-0.05, 1.05),
            "points": (-0.3, 0.3),
            "position": (-3.0, 3.0),
            "rotation": (-3.3, 3.3),
        }
    )
    max_lag: int = 10
    lag_tolerance: int = 2
    """Best lag this many steps away from the corpus's (and clearly better) is an action-state lag."""
    lag_gain: float = 0.5
    """... clearly better: its error is below this fraction of the error at the corpus lag."""
    mismatch_ratio: float = 5.0
    """Tracking error above this multiple of the corpus's is an action-state mismatch."""
    min_words: int = 2
    known_word_share: float = 0.5
    """At least this share of an instruction's words must occur in other episodes' instructions."""
    vocabulary_min_episodes: int = 5


@dataclass(frozen=True)
class ScreenResult:
    findings: tuple[Finding, ...]
    invalid_spans: tuple[tuple[int, int], ...]
    removed_by: tuple[Finding, ...]
    """Empty when the episode passes."""

    @property
    def passed(self) -> bool:
        return not self.removed_by


def _finding(reason: Reason, detail: str, mask: B | None = None) -> Finding:
    return Finding(reason=reason, detail=detail, spans=() if mask is None else spans_from_mask(mask))


def _steps_text(mask: B) -> str:
    idx = np.flatnonzero(mask)
    head = ", ".join(str(i) for i in idx[:6])
    return f"steps {head}{' ...' if len(idx) > 6 else ''} ({len(idx)})"


# ------------------------------------------------------------------------------------ data structure


def check_schema(d: EpisodeDigest, cfg: ScreenConfig) -> list[Finding]:
    out: list[Finding] = []
    if d.missing_channels:
        out.append(_finding("schema", f"missing channels {', '.join(d.missing_channels)}"))
    if d.status != "complete":
        out.append(_finding("schema", f"recording status {d.status!r}: the writer never closed it normally"))
    if d.num_steps < cfg.min_steps:
        out.append(_finding("schema", f"{d.num_steps} steps, fewer than {cfg.min_steps}"))
    if d.outcome is None:
        out.append(_finding("schema", "no episode outcome record"))
    required = [fmt.STATE_TOPIC, fmt.ACTION_TOPIC, *(fmt.rgb_topic(v) for v in d.meta.views)]
    absent = np.zeros(d.num_steps, dtype=bool)
    for topic in required:
        if topic in d.timestamps:
            absent |= d.timestamps[topic] < 0
    if absent.any():
        out.append(_finding("schema", f"messages missing or malformed at {_steps_text(absent)}", absent))
    elif d.issues and not d.missing_channels:
        out.append(_finding("schema", "; ".join(d.issues[:3])))
    progress = d.progress.astype(np.float64)
    bad_progress = ~np.isfinite(progress) | (progress < -1e-6) | (progress > 1 + 1e-6)
    if d.num_steps and bad_progress.all() and fmt.SUBTASK_TOPIC not in d.missing_channels:
        out.append(_finding("schema", "task progress annotation outside [0, 1] at every step"))
    return out


def check_language(d: EpisodeDigest, ref: CorpusReference, cfg: ScreenConfig) -> list[Finding]:
    texts = [text for _, text in d.language_changes] or [d.language]
    for text in texts:
        w = words(text)
        if not text.strip():
            return [_finding("language", "empty instruction")]
        if len(w) < cfg.min_words:
            return [_finding("language", f"instruction {text!r} has fewer than {cfg.min_words} words")]
        if ref.episodes >= cfg.vocabulary_min_episodes:
            # A word used by this episode alone (count 1) is unknown to the corpus.
            known = np.mean([ref.word_episodes.get(x, 0) >= 2 for x in w])
            if known < cfg.known_word_share:
                return [_finding("language", f"instruction {text!r}: only {known:.0%} of its words are known")]
    return []


def check_timestamps(d: EpisodeDigest, cfg: ScreenConfig) -> list[Finding]:
    clock = d.timestamps.get(fmt.STATE_TOPIC)
    if clock is None or d.num_steps < 2:
        return []
    period = d.meta.dt * 1e9
    out: list[Finding] = []
    present = clock >= 0
    t = clock.astype(np.float64)
    step = np.diff(t)
    both = present[1:] & present[:-1]
    backwards = np.zeros(d.num_steps, dtype=bool)
    backwards[1:] = both & (step <= 0)
    if backwards.any():
        out.append(_finding("timestamps", f"log time not increasing at {_steps_text(backwards)}", backwards))
    gap = np.zeros(d.num_steps, dtype=bool)
    gap[1:] = both & (step > cfg.gap_factor * period)
    if gap.any():
        worst = float(np.max(step[gap[1:]]) / period)
        out.append(_finding("timestamps", f"gap of up to {worst:.1f} periods before {_steps_text(gap)}", gap))
    skewed = np.zeros(d.num_steps, dtype=bool)
    for topic, times in d.timestamps.items():
        if topic == fmt.STATE_TOPIC or len(times) != d.num_steps:
            continue
        ok = present & (times >= 0)
        skewed |= ok & (np.abs(times.astype(np.float64) - t) > cfg.skew_factor * period)
    if skewed.any():
        out.append(_finding("timestamps", f"channels out of step with the state at {_steps_text(skewed)}", skewed))
    return out


# ------------------------------------------------------------------------------------ visual quality


def _run_edges(mask: B) -> list[tuple[int, int]]:
    """Half-open (start, end) of every run of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _frozen_view(d: EpisodeDigest, view: str, runs: B, cfg: ScreenConfig) -> B:
    """The repeated frames of ``runs`` (runs of repeats in one view) that should have changed.

    Two witnesses from the same camera: its pose (a camera that moved always sees a new image) and
    its depth channel (the scene moved in front of it while the colour image stood still). Without
    either, a still camera may legitimately see nothing move (the wrist camera of an idle arm), so
    the run is not judged."""
    depth = d.depth_change.get(view)
    cam = d.camera_motion.get(view)
    out = np.zeros(d.num_steps, dtype=bool)
    for start, end in _run_edges(runs):
        moved = cam is not None and len(cam) == d.num_steps and np.nansum(cam[start:end]) > cfg.frozen_camera_motion
        seen = depth is not None and len(depth) == d.num_steps and np.mean(depth[start:end]) > cfg.frozen_depth_share
        out[start:end] = bool(moved or seen)
    return out


def _dilate(mask: B) -> B:
    """``mask`` grown by one step on each side."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    return out


def stalled_steps(d: EpisodeDigest, cfg: ScreenConfig) -> B:
    """Steps that repeat the previous one in state and every view, in runs of at least
    ``static_steps``: the recording stalled (or the world froze) there."""
    if not d.frames:
        return np.zeros(d.num_steps, dtype=bool)  # without video a still state is inactivity's business
    # Not the action: a stalled robot holds a new target (its current pose) from the first copy on.
    # An unmeasured state (a pose never found) repeats NaN, which is not a stall.
    identical = kin.identical_steps(d.state) & np.isfinite(d.state).any(axis=1)
    for st in d.frames.values():
        if len(st.change) == d.num_steps:
            identical &= vis.frozen_frames(st, level=0.01)
    return vis.runs(identical, cfg.static_steps)


def check_visual(d: EpisodeDigest, ref: CorpusReference, cfg: ScreenConfig) -> list[Finding]:
    out: list[Finding] = []
    kinds: tuple[Reason, ...] = ("black_frames", "blurred_frames", "corrupted_frames", "frozen_frames")
    masks = {r: np.zeros(d.num_steps, dtype=bool) for r in kinds}
    views: dict[Reason, set[str]] = {r: set() for r in kinds}
    stalled = stalled_steps(d, cfg)  # a stall repeats every view; the motion check reports it
    for view, st in d.frames.items():
        if len(st.brightness) != d.num_steps:
            continue
        black = vis.black_frames(st, cfg.black_level)
        sharp = ref.sharpness.get((d.meta.embodiment, view))
        rough = ref.roughness.get((d.meta.embodiment, view), 0.0)
        found: dict[Reason, B] = {"black_frames": black}
        found["corrupted_frames"] = vis.corrupted_frames(st, rough, cfg.noise_ratio, cfg.novelty_level, black)
        if sharp is not None and sharp > 0:
            found["blurred_frames"] = vis.blurred_frames(st, sharp, cfg.blur_ratio, black)
        frozen = vis.runs(vis.frozen_frames(st, level=0.01) & ~black & ~stalled, cfg.frozen_steps)
        if frozen.any():
            found["frozen_frames"] = _frozen_view(d, view, frozen, cfg)
        for reason, mask in found.items():
            if mask.any():
                masks[reason] |= mask
                views[reason].add(view)
    for reason, mask in masks.items():
        if mask.any():
            out.append(_finding(reason, f"{', '.join(sorted(views[reason]))} view: {_steps_text(mask)}", mask))
    return out


# ------------------------------------------------------------------------------- state-action checks


def check_motion(d: EpisodeDigest, ref: CorpusReference, cfg: ScreenConfig) -> list[Finding]:
    out: list[Finding] = []
    if d.state.shape != d.action.shape or d.num_steps < cfg.min_steps:
        return out
    emb = d.meta.embodiment
    blocks = kin.blocks(emb)
    human = d.source == "human"

    static = stalled_steps(d, cfg)
    if static.any():
        out.append(_finding("static_segment", f"state and video frozen at {_steps_text(static)}", static))

    still = kin.still_steps(d.state, blocks, cfg.still_speed, d.fs)
    idle = vis.runs(still, round(cfg.inactivity_s * d.fs)) & ~static
    if idle.any() and fmt.STATE_TOPIC not in d.missing_channels:
        out.append(_finding("inactivity", f"no motion for {idle.sum() / d.fs:.1f} s at {_steps_text(idle)}", idle))

    extreme = np.zeros(d.num_steps, dtype=bool)
    named: set[str] = set()
    fit = episode_lag_fit(d, cfg.max_lag)
    # The episode's own lag: a lagged log must not make every action look unfollowed (the lag check
    # reports the lag itself).
    lag = fit.best if fit is not None else ref.lag.get((emb, d.control_interface), 1)
    have = {n: t not in d.missing_channels for n, t in (("state", fmt.STATE_TOPIC), ("action", fmt.ACTION_TOPIC))}
    for name, x in (("state", d.state), ("action", d.action)):
        if not have[name]:
            continue
        bad = kin.non_finite(x, allow_missing_blocks=human, embodiment=emb)
        for b in blocks:
            low, high = cfg.value_range[b.kind]
            bad_b = kin.out_of_range(x, b, low, high)
            if b.kind in cfg.spike and name == "action" and have["state"]:
                spike = cfg.spike[b.kind]
                bad_b |= kin.action_spikes(d.state, d.action, b, spike, lag, without_state=not human)
            elif b.kind in cfg.spike and not (name == "state" and human):
                # A robot's measured state cannot jump (inertia); a human pose estimate can, and its
                # glitches are what pose confidence (routing) is for.
                bad_b |= kin.spike_steps(x, b, cfg.spike[b.kind])
            if bad_b.any():
                named.add(f"{name} {b.name}")
            bad |= bad_b
        extreme |= bad
    # A stall breaks action-state agreement at its two ends; the stall finding covers those steps.
    extreme &= ~_dilate(static)
    if extreme.any():
        where = "; ".join(sorted(named)) or "non-finite values"
        out.append(_finding("extreme_values", f"{where}: {_steps_text(extreme)}", extreme))

    key = (emb, d.control_interface)
    if fit is not None and key in ref.lag:
        expected = ref.lag[key]
        at_ref = fit.at(expected)
        if abs(fit.best - expected) >= cfg.lag_tolerance and fit.error.min() < cfg.lag_gain * at_ref:
            detail = f"state follows the action at lag {fit.best} steps, the corpus at {expected}"
            out.append(_finding("action_state_mismatch", detail))
        elif at_ref > cfg.mismatch_ratio * max(ref.tracking_error[key], 1e-9):
            detail = f"tracking error {at_ref:.3f}, {at_ref / ref.tracking_error[key]:.1f}x the corpus's"
            out.append(_finding("action_state_mismatch", detail))
    return out


# ----------------------------------------------------------------------------- cross-modal consistency


def check_instruction(d: EpisodeDigest, ref: CorpusReference) -> list[Finding]:
    moved = d.outcome.moved_object if d.outcome is not None else None
    if not moved:
        return []
    attributes = d.meta.object_attributes.get(moved.rsplit("/", maxsplit=1)[-1], {})
    spoken = {w for w, n in ref.word_episodes.items() if n >= 2}
    if not instruction_names_object(d.language, moved, attributes, spoken):
        return [_finding("instruction_mismatch", f"instruction {d.language!r} does not name the moved {moved!r}")]
    return []


# ------------------------------------------------------------------------------------------ together


def screen_episode(d: EpisodeDigest, ref: CorpusReference, cfg: ScreenConfig) -> ScreenResult:
    findings = [
        *check_schema(d, cfg),
        *check_language(d, ref, cfg),
        *check_timestamps(d, cfg),
        *check_visual(d, ref, cfg),
        *check_motion(d, ref, cfg),
        *check_instruction(d, ref),
    ]
    spans = merge_spans([s for f in findings for s in f.spans])
    whole = tuple(f for f in findings if not f.spans)
    too_much = d.num_steps == 0 or span_length(spans) > cfg.max_invalid_fraction * d.num_steps
    removed = tuple(findings) if too_much and findings else whole
    return ScreenResult(findings=tuple(findings), invalid_spans=spans, removed_by=removed)
