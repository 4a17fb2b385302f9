"""Named presets, one file each, in the shape of the Flax examples' `configs/`: a preset file defines the configs
of every stage it covers, one function per stage, each field one line with its reason.

    cfg = presets.baseline("cpu")                 # a dagger.TrainConfig        (mjxv train-baseline --preset cpu)
    cfg = presets.meta_train("cpu")               # a meta_train.MetaTrainConfig (mjxv meta-train --preset cpu)
    cfg = presets.study("cpu", seeds=2)           # a StudyConfig, any field replaced (mjxv reproduce --preset cpu)

The names are the files of this folder (`names()` lists them without importing JAX, so the command line's
choices come from here); a preset file is imported only when one of its configs is asked for.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil

STAGES = ("baseline", "meta_train", "study")  # the functions a preset file defines


def names() -> tuple[str, ...]:
    """Every preset name: the modules of this folder, sorted."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")))


def get(stage: str, name: str, **overrides):
    """Preset `name`'s config of `stage`, with any fields replaced (validated again); ValueError naming an unknown
    preset, stage or field."""
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; choose one of {list(STAGES)}")
    if name not in names():
        raise ValueError(f"unknown preset {name!r}; choose one of {list(names())}")
    cfg = getattr(importlib.import_module(f"{__name__}.{name}"), stage)()
    bad = sorted(set(overrides) - {f.name for f in dataclasses.fields(cfg)})
    if bad:
        raise ValueError(f"unknown {type(cfg).__name__} field(s) {bad}")
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def baseline(name: str, **overrides):
    """The `dagger.TrainConfig` of `mjxv train-baseline --preset NAME`."""
    return get("baseline", name, **overrides)


def meta_train(name: str, **overrides):
    """The `meta_train.MetaTrainConfig` of `mjxv meta-train --preset NAME`."""
    return get("meta_train", name, **overrides)


def study(name: str, **overrides):
    """The `reproduce.StudyConfig` of `mjxv reproduce --preset NAME`."""
    return get("study", name, **overrides)
