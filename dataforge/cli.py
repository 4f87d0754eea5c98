"""The ``dataforge`` command line.

Exit codes: 0 success, 1 a check failed (``validate`` found problems) or an unexpected error, 2 bad input
(recipe, episode file, mesh, arguments): one line on stderr naming the file and the field.
"""
from __future__ import annotations

import argparse
import logging
import sys

from . import __version__
from .errors import InputError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

BUILD_EXAMPLES = """examples:
  dataforge build recipes/demo.yaml                 # the embedded demo house, no downloads
  dataforge build recipes/r2r_ce.yaml --workers 2   # R2R-CE with two worker processes
  dataforge build recipes/demo.yaml --limit 4 --out /tmp/demo4 --overwrite
A rerun on the same folder resumes: finished shards are kept, the rest is rebuilt."""


def _cmd_build(args) -> int:
    from .builder import build

    summary = build(args.recipe, out=args.out, workers=args.workers, limit=args.limit, executor=args.executor,
                    address=args.address, overwrite=args.overwrite, progress=not args.quiet)
    stages = ", ".join(f"{name} {secs:.1f}s" for name, secs in summary.timings.items())
    print(f"built {summary.samples} samples from {summary.episodes} episodes in {summary.shards} shards "
          f"({summary.shards_skipped_done} already done) in {summary.seconds:.1f}s "
          f"({summary.samples_per_second:.1f} samples/s; {stages}) -> {summary.out_dir}")
    print(f"content hash {summary.content_hash}")
    if summary.skipped_episodes:
        print(f"skipped {len(summary.skipped_episodes)} episodes (listed in meta/manifest.json)")
    return EXIT_OK


ABLATE_EXAMPLES = """examples:
  dataforge ablate recipes/ablations/method.yaml              # the method's five variants in one run
  dataforge ablate recipes/ablations/depth_format.yaml --limit 4
Each variant is a normal dataset in <output>/<variant>; <output>/report.md has the table and previews."""


def _cmd_ablate(args) -> int:
    from .ablate import ablate

    report = ablate(args.spec, workers=args.workers, limit=args.limit, overwrite=args.overwrite,
                    progress=not args.quiet)
    print(report.markdown())
    print(f"report: {report.ablation.out_dir / 'report.md'}")
    return EXIT_OK


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dataforge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"dataforge {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar, warnings only")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    build = commands.add_parser("build", help="build a dataset from a recipe", epilog=BUILD_EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    build.add_argument("recipe", help="recipe YAML file")
    build.add_argument("--out", help="output folder (default: the recipe's output.dir)")
    build.add_argument("--workers", type=int, help="worker processes (default: the recipe's workers)")
    build.add_argument("--limit", type=int, help="build only the first N episodes")
    build.add_argument("--executor", choices=["local", "ray"], help="where shards run (default: the recipe's)")
    build.add_argument("--address", help="Ray cluster address, e.g. auto (with --executor ray)")
    build.add_argument("--overwrite", action="store_true",
                       help="replace an output folder that holds a build of another recipe")
    build.set_defaults(run=_cmd_build)

    ablate = commands.add_parser("ablate", help="build every variant of an ablation study in one run",
                                 epilog=ABLATE_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ablate.add_argument("spec", help="ablation spec YAML (a base recipe plus a grid or list of overrides)")
    ablate.add_argument("--workers", type=int, help="worker processes (default: the base recipe's workers)")
    ablate.add_argument("--limit", type=int, help="build only the first N episodes")
    ablate.add_argument("--overwrite", action="store_true", help="replace variant folders of other recipes")
    ablate.set_defaults(run=_cmd_ablate)
    return parser


def _configure_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else [logging.INFO, logging.INFO, logging.DEBUG][min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    _configure_logging(args.verbose, args.quiet)
    try:
        return args.run(args)
    except InputError as err:
        for line in str(err).splitlines() or [""]:
            print(f"dataforge: error: {line}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("dataforge: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
