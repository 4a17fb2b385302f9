"""`mjxv`: the command line. Parse the flags into the command's frozen flags class (every value checked there, without
importing JAX), call its one function in `commands`, print what it returns, map exceptions to exit codes.

Exit codes: 0 done; 2 the command line is refused (a bad value, contradictory or ignored flags, an unknown name, an
existing output without --overwrite, a run folder in use); 1 a runtime failure (a missing, unreadable or invalid
input file, an output that cannot be written, an error the library raises during the work); 130 interrupted by
Ctrl-C, the output left as it was.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys

import mjx_visuomotor
from mjx_visuomotor.commands import flags

# One example per subcommand, shown by `mjxv --help`, then the further examples its own --help shows.
EXAMPLES: dict[str, tuple[str, ...]] = {
    "scene": ("mjxv scene --out data/scene/pick_place_scene.xml",
              "mjxv scene --overwrite   # regenerate assets/pick_place_scene.xml"),
    "expert": ("mjxv expert --canonical --episodes 5", "mjxv expert --episodes 100 --seed 3 --backend mujoco",
               "mjxv expert --episodes 50 --seed 3 --out data/expert.json   # mjxv expert --config data/expert.json "
               "re-runs it"),
    "collect": ("mjxv collect --canonical --episodes 20 --cameras canonical --out data/demos.hdf5",
                "mjxv collect --episodes 2 --camera 50,30,0.9,50 --camera -2,38,0.765,55 --size 48 --out data/two.hdf5",
                "mjxv collect --episodes 10 --seed 1 --noise 0.005 --round 1 --append --out data/demos.hdf5"),
    "rerender": ("mjxv rerender data/demos.hdf5 --cameras sampled --n-cameras 6 --out data/moved.hdf5",
                 "mjxv rerender data/demos.hdf5 --camera 120,40,1.0,50 --out data/side.hdf5"),
    "info": ("mjxv info data/demos.hdf5", "mjxv info data/demos.hdf5 --json"),
    "export": ("mjxv export data/demos.hdf5 --format lerobot --out data/demos-lerobot   # with uv run --extra lerobot",
               "mjxv export data/demos.hdf5 --format lerobot --out data/lr --repo-id me/panda-pick-place --overwrite"),
    "render-grid": ("mjxv render-grid --overwrite", "mjxv render-grid --size 128 --out data/grid.png"),
    "train-baseline": ("mjxv train-baseline --preset smoke", "mjxv train-baseline --preset cpu --seed 1",
                       "mjxv train-baseline --preset cpu --bc   # plain BC on as many expert episodes",
                       "mjxv train-baseline --preset cpu --resume   # continue an interrupted run"),
    "evaluate": ("mjxv evaluate --checkpoint runs/smoke",
                 "mjxv evaluate --checkpoint runs/cpu --camera 90,30,0.9,50 --episodes 50",
                 "mjxv evaluate --checkpoint runs/cpu/checkpoints/round_002 --json",
                 "mjxv evaluate --checkpoint runs/cpu --out runs/cpu/eval.json   # re-run: --config runs/cpu/eval.json"),
    "meta-train": ("mjxv meta-train --baseline runs/smoke --preset smoke",
                   "mjxv meta-train --baseline runs/cpu --preset cpu --heldout-camera 2",
                   "mjxv meta-train --baseline runs/cpu --preset cpu --first-order --inner-steps 3",
                   "mjxv meta-train --baseline runs/cpu --preset cpu --protocol sampled",
                   "mjxv meta-train --baseline runs/cpu --preset cpu --processes 2"),
    "adapt": ("mjxv adapt --meta runs/meta-smoke --camera 1 --episodes 2 --arm maml",
              "mjxv adapt --meta runs/meta-cpu --camera 1 --episodes 10 --arm finetune",
              "mjxv adapt --baseline runs/cpu --camera -2,38,0.765,55 --arm none --episodes 0"),
    "reproduce": ("mjxv reproduce --preset smoke", "mjxv reproduce --preset cpu",
                  "mjxv reproduce --resume runs/reproduce-cpu",
                  "mjxv reproduce --preset cpu --baseline runs/cpu-constant --heldout-cameras 1,2 --seeds 3   # a "
                  "train-baseline run with the study's TrainConfig: --preset cpu --lr-schedule constant"),
    "view": ("mjxv view data/demos.hdf5 --episode 3", "mjxv view --checkpoint runs/smoke --camera 90,30,0.9,50 --loop"),
}
# Commands that check interrupt.check() at safe points (elsewhere Ctrl-C raises at once).
CHECKS_INTERRUPT = ("collect", "rerender", "train-baseline", "meta-train", "adapt", "evaluate", "reproduce")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the examples' line breaks and appends each option's default (unless its help names it)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, argparse.SUPPRESS) or action.nargs == 0:
            return text
        return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse with a "did you mean" on an invalid choice (subcommand, preset, arm, ...)."""

    def error(self, message: str):
        import difflib

        m = re.search(r"invalid choice: '?([^'\s]+)'? \(choose from (.*)\)", message)
        if m:
            choices = [c.strip(" '\"") for c in m.group(2).split(",")]
            close = difflib.get_close_matches(m.group(1), choices, n=1, cutoff=0.5)
            if close:
                message += f"; did you mean {close[0]!r}?"
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    """`mjxv` and one subparser per command, its options generated from the command's frozen flags class."""
    p = _Parser(prog="mjxv", formatter_class=_Formatter,
                description="Meta-learning for multi-view visuomotor systems on MuJoCo/MJX: scene, expert, datasets, "
                            "baseline, meta-training, adaptation, the paper's study.",
                epilog="examples (one per command; `mjxv COMMAND --help` for more):\n"
                       + "\n".join(f"  {e[0]}" for e in EXAMPLES.values())
                       + "\n\nexit codes: 0 done, 1 runtime failure (missing or invalid file, library error), "
                         "2 bad command line, 130 interrupted")
    p.add_argument("--version", action="version", version=f"%(prog)s {mjx_visuomotor.__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p.value_options = set()  # every option that takes a value, for `_join_negative_values`
    for name, flags_class in flags.COMMANDS.items():
        description = flags.description(flags_class)
        s = sub.add_parser(name, help=description, description=description, formatter_class=_Formatter,
                           epilog="examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES[name]))
        s.set_defaults(parser=s, flags_class=flags_class)
        flags.add_arguments(s, flags_class)
        p.value_options.update(o for a in s._actions if a.nargs != 0 for o in a.option_strings)
    return p


_NEGATIVE = re.compile(r"^-\d")  # a value such as -2,38,0.765,55 (argparse would take it for a flag)


def _join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """`--camera -2,38,...` -> `--camera=-2,38,...` for every option that takes a value, so that values starting
    with a minus sign work as written."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in parser.value_options and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _flags(parser: argparse.ArgumentParser, args, argv: list[str]):
    """The flags object of the parsed args; `--config FILE` of a re-runnable command supplies the defaults (and
    the command line is parsed again, so flags given there still win). Raises FlagError (exit 2)."""
    if args.command in flags.RERUN_COMMANDS and args.config is not None:
        args.parser.set_defaults(**flags.rerun_defaults(args.command, args.config, args.parser, argv))
        args = parser.parse_args(argv)
    return flags.from_namespace(args.flags_class, args)


def main(argv=None) -> int:
    parser = build_parser()
    argv = _join_negative_values(parser, [str(a) for a in (sys.argv[1:] if argv is None else argv)])
    try:
        args = parser.parse_args(argv)  # argparse's own errors (and --help) end here, with its usage line
        name = f"mjxv {args.command}"
        f = _flags(parser, args, argv)
    except SystemExit as e:
        return e.code
    except flags.FlagError as e:
        if not isinstance(e, flags.NoDisplay):
            args.parser.print_usage(sys.stderr)
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    out = getattr(f, "out", None)
    existed = out is not None and out.exists()
    from mjx_visuomotor import commands, interrupt
    from mjx_visuomotor.app.runs import RunFolderError

    session = commands.Session(argv=tuple(argv))
    try:
        # Commands that check interrupt.check() at safe points; elsewhere Ctrl-C raises at once.
        with interrupt.interruptible() if args.command in CHECKS_INTERRUPT else contextlib.nullcontext():
            try:
                text = commands.run(args.command, f, session)
            except Exception:
                if interrupt.requested():  # e.g. a render worker that got the terminal's SIGINT too
                    raise KeyboardInterrupt from None
                raise
        if text:
            print(text)
        return 0
    except commands.Exited as e:  # the processes it started (meta-train --processes) have ended
        return e.code
    except (flags.FlagError, RunFolderError) as e:
        args.parser.print_usage(sys.stderr)
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        left = "" if out is None else f"; {out} {'left unchanged' if existed else 'not written'}"
        print(f"\n{name}: interrupted{session.interrupt_hint or left}", file=sys.stderr)
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C during shutdown: no traceback from atexit
        return 130
    except BrokenPipeError:  # e.g. `mjxv info FILE | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (OSError, ValueError, RuntimeError, FloatingPointError) as e:  # DatasetError, CheckpointError: ValueErrors
        print(f"{name}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
