"""The dataforge command line.

Exit codes: 0 success, 1 a check failed (validate found problems), a full disk (one line naming the folder;
a rerun resumes) or an unexpected error, 2 bad input (recipe, episode file, mesh, arguments): one line on stderr
naming the file and the field, 130 Ctrl-C and 143 SIGTERM (a rerun resumes).
"""
from __future__ import annotations

import signal
import sys

# Every Ctrl-C this process receives, also one that arrives during the imports below (before main() runs) or
# one that a finaliser swallows as "Exception ignored": main() reports each as "interrupted", exit 130.
_INTERRUPTS: list[int] = []
if __name__ == "__main__":
    signal.signal(signal.SIGINT, lambda signum, frame: _INTERRUPTS.append(signum))

import argparse  # noqa: E402 - the imports come after the Ctrl-C handling above
import logging
import os
import threading
import time
import traceback

from pathlib import Path

from .errors import InputError, OutOfSpace, is_out_of_space

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143  # 128 + the signal's number, as a shell reports it

BUILD_EXAMPLES = """examples:
  dataforge build recipes/demo.yaml                 # the embedded demo house, no downloads
  dataforge build recipes/r2r_ce.yaml --workers 2   # R2R-CE with two worker processes
  dataforge build recipes/demo.yaml --limit 4 --out /tmp/demo4 --overwrite
  dataforge build recipes/demo.yaml --set camera.width=320 --set depth.encoding=log   # settings changed here
  dataforge build recipes/demo.yaml --out s3://bucket/vln/demo   # object storage (AWS_* variables)
A rerun on the same folder resumes: finished shards are kept, the rest is rebuilt."""


def _cmd_build(args, recipe=None) -> int:
    _starting(args)
    from .builder import build

    summary = build(recipe or args.recipe, out=args.out, workers=args.workers, limit=args.limit,
                    executor=args.executor, address=args.address, overwrite=args.overwrite, progress=not args.quiet,
                    overrides=None if recipe else _set_options(args, args.recipe))
    stages = ", ".join(f"{name} {secs:.1f}s" for name, secs in summary.timings.items())
    print(f"built {summary.samples} samples from {summary.episodes} episodes in {summary.shards} shards "
          f"({summary.shards_skipped_done} already done) in {summary.seconds:.1f}s "
          f"({summary.samples_per_second:.1f} samples/s; {stages}) -> {summary.out_dir}")
    print(f"content hash {summary.content_hash}")
    if summary.skipped_episodes:
        print(f"skipped {len(summary.skipped_episodes)} episodes (listed in meta/manifest.json)")
    if summary.dagger is not None:
        from .dagger import summary_line
        print(f"closed loop: {summary_line(summary.dagger)}; {summary.dagger['policy_observations']} observations "
              f"in {summary.dagger['policy_calls']} policy calls (table rollouts)")
    return EXIT_OK


ROLLOUT_EXAMPLES = """examples:
  dataforge rollout recipes/demo_dagger.yaml                     # the recipe's dagger.policy, round and filters
  dataforge rollout recipes/demo_dagger.yaml --policy random --limit 4 --out /tmp/random4
  dataforge rollout recipes/demo_dagger.yaml --policy mypkg.nav:make_policy --round 1
Builds the rollouts' rows as a build does (every task, table frames, exports) and table rollouts, one row of
closed-loop metrics per rollout; prints their summary. The guide: docs, DAgger."""


def _cmd_rollout(args) -> int:
    from .errors import InputError
    from .recipe import load_recipe

    overrides = {"dagger.policy": args.policy, "dagger.round": args.round}
    recipe = load_recipe(args.recipe, _set_options(args, args.recipe)
                         | {k: v for k, v in overrides.items() if v is not None})
    if not recipe.dagger.enabled:
        raise InputError(recipe.source, "dagger.policy", "no policy to roll out: set dagger.policy or give --policy")
    return _cmd_build(args, recipe)


