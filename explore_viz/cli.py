"""``explore-viz``: one entry point, one subcommand per job.

Each subcommand's arguments are a dataclass in the module that does the work; only that
module is imported (so ``explore-viz serve`` does not pay for torch it does not use, and
``--help`` is instant). Bad input ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import re
import sys
from typing import Callable

from explore_viz.errors import UserError

# name -> (module, args dataclass, run function, one-line help)
COMMANDS: dict[str, tuple[str, str, str, str]] = {
    "serve": ("explore_viz.app.server", "ServeArgs", "run_serve", "live browser app (viser)"),
    "train": ("explore_viz.experiments.train", "TrainArgs", "run_train", "train HAPPO policies for a study case"),
    "evaluate": ("explore_viz.experiments.evaluate", "EvaluateArgs", "run_evaluate",
                 "evaluate policies / baselines on seeded test arenas (paper Table 5)"),
    "sweep": ("explore_viz.experiments.sweep", "SweepArgs", "run_sweep",
              "train a grid of cases / seeds / options as Ray Tune trials, validate each (local or cluster)"),
    "simulate": ("explore_viz.robots.simulate", "SimulateArgs", "run_simulate",
                 "TurtleBot3 physics simulation of a setup (paper Table 6)"),
    "record": ("explore_viz.record.cli", "RecordArgs", "run_record", "headless run to a rerun .rrd recording"),
}
BENCHES: dict[str, tuple[str, str, str]] = {
    "env": ("explore_viz.bench.env", "bench_env", "environment agent-steps/s vs pursuit_v5"),
    "policy": ("explore_viz.bench.learn", "bench_policy", "network parameters and inference speed"),
    "train": ("explore_viz.bench.learn", "bench_train", "training throughput"),
    "sweep": ("explore_viz.bench.sweep", "bench_sweep", "4 short trials serially vs a Ray Tune sweep, cluster projection"),
    "robots": ("explore_viz.bench.robots", "bench_robots", "TurtleBot3 simulation real-time factor"),
    "app": ("explore_viz.bench.app", "bench_app", "server cost per displayed step, browser steps/s"),
    "record": ("explore_viz.bench.record", "bench_record", "recording overhead and bytes per step"),
}


def _usage() -> str:
    lines = ["usage: explore-viz COMMAND [options]   (explore-viz COMMAND --help for its options;"
             " explore-viz --version)", ""]
    for name, (*_, text) in COMMANDS.items():
        lines.append(f"  {name:<10} {text}")
    lines.append(f"  {'bench':<10} benchmarks: explore-viz bench [{'|'.join(BENCHES)}]")
    return "\n".join(lines)


def version() -> str:
    """The installed package's version; explore_viz.__version__ when run from a source tree that
    is not installed."""
    from importlib import metadata

    try:
        return metadata.version("explore-viz")
    except metadata.PackageNotFoundError:
        from explore_viz import __version__

        return __version__


def _fail(message: str, code: int = 2) -> int:
    print(f"explore-viz: error: {message}", file=sys.stderr)
    return code


def _load(module: str, attr: str, what: str) -> Callable:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name and (e.name == module or module.startswith(e.name + ".")):
            raise UserError(f"'{what}' is not built yet in this version") from None
        raise
    try:
        return getattr(mod, attr)
    except AttributeError:
        raise UserError(f"'{what}' is not built yet in this version") from None


def _merge_repeated(argv: list[str], flag: str) -> list[str]:
    """``--policy a --policy b c`` -> ``--policy a b c``: a repeated list flag collects its values
    (tyro on its own would keep only the last occurrence)."""
    values: list[str] = []
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == flag:
            i += 1
            while i < len(argv) and not argv[i].startswith("--"):
                values.append(argv[i])
                i += 1
        elif argv[i].startswith(flag + "="):
            values.append(argv[i].split("=", 1)[1])
            i += 1
        else:
            out.append(argv[i])
            i += 1
    return out + ([flag, *values] if values else [])


_BOX_EDGE = re.compile(r"^[\s│╭╮╰╯─]*$")
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def parse_error_line(box: str) -> str:
    """tyro's parse-error box (5-9 lines) as one line: its first section, plus the option it
    suggests ("Perhaps you meant: ...") when there is one."""
    sections: list[list[str]] = [[]]
    for raw in _ANSI.sub("", box).splitlines():
        line = raw.strip().strip("│").strip()
        if line.startswith("╭") or line.startswith("╰"):
            continue
        if not line or _BOX_EDGE.match(line):  # a rule between sections
            if sections[-1]:
                sections.append([])
            continue
        sections[-1].append(line)
    sections = [sec for sec in sections if sec]
    if not sections:
        return "bad arguments"
    message = " ".join(sections[0])
    message = re.sub(r"^Error parsing (\S+): ", r"\1: ", message).rstrip(".")
    for sec in sections[1:]:
        if sec[0].startswith("Perhaps you meant") and len(sec) > 1:
            message += f" (did you mean {sec[1].split()[0]}?)"
    return message


def _parse_args(args_cls: type, argv: list[str], prog: str) -> object:
    """tyro.cli with its box kept for --help but a bad value reported as one line."""
    import tyro

    if any(a in ("-h", "--help") for a in argv):
        return tyro.cli(args_cls, args=argv, prog=prog)
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(args_cls, args=argv, prog=prog)
    except SystemExit as exit_:
        if exit_.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        raise UserError(f"{parse_error_line(captured.getvalue())}; see {prog} --help") from None


def _check_seed(args: object) -> None:
    # numpy's own message ("expected non-negative integer") names no flag
    seed = getattr(args, "seed", None)
    if isinstance(seed, int) and seed < 0:
        raise UserError(f"--seed must be a non-negative integer, got {seed}")


def _bench(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: explore-viz bench [" + "|".join(BENCHES) + "]\n")
        for name, (_, _, text) in BENCHES.items():
            print(f"  {name:<8} {text}")
        return 0
    which = argv[0]
    if which not in BENCHES:
        return _fail(f"unknown benchmark {which!r}; choose one of {', '.join(BENCHES)}")
    module, attr, _ = BENCHES[which]
    fn = _load(module, attr, f"bench {which}")
    # every benchmark's flags are its function's arguments (--help lists them and runs nothing)
    _parse_args(fn, argv[1:], f"explore-viz bench {which}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        print(f"explore-viz {version()}")
        return 0
    command, rest = argv[0], argv[1:]
    try:
        if command == "bench":
            return _bench(rest)
        if command not in COMMANDS:
            return _fail(f"unknown command {command!r}; choose one of {', '.join([*COMMANDS, 'bench'])}")
        module, args_name, run_name, _ = COMMANDS[command]
        args_cls = _load(module, args_name, command)
        run = _load(module, run_name, command)
        if command == "evaluate":
            rest = _merge_repeated(_merge_repeated(rest, "--policy"), "--arenas")
        if command in ("evaluate", "train"):
            rest = _merge_repeated(rest, "--env")
        args = _parse_args(args_cls, rest, f"explore-viz {command}")
        _check_seed(args)
        if command == "simulate":  # the robots layer is below the recorder: hand it in from here
            from explore_viz.record import Recorder

            return int(run(args, recorder_factory=Recorder) or 0)
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print("explore-viz: interrupted", file=sys.stderr)
        return 130
    except (UserError, ValueError, FileNotFoundError, PermissionError, IsADirectoryError) as e:
        if os.environ.get("EXPLORE_VIZ_DEBUG"):
            raise
        message = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return _fail(message)


if __name__ == "__main__":
    sys.exit(main())
