"""Tasks: named variants of the one pick-and-place scene (same robot, cube, target, cameras and expert), which
differ in what the eye-in-hand camera can see.

    wide_hand    the hand camera's 75 deg lens sees the whole table from the start pose: the cube and the target are
                 in its image at 100% of starts (40 expert episodes, object seed 7), so the hand camera alone does
                 the task (the quick recipe: hand only 0.88, both cameras 0.84) and the external view is not
                 needed. The scene every result before tasks existed was measured on; a config without a task means
                 it.
    narrow_hand  a 15 deg close-up wrist lens: from the start pose the cube is in its image at 5% of starts and the
                 target at 12%; over an expert episode the cube is in view at 56% of steps (the approach from above
                 and the grasp). Where the cube and the target are must come from the external camera; the hand
                 view helps the last centimetres (the quick recipe: hand only 0.02, external only 0.32, both 0.82).
                 The paper's premise (the eye-in-hand view is limited, the external camera adds what it cannot see),
                 made true of the scene. The study's default (`presets`).

Visibility: the object's centre inside the hand camera's square image, measured along expert episodes
(`benchmarks/hand_view.py`); success: 50 closed-loop episodes of seed-0 runs (`benchmarks/view_controls.py`). A task is part of a run's `EnvConfig` (its `task` field): every stage that loads a
run builds its scene, and renders, from it.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Task:
    """name: the key in TASKS; hand_camera_fovy: the eye-in-hand camera's vertical field of view, deg; summary:
    one line for help texts."""

    name: str
    hand_camera_fovy: float
    summary: str


TASKS = {t.name: t for t in (
    Task("narrow_hand", 15.0, "a 15 deg wrist lens that cannot see the cube or the target from the start pose: the "
                              "external view is needed"),
    Task("wide_hand", 75.0, "a 75 deg hand lens that sees the whole table: the hand camera alone does the task"),
)}
DEFAULT = "narrow_hand"  # the presets' task: the one where adapting the external view measures something
LEGACY = "wide_hand"  # what a config or dataset written before tasks existed was measured on


def get(name: str) -> Task:
    """The task called `name`; ValueError naming the known ones otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}: the tasks are {', '.join(TASKS)}")
    return TASKS[name]


def check_same(a: str, b: str, what_a: str, what_b: str) -> None:
    """Refuse to combine artefacts of two tasks (an encoder adapted on one applied to a run of the other, a held-out
    file of one scoring a policy of the other): the same pixels mean different things there."""
    if a != b:
        raise ValueError(f"{what_a} is of task {a!r} but {what_b} is of task {b!r}: their hand cameras differ "
                         f"({get(a).hand_camera_fovy:g} vs {get(b).hand_camera_fovy:g} deg), so one cannot be used "
                         f"with the other")


def of_env_args(env_args) -> str:
    """The task a dataset was recorded on, from its env_args (`env.env_args()`): its "task", else tasks.LEGACY."""
    kwargs = env_args.get("env_kwargs") if isinstance(env_args, dict) else None
    name = (env_args or {}).get("task") or (kwargs or {}).get("task") or LEGACY
    return get(name).name