VALIDATE_EXAMPLES = """examples:
  dataforge validate build/demo               # every check, every image decoded
  dataforge validate build/demo --no-images   # files, hashes, schema, rows and episodes only
  dataforge validate s3://bucket/vln/demo     # on object storage (AWS_ENDPOINT_URL and friends)
Prints one line per problem and exits 1 when there is any, 0 for a sound dataset."""


def _cmd_validate(args) -> int:
    from .validate import validate

    problems = validate(args.dataset, decode_images=not args.no_images, progress=not args.quiet)
    for problem in problems:
        print(problem)
    if problems:
        print(f"dataforge: validate: {len(problems)} problem(s) in {args.dataset}", file=sys.stderr)
        return EXIT_FAILED
    print(f"{args.dataset}: ok")
    return EXIT_OK


ABLATE_EXAMPLES = """examples:
  dataforge ablate recipes/ablations/method.yaml              # the method's five variants in one run
  dataforge ablate recipes/ablations/depth_format.yaml --limit 4
Each variant is a normal dataset in <output>/<variant>; <output>/report.md has the table and previews."""


def _cmd_ablate(args) -> int:
    _starting(args)
    from .ablate import ablate

    report = ablate(args.spec, workers=args.workers, limit=args.limit, executor=args.executor,
                    address=args.address, overwrite=args.overwrite, progress=not args.quiet,
                    overrides=_set_options(args, args.spec))
    print(report.markdown())
    print(f"report: {report.ablation.out_dir / 'report.md'}")
    return EXIT_OK


PREVIEW_EXAMPLES = """examples:
  dataforge preview build/demo                          # middle step of the first episode -> preview.png
  dataforge preview build/demo --sample demo/3/10 -o step10.png
  dataforge preview build/dagger --map demo/3-d1 -o map.png   # a rollout: who drove, where the expert took over
The sheet shows the history frames and the current frame, the panorama (RGB above depth) at t and t+1,
the depth colour scale, the instruction and the next actions; every image at its stored size."""


def _cmd_preview(args) -> int:
    from .preview import default_sample_id, map_preview, preview

    if args.map:
        print(f"{args.map} -> {map_preview(args.dataset, args.output, args.map)}")
        return EXIT_OK
    sample_id = args.sample or default_sample_id(args.dataset)
    print(f"{sample_id} -> {preview(args.dataset, args.output, sample_id)}")
    return EXIT_OK


INSPECT_EXAMPLES = """examples:
  dataforge inspect build/demo            # counts, bytes per column, splits, scenes and the recipe
  dataforge inspect build/demo --json | python -m json.tool"""


def _cmd_inspect(args) -> int:
    import json

    from .inspect_dataset import format_report, inspect_dataset

    report = inspect_dataset(args.dataset)
    print(json.dumps(report, indent=2) if args.json else format_report(report), end="\n" if args.json else "")
    return EXIT_OK


EXPORT_EXAMPLES = """examples:
  dataforge export build/r2r --to lerobot exports/r2r_lerobot     # a LeRobot v3.0 dataset
  dataforge export build/r2r --to navila exports/r2r_navila        # NaVILA: <split>/annotations.json + frames
  dataforge export build/r2r --to streamvln exports/r2r_streamvln  # needs the build's frames table
  dataforge export build/r2r --to internnav exports/r2r_internnav  # frames table and depth.raw_mm
OUT is written whole or not at all; an existing OUT is replaced only with --overwrite. More formats come from
packages declaring an entry point in the group dataforge.exporters."""


def _cmd_export(args) -> int:
    from .exports import export, trainer_mismatch

    options = {"fps": args.fps} if args.fps is not None else {}
    print(f"{export(args.dataset, args.to, args.out, overwrite=args.overwrite, progress=not args.quiet, **options)} "
          f"-> {args.out}")
    mismatch = trainer_mismatch(args.dataset, args.to)
    if mismatch is not None:
        print(f"dataforge: warning: {mismatch}", file=sys.stderr)
    return EXIT_OK


