"""The `atgjax` command line.

    atgjax --help
    atgjax version
    atgjax run CONFIG.yaml [--set key=value ...] [--out DIR] [--overwrite]
    atgjax bench NAME [--quick] [--json OUT]
    atgjax demo [--out DIR]
    atgjax train CONFIG.yaml [--set key=value ...] [--out DIR]
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
from pathlib import Path

import atgjax

# Studies (the `experiment:` key of a config): `atgjax.studies.registry.STUDIES` (default config, resolve, run,
# output check per study).

# Benchmark name -> file under benchmarks/ with `main(quick: bool, json_out: str | None) -> dict`.
BENCHMARKS = ("alexnet", "features", "likelihood", "plan", "sim", "render", "sweep", "pose", "repeatability")

REPO_ROOT = Path(__file__).resolve().parents[1]


def _cmd_version(args) -> int:
    import jax

    print(f"atgjax {atgjax.__version__} (jax {jax.__version__}, python {sys.version.split()[0]})")
    return 0


def _config_error(exc: BaseException) -> str:
    # KeyError's str() adds quotes around the message; show the message itself.
    return str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)


def _check_writable(out_dir: Path) -> None:
    """Raise OSError naming `--out` unless the run can write there (checked before any work; creates nothing)."""
    import os

    probe = out_dir
    while not probe.exists():  # the nearest existing folder must let us create the rest
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise OSError(f"--out {str(out_dir)!r}: {str(probe)!r} exists and is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OSError(f"--out {str(out_dir)!r}: {str(probe)!r} is not writable")


def _cmd_run(args) -> int:
    from atgjax.studies import registry
    from atgjax.studies.results import ResultsError, discard_results
    from atgjax.utils.config import load_config, parse_overrides, deep_merge

    # Everything up to the run itself is input checking: report a bad file, key or value, or finished results
    # the run would replace, in one line (exit 2), with nothing written. The run is not wrapped, so a failure
    # inside it keeps its traceback.
    try:
        config = load_config(args.config)
        experiment = config.get("experiment")
        if not isinstance(experiment, str) or experiment not in registry.STUDIES:
            known = ", ".join(sorted(registry.STUDIES))
            raise ValueError(f"{args.config}: key 'experiment' must be one of {known}; got {experiment!r}")
        study = registry.get(experiment)
        # Not strict here: a short config (e.g. the quick one) lists only what it changes, so an override may
        # name a key the file omits; the experiment's validator checks every key against its own defaults.
        config = deep_merge(config, parse_overrides(args.set), strict=False)
        resolved = study.resolve(config)
        out_dir = Path(args.out) if args.out else Path("results") / experiment
        _check_writable(out_dir)
        if not args.overwrite and out_dir.is_dir():
            study.check_output(resolved, out_dir)
    except (OSError, KeyError, ValueError, TypeError) as exc:
        print(f"atgjax run: {_one_line(exc)}", file=sys.stderr)
        return 2
    if args.overwrite and out_dir.is_dir():
        gone = discard_results(out_dir)
        if gone:
            print(f"atgjax run: --overwrite: removed the earlier results {', '.join(p.name for p in gone)} from "
                  f"{out_dir}", file=sys.stderr)
    try:
        summary = study.run(config, out_dir)
    except ResultsError as exc:  # the results store refused to replace finished results
        print(f"atgjax run: {_one_line(exc)}", file=sys.stderr)
        return 2
    print(f"atgjax run: {experiment} finished; results in {out_dir.resolve()}")
    if isinstance(summary, dict) and summary.get("headline"):
        print(summary["headline"])
    return 0


def _one_line(exc: BaseException) -> str:
    """The message on one line, printable on any stream (undecodable file-name bytes shown as \\udcXX)."""
    text = " ".join(_config_error(exc).split())
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _cmd_bench(args) -> int:
    path = REPO_ROOT / "benchmarks" / f"bench_{args.name}.py"
    if not path.is_file():
        print(f"atgjax bench: benchmark {args.name!r} is not available ({path} missing)", file=sys.stderr)
        return 2
    sys.path.insert(0, str(REPO_ROOT))
    spec = importlib.util.spec_from_file_location(f"benchmarks.bench_{args.name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(quick=args.quick, json_out=args.json)
    print(json.dumps(result, indent=2, default=str))
    return 0


def _cmd_train(args) -> int:
    from atgjax.utils.config import deep_merge, load_config, parse_overrides

    try:
        config = deep_merge(load_config(args.config), parse_overrides(args.set), strict=False)
        from atgjax.train import resolve_config

        resolve_config(config)
    except (OSError, KeyError, ValueError, TypeError) as exc:
        print(f"atgjax train: {_one_line(exc)}", file=sys.stderr)
        return 2
    from atgjax.train import train

    out_dir = Path(args.out) if args.out else Path("results") / str(config.get("experiment", "train"))
    summary = train(config, out_dir)
    state = "finished" if summary["done"] else f"stopped at step {summary['step']} (run again to continue)"
    print(f"atgjax train: {state}; checkpoint, log and plot in {out_dir.resolve()}"
          + (f"; weights {summary['weights']}" if summary["weights"] else ""))
    return 0


def _cmd_demo(args) -> int:
    from atgjax.studies import registry

    summary = registry.get("demo").run({"experiment": "demo"}, Path(args.out))
    print(f"atgjax demo: wrote {summary.get('picture')}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="atgjax",
        description="Aspect Transition Graphs in JAX: run the papers' experiments, benchmarks and demos.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("version", help="print the atgjax, jax and python versions")
    p.set_defaults(func=_cmd_version)

    p = sub.add_parser("run", help="run an experiment from a YAML config")
    p.add_argument("config", help="path to a YAML config (its 'experiment' key picks the study)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (dotted), repeatable")
    p.add_argument("--out", metavar="DIR", help="output folder (default: results/<experiment>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace finished results in the output folder that belong to another config or code (or "
                        "whose resume record is corrupt); without it such a folder is refused")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("bench", help="time ours beside a reference implementation")
    p.add_argument("name", choices=BENCHMARKS)
    p.add_argument("--quick", action="store_true", help="small sizes (a few minutes at most on a 2-core CPU, compiles included)")
    p.add_argument("--json", metavar="OUT", help="write the result JSON here")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("train", help="train view-consistent AlexNet weights in simulation (resumable)")
    p.add_argument("config", help="path to a training YAML config (configs/train_view_consistent.yaml)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key (dotted), repeatable")
    p.add_argument("--out", metavar="DIR", help="output folder (default: results/<experiment>); rerun to resume")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("demo", help="weights -> activations -> a saved picture")
    p.add_argument("--out", default="results/demo", metavar="DIR")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    if args.func in (_cmd_run, _cmd_bench, _cmd_train, _cmd_demo):
        from atgjax.utils.jaxsetup import use_fast_cpu_compile

        use_fast_cpu_compile()  # before JAX starts: faster CPU compiles, same arithmetic (ATGJAX_FAST_COMPILE=0: off)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
