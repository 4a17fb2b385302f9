"""What the commands print: a dataset summary, an evaluation and an adaptation as aligned lines of text."""

from __future__ import annotations

import os
import pathlib

from mjx_visuomotor.commands import flags
from mjx_visuomotor.commands.datasets import is_external, plural
from mjx_visuomotor.data.schema import external_index
from mjx_visuomotor.observation import control_label

_CAMERA_FIELDS = (("az", "azimuth"), ("el", "elevation"), ("dist", "distance"), ("fovy", "fovy"), ("roll", "roll"),
                  ("target", "target"))


def _g(value) -> str:
    """Numbers as %g, lists of numbers as (a, b, c), anything else as str."""
    if isinstance(value, (list, tuple)):
        return "(" + ", ".join(_g(v) for v in value) + ")"
    return f"{value:.4g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def _camera_order(name: str):
    k = external_index(name)
    return (k, "") if k is not None else (0, name)


def camera_line(camera: dict) -> str:
    return (f"az {camera['azimuth']:g} el {camera['elevation']:g} dist {camera['distance']:g} "
            f"fovy {camera['fovy']:g}")


def info_lines(info, summary: dict) -> list[str]:
    """Human-readable summary of a dataset: counts from the validated `DatasetInfo`, bytes from the summary."""
    n = info.num_episodes
    wins = sum(info.successes)
    lines = [str(info.path),
             f"  episodes      {n} ({plural(info.total, 'sample')})",
             f"  success rate  {100 * wins / n:.1f}% ({wins}/{n})" if n else "  success rate  - (no episodes)"]
    rounds: dict[int, list[bool]] = {}
    for r, s in zip(info.rounds, info.successes, strict=True):
        rounds.setdefault(r, []).append(s)
    per_round = [f"{r}: {plural(len(v), 'episode')} ({100 * sum(v) / len(v):.0f}% success)"
                 for r, v in sorted(rounds.items())]
    lines.append("  rounds        " + (", ".join(per_round) or "-"))
    env = info.env_args
    steps = (f", {_g(env['episode_length'])} steps at {_g(env['control_hz'])} Hz"
             if {"episode_length", "control_hz"} <= set(env) else "")
    lines.append(f"  backend       {env.get('backend', '?')}{steps}")
    lines.append(f"  cameras       {len(info.camera_configs)}")
    for name in sorted(info.camera_configs, key=lambda k: (external_index(k) is None, _camera_order(k))):
        cfg = info.camera_configs[name]
        shape = info.image_shapes.get(name) or (cfg.get("height"), cfg.get("width"))
        res = f"{shape[1]}x{shape[0]}" if shape[0] else "?"
        if is_external(cfg):
            desc = " ".join(f"{short} {_g(cfg.get(key, '?'))}" for short, key in _CAMERA_FIELDS)
        else:
            desc = cfg.get("type", "?") + (f" (MJCF camera {cfg['mjcf_camera']!r})" if "mjcf_camera" in cfg else "")
        lines.append(f"    {name:<12}{res:>9}  {desc}")
    lines.append(f"  state         {info.state_spec}" + (f", S={info.state_dim}" if info.state_dim else ""))
    robomimic = summary.get("conventions", {}).get("robomimic")
    if robomimic is not None:  # robomimic's fields (`data.conventions`): older files lack some
        lines.append("  robomimic     " + ("yes: rewards, dones, env_args, mask/train, mask/valid" if robomimic["meets"]
                                           else f"no (missing {', '.join(robomimic['missing'])})"))
    size = summary.get("bytes_on_disk", summary.get("bytes", os.path.getsize(info.path)))
    lines.append(f"  size          {size / 1e6:.1f} MB ({size} bytes)")
    commands = [c for c in summary.get("commands", []) if c.get("command") in flags.COMMANDS]
    for i, c in enumerate(commands):  # oldest first; `mjxv collect --config FILE` re-runs the first collect
        lines.append(f"  {'written by' if i == 0 else '':<14}{flags.command_line(c['command'], c['args'])}")
    return lines