class _ExportFormats:
    """``--to``'s choices, the exporter registry's names, looked up only when ``export`` is parsed: the
    registry reads the installed packages' entry points, which would slow every command's start."""

    @staticmethod
    def _names() -> list[str]:
        from .exports import available_exporters
        return available_exporters()

    def __contains__(self, name) -> bool:
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


class _Parser(argparse.ArgumentParser):
    """argparse with bad arguments reported as every other bad input is: one line, exit code 2."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"dataforge: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def _add_run_arguments(command: argparse.ArgumentParser, defaults_from: str, overwrite_help: str) -> None:
    """The options that say how a build runs, shared by ``build`` and ``ablate``."""
    command.add_argument("--workers", type=_workers, help=f"worker processes, or auto for one per usable core "
                                                          f"(default: {defaults_from} workers)")
    command.add_argument("--limit", type=_at_least_one, help="build only the first N episodes")
    command.add_argument("--executor", choices=["local", "ray"], help=f"where shards run (default: {defaults_from})")
    command.add_argument("--address", help="Ray cluster address, e.g. auto (with --executor ray)")
    command.add_argument("--overwrite", action="store_true", help=overwrite_help)
    command.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set_options",
                         help="set a recipe setting by its dotted key, as if the recipe said so (repeatable; the "
                              "value is read as YAML: --set camera.width=640 --set inputs.languages=[en-US]); "
                              "checked like the recipe and part of its hash")


def _set_options(args, source: str) -> dict:
    """The ``--set`` options as dotted overrides (RecipeError naming ``source`` for a malformed one)."""
    from .recipe import set_options
    return set_options(args.set_options, source)


def _workers(text: str) -> int | str:
    """``--workers``: auto, or a whole number >= 1."""
    if text == "auto":
        return text
    if not text.strip().lstrip("+-").isdigit():
        raise argparse.ArgumentTypeError(f"expected auto or a whole number, got {text!r}")
    return _at_least_one(text)


def _at_least(minimum: int):
    """An argument that counts or numbers something: a whole number >= ``minimum``."""
    def parse(text: str) -> int:
        try:
            number = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if number < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {number}")
        return number
    return parse


_at_least_one, _at_least_zero = _at_least(1), _at_least(0)


# -q quiets the chatter, not the answer: the result a command prints on stdout stays
QUIET_HELP = "no progress bar; log warnings and errors only (the command's result is still printed)"


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dataforge", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"dataforge {_version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output: -v debug from dataforge, -vv also from the libraries used")
    parser.add_argument("-q", "--quiet", action="store_true", help=QUIET_HELP)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    build = commands.add_parser("build", help="build a dataset from a recipe", epilog=BUILD_EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    build.add_argument("recipe", help="recipe YAML file")
    build.add_argument("--out", help="output folder or s3://bucket/prefix (default: the recipe's output.dir)")
    _add_run_arguments(build, "the recipe's", "replace an output folder that holds a build of another recipe")
    build.set_defaults(run=_cmd_build)

    rollout = commands.add_parser("rollout", help="roll out a policy with the expert (DAgger) and build its data "
                                                  "and closed-loop metrics", epilog=ROLLOUT_EXAMPLES,
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
    rollout.add_argument("recipe", help="recipe YAML file")
    rollout.add_argument("--policy", help="the policy (default: the recipe's dagger.policy): expert, random, "
                                          "perturbed, replay, an entry point or package.module:factory")
    rollout.add_argument("--round", type=_at_least_zero, help="DAgger round: beta = dagger.p ** round")
    rollout.add_argument("--out", help="output folder or s3://bucket/prefix (default: the recipe's output.dir)")
    _add_run_arguments(rollout, "the recipe's", "replace an output folder that holds a build of another recipe")
    rollout.set_defaults(run=_cmd_rollout)

    validate = commands.add_parser("validate", help="check a built dataset against its manifest",
                                   epilog=VALIDATE_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    validate.add_argument("dataset", help="folder of a built dataset, or its s3://bucket/prefix")
    validate.add_argument("--no-images", action="store_true", help="do not decode every image (faster)")
    validate.set_defaults(run=_cmd_validate)

    ablate = commands.add_parser("ablate", help="build every variant of an ablation study in one run",
                                 epilog=ABLATE_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ablate.add_argument("spec", help="ablation spec YAML (a base recipe plus a grid or list of overrides)")
    _add_run_arguments(ablate, "the base recipe's", "replace variant folders of other recipes")
    ablate.set_defaults(run=_cmd_ablate)

    preview = commands.add_parser("preview", help="draw one sample of a built dataset as a PNG contact sheet",
                                  epilog=PREVIEW_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    preview.add_argument("dataset", help="folder of a built dataset, or its s3://bucket/prefix")
    preview.add_argument("--sample", help="sample id <split>/<episode_id>/<step> (default: the middle step of "
                                          "the first episode)")
    preview.add_argument("--map", metavar="EPISODE", help="draw the top-down map of episode <split>/<episode_id> "
                                                           "instead: the floor plan from the mesh, the reference "
                                                           "path, the path taken, where the expert took over")
    preview.add_argument("-o", "--output", default="preview.png", help="PNG to write (default: preview.png)")
    preview.set_defaults(run=_cmd_preview)

    inspect = commands.add_parser("inspect", help="summarise a built dataset: counts, bytes, splits, scenes, recipe",
                                  epilog=INSPECT_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    inspect.add_argument("dataset", help="folder of a built dataset, or its s3://bucket/prefix")
    inspect.add_argument("--json", action="store_true", help="print the summary as JSON")
    inspect.set_defaults(run=_cmd_inspect)

    export = commands.add_parser("export", help="write a built dataset in the layout a VLN trainer reads",
                                 epilog=EXPORT_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    export.add_argument("dataset", help="folder of a built dataset")
    export.add_argument("--to", required=True, choices=_ExportFormats(), metavar="FORMAT",
                        help="the format to write: %(choices)s")
    export.add_argument("out", help="output folder")
    export.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    export.add_argument("--fps", type=int, help="frames per second of the lerobot and internnav exports' "
                                                "timestamps (default 1)")
    export.set_defaults(run=_cmd_export)

    for command in commands.choices.values():  # -v / -q also work after the command's name
        command.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                             help="more log output (-vv also from the libraries used)")
        command.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS, help=QUIET_HELP)
    return parser


def _configure_logging(verbose: int, quiet: bool) -> None:
    """Log warnings and errors only with -q; else info, -v debug from dataforge, -vv debug from every library too."""
    level = logging.WARNING if quiet else logging.DEBUG if verbose >= 2 else logging.INFO
    # the handler filters too: a library logger set to DEBUG (scenes.py does so for trimesh) must not leak
    handler = logging.StreamHandler()
    handler.setLevel(logging.DEBUG if verbose and not quiet else level)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", handlers=[handler])
    if verbose and not quiet:
        logging.getLogger("dataforge").setLevel(logging.DEBUG)


class Terminated(BaseException):
    """SIGTERM, raised in the build's main process: it unwinds (workers stopped, folder lock released) as
    Ctrl-C does, and the folder resumes as after one."""


def _starting(args) -> None:
    """A first line on a terminal at once: importing the build's modules and starting the renderer take a
    few seconds before the planning bar (which overwrites the line) can show anything."""
    if not args.quiet and sys.stderr.isatty():
        print("dataforge: starting", end="\r", file=sys.stderr, flush=True)


def _terminate_handler(main_pid: int):
    """Raise Terminated in the main process (once the import under way, if any, has ended: see _HeldStop); a
    forked worker that inherited the handler dies as by default (its parent stops the build)."""
    def handle(signum, frame):
        if os.getpid() == main_pid:
            _stop(signum, frame, Terminated)
            return
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
    return handle


def _interrupt(signum, frame):
    _stop(signum, frame, KeyboardInterrupt)


class _HeldStop:
    """A Ctrl-C or SIGTERM that arrived while the main thread was importing a module: libraries swallow an
    exception raised inside their imports (trimesh then keeps a placeholder module that fails later, with a
    confusing error) and a native library (open3d) interrupted in its initialisation can make the interpreter
    exit with a wrong code (1, or death by SIGINT, after "interrupted" was printed). So the stop waits until
    the import has ended: a thread sends the signal again every ``RETRY_S`` until the handler finds the main
    thread outside any import."""

    RETRY_S = 0.02

    def __init__(self):
        self.lock = threading.RLock()  # re-entrant: a second Ctrl-C may interrupt the handler itself
        self.signum: int | None = None  # the held signal
        self.delivered = False  # a redelivery is on its way to the handler

    def hold(self, signum: int) -> bool:
        """Called by the handler inside an import: True for a new stop, False for the held one redelivered."""
        new, self.delivered = self.signum is None, False
        if new:
            self.signum = signum
            threading.Thread(target=self._redeliver, name="dataforge-held-stop", daemon=True).start()
        return new

    def release(self) -> bool:
        """Called by the handler outside imports: True when this is a fresh signal, not the held one."""
        fresh = self.signum is None
        self.signum, self.delivered = None, False
        return fresh

    def _redeliver(self):
        while True:
            time.sleep(self.RETRY_S)
            with self.lock:
                if self.signum is None:
                    return
                if not self.delivered:
                    self.delivered = True
                    # a real signal, not _thread.interrupt_main: it also wakes a blocking call (a wait, a sleep)
                    signal.pthread_kill(threading.main_thread().ident, self.signum)


_HELD = _HeldStop()


def _importing(frame) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib._bootstrap"):
            return True
        frame = frame.f_back
    return False


def _stop(signum: int, frame, exception: type[BaseException]) -> None:
    """Raise ``exception`` where the main thread is now, or hold it until the import under way has ended."""
    with _HELD.lock:
        importing = _importing(frame)
        first_delivery = _HELD.hold(signum) if importing else _HELD.release()
        if first_delivery and signum == signal.SIGINT:
            _INTERRUPTS.append(signum)
        if importing:
            return
    raise exception()


def main(argv: list[str] | None = None) -> int:
    previous_term = signal.signal(signal.SIGTERM, _terminate_handler(os.getpid()))
    previous_int = signal.signal(signal.SIGINT, _interrupt)
    try:
        if _INTERRUPTS:  # a Ctrl-C during the imports
            raise KeyboardInterrupt
        args = _parser().parse_args(argv)
        _configure_logging(args.verbose, args.quiet)
        code = _run(args)
        if _INTERRUPTS:  # swallowed on the way (a finaliser, a library's cleanup): still an interrupted run
            raise KeyboardInterrupt
        return code
    except KeyboardInterrupt:
        print("dataforge: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("dataforge: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    finally:
        with _HELD.lock:  # a Ctrl-C still held here was reported already (through _INTERRUPTS): not sent again
            _HELD.release()
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)


def _run(args) -> int:
    try:
        return args.run(args)
    except InputError as err:
        for line in str(err).splitlines() or [""]:
            print(f"dataforge: error: {line}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OutOfSpace as err:
        print(f"dataforge: error: {err}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as err:  # noqa: BLE001 - a bug or an environment problem: one line, the traceback on -v
        if is_out_of_space(err):  # outside an output folder (the demo cache, say): name the file's folder
            folder = Path(err.filename).parent if isinstance(err.filename, str) else Path.cwd()
            print(f"dataforge: error: {OutOfSpace(folder)}", file=sys.stderr)
            return EXIT_FAILED
        if args.verbose:
            traceback.print_exc()
        hint = "" if args.verbose else " (run with -v for the traceback)"
        print(f"dataforge: error: {type(err).__name__}: {' '.join(str(err).split())}{hint}", file=sys.stderr)
        return EXIT_FAILED


def _version() -> str:
    from . import __version__
    return __version__


if __name__ == "__main__":
    sys.exit(main())
