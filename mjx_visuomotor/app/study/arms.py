"""The study's vocabulary, defined once: its arms (what each one starts from and how it adapts), the camera codes,
and the "reaches the baseline level" band. Every study module, command flag and benchmark reads these names.

    arms.SPECS["randomized_maml"]   # Arm(baseline='randomized', start='meta', rule='inner', label=...)

Imports nothing of the package: the command line's choices come from here without JAX.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Arm:
    """One arm of the study. baseline: which baseline system it adapts ("fixed": trained at the baseline camera;
    "randomized": every training episode from its own camera of the box; "hand" / "external": the fixed recipe
    reading that camera alone, the single-camera controls); start: the external encoder it starts
    from ("baseline": the baseline's own, "meta": the meta run's learned initialisation, "scratch": nothing, both
    encoders and the policy retrained, "none": not adapted); rule: "adam" (clipped Adam, adapt.steps, with the
    steps grid), "inner" (the meta run's own inner loop: its K steps and learned rates), "dagger" (BC + DAgger),
    or None (zero shot)."""

    name: str
    baseline: str
    start: str
    rule: str | None
    label: str
    color: str

    @property
    def zero_shot(self) -> bool:
        return self.rule is None

    @property
    def needs_meta(self) -> bool:
        """Does the arm need a meta run (its initialisation, or its inner loop)?"""
        return self.start == "meta" or self.rule == "inner"


ZERO_SHOT = "none"  # the fixed-camera baseline, unchanged
RANDOMIZED_ZERO_SHOT = "randomized_none"  # the camera-randomised baseline, unchanged
HAND_ONLY, EXTERNAL_ONLY = "hand_only", "external_only"  # the single-camera controls, unchanged
SPECS: dict[str, Arm] = {a.name: a for a in (
    Arm(ZERO_SHOT, "fixed", "none", None, "zero shot (no adaptation)", "tab:purple"),
    Arm(RANDOMIZED_ZERO_SHOT, "randomized", "none", None, "camera-randomised baseline, zero shot", "tab:brown"),
    Arm(HAND_ONLY, "hand", "none", None, "hand camera only (same recipe), zero shot", "tab:gray"),
    Arm(EXTERNAL_ONLY, "external", "none", None, "external camera only (same recipe), zero shot", "black"),
    Arm("scratch", "fixed", "scratch", "dagger", "scratch (perception + policy, BC + DAgger)", "tab:red"),
    Arm("finetune", "fixed", "baseline", "adam", "fine-tune (baseline encoder)", "tab:blue"),
    Arm("maml", "fixed", "meta", "inner", "MAML init (meta-learned encoder)", "tab:green"),
    Arm("finetune_k", "fixed", "baseline", "inner", "the meta run's inner loop from the baseline encoder", "tab:cyan"),
    Arm("randomized_finetune", "randomized", "baseline", "adam", "camera-randomised baseline, fine-tuned",
        "tab:pink"),
    Arm("randomized_maml", "randomized", "meta", "inner", "MAML from the camera-randomised baseline", "tab:olive"),
)}
ZERO_SHOT_ARMS = tuple(n for n, a in SPECS.items() if a.zero_shot)
ARMS = tuple(n for n, a in SPECS.items() if not a.zero_shot)  # the adaptation arms a study's `arms` chooses from
DEFAULT_ARMS = ("scratch", "finetune", "maml")  # the paper's
RANDOMIZED_ARMS = tuple(n for n in ARMS if SPECS[n].baseline == "randomized")
SINGLE_CAMERA = {"hand": HAND_ONLY, "external": EXTERNAL_ONLY}  # view -> its zero-shot arm
LABELS = {n: a.label for n, a in SPECS.items()}
SHORT_LABELS = {"scratch": "scratch", "finetune": "fine-tune", "maml": "MAML", "none": "none (zero shot)"}  # tables
COLORS = {n: a.color for n, a in SPECS.items()}

WITHIN = 0.05  # "reaches the baseline level": closed-loop success within 5 points of the baseline camera's

CAMERA_SETS = ("canonical", "sampled")
SAMPLED, OUTSIDE = 100, 200  # camera codes: canonical k -> k, unseen sampled i -> 100 + i, outside the box -> 200 + i


def camera_label(code: int) -> str:
    """A camera code as reports name it."""
    return f"sampled {code - SAMPLED}" if SAMPLED <= code < OUTSIDE else f"outside {code - OUTSIDE}" \
        if code >= OUTSIDE else f"canonical {code}"


def order(arm: str) -> int:
    """The arm's place in every table (zero shot first, then the adaptation arms in SPECS' order)."""
    return list(SPECS).index(arm) if arm in SPECS else len(SPECS)