def evaluate_lines(r: dict, tolerance: float) -> list[str]:
    """An `evaluation.evaluate` result: both metrics with their intervals and counts."""
    acc, cl = r["action_accuracy"], r["closed_loop"]
    lo, hi = acc["accuracy_ci"]
    lines = [f"checkpoint        {r['checkpoint']} (round {r['round']})",
             f"camera            {camera_line(r['camera'])}",
             f"action accuracy   {acc['accuracy']:.3f} [{lo:.3f}, {hi:.3f}]  ({acc['correct']}/{acc['n']} held-out "
             f"steps: xyz within {100 * tolerance:g} cm {acc['xyz_within_rate']:.3f}, gripper "
             f"{acc['gripper_agreement']:.3f})"]
    if cl is not None:
        lo, hi = cl["success_ci"]
        lines.append(f"closed-loop       {cl['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]  ({cl['successes']}/"
                     f"{cl['episodes']} episodes, seed {r['seed']}; lifted {cl['lifted_rate']:.2f})")
        op = cl["on_policy"]
        lo, hi = op["accuracy_ci"]
        lines.append(f"on-policy acc.    {op['accuracy']:.3f} [{lo:.3f}, {hi:.3f}]  ({op['correct']}/{op['n']} steps the "
                     f"policy visited, scored against the expert's labels there)")
        for name, c in r.get("controls", {}).items():
            lo, hi = c["success_ci"]
            lines.append(f"  {control_label(name):<18}{c['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]  ({c['successes']}/"
                         f"{c['episodes']} episodes, same configurations)")
    if r.get("videos"):
        mp4 = [v for v in r["videos"] if v.endswith(".mp4")]
        lines.append(f"videos            {len(mp4)} MP4s in {pathlib.Path(mp4[0]).parent}")
    return lines


def adapt_lines(r: dict) -> list[str]:
    """An `adaptation.adapt` result: the arm, the time split, both metrics beside the baseline camera's."""
    b = r["baseline_camera"]

    def beside(key: str) -> str:
        return f"   baseline camera {b[key]:.3f}" if b.get(key) is not None else ""

    rule = {"inner": "the meta run's inner loop", "adam": "clipped Adam"}.get(r.get("rule"), "no adaptation")
    lines = [f"arm               {r['arm']} ({r['episodes']} new episodes, {r['steps']} steps: {rule})",
             f"camera            {camera_line(r['camera'])}",
             f"adaptation time   {r['adaptation_s']:.1f} s: data {r.get('data_s', 0):.1f} s (collecting and rendering "
             f"the episodes), targets {r.get('targets_s', 0):.1f} s, compute {r.get('compute_s') or 0:.2f} s "
             f"(+ {r.get('compile_s') or 0:.1f} s compiling)"]
    if r["action_accuracy"] is not None:
        lo, hi = r["action_accuracy_ci95"]
        lines.append(f"action accuracy   {r['action_accuracy']:.3f} [{lo:.3f}, {hi:.3f}]{beside('action_accuracy')}")
    if r["closed_loop_success"] is not None:
        lo, hi = r["closed_loop_ci95"]
        lines.append(f"closed-loop       {r['closed_loop_success']:.3f} [{lo:.3f}, {hi:.3f}] "
                     f"({r['closed_loop_episodes']} episodes){beside('closed_loop_success')}")
    if r.get("on_policy_accuracy") is not None:
        lo, hi = r["on_policy_ci95"]
        lines.append(f"on-policy acc.    {r['on_policy_accuracy']:.3f} [{lo:.3f}, {hi:.3f}] (learner vs expert label at "
                     f"the states it reached){beside('on_policy_accuracy')}")
    for name, c in r.get("controls", {}).items():
        lo, hi = c["ci95"]
        lines.append(f"  {control_label(name):<18}{c['success']:.3f} [{lo:.3f}, {hi:.3f}] (the same episodes)")
    lines.append(f"adapted policy    {r['checkpoint']}")
    return lines
