"""``ablate(spec)``: every variant of a preprocessing study from one base recipe, in one run.

A spec names a base recipe and a grid and/or a list of dotted overrides:

    base: ../demo.yaml
    name: depth-normalisation           # default: the spec file's name
    output: ../../build/ablations/depth # variant <v> lands in <output>/<v>; default build/ablations/<name>
    grid:                               # every combination, in the order written
      depth.encoding: [linear, inverse, log]
    variants:                           # and/or named variants
      - {name: log-jet, set: {depth.encoding: log, depth.colormap: jet}}

All variants use the base recipe's episodes and shard plan, so they hold the same samples in the same order.
Variants whose rays are the same (``render_key``: same poses, camera and panorama geometry) share one render
of each pose and differ only in how it is encoded.
"""
from __future__ import annotations

import itertools
import math
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import InputError
from .output_folder import check_writable
from .recipe import (PLAIN_NAME, JSONMapping, PathValue, Recipe, RecipeError, Section, is_uri, load_recipe,
                     read_yaml, section_from_dict, setting)
from .recipe.settings import overlap
from .samples import render_key
from .shards import TEMP_PATTERN, json_text, write_text_atomic
from .storage import LocalStorage, outermost_missing

MAX_VARIANTS = 256  # variants of one study: each is a whole dataset (the largest built-in study has 6)
STUDY_MARKER = ".dataforge-ablation.json"  # {name, spec}: a study's folder, which a rerun may write into again


def _grid_lists(grid, siblings, ctx):
    if not grid:
        yield "must map dotted recipe keys to lists of values"
    for key, options in grid.items():
        if not isinstance(options, list) or not options:
            yield f".{key}", "must be a non-empty list of values"


@dataclass(frozen=True, kw_only=True)
class VariantSpec(Section):
    """A named variant of an ablation spec: the dotted recipe keys it ``set``s on the base recipe."""

    name: str = setting(required=True, pattern=PLAIN_NAME)
    set: JSONMapping = setting(factory=dict)


@dataclass(frozen=True, kw_only=True)
class AblationSpec(Section):
    """An ablation spec file (see the module docstring), validated like a recipe."""

    base: PathValue = setting(required=True)  # the base recipe, relative to the spec's folder
    name: str | None = setting(None, pattern=PLAIN_NAME, auto=lambda s, ctx: ctx.default_name)
    output: PathValue | None = setting(None, auto=lambda s, ctx: Path(ctx.base_dir, "build", "ablations",
                                                                      ctx.lookup("name") or ctx.default_name))
    grid: JSONMapping | None = setting(None, check=_grid_lists)  # dotted recipe key -> values
    variants: tuple[VariantSpec, ...] | None = setting(None, min_items=1)


@dataclass
class Variant:
    name: str
    overrides: dict
    recipe: Recipe


@dataclass
class Ablation:
    name: str
    spec_path: Path
    base: Recipe
    out_dir: Path
    variants: list[Variant]


@dataclass
class VariantResult:
    variant: Variant
    out_dir: Path
    samples: int
    bytes: int
    seconds: float
    content_hash: str

    @property
    def bytes_per_sample(self) -> float:
        return self.bytes / self.samples if self.samples else 0.0


@dataclass
class AblationReport:
    ablation: Ablation
    results: list[VariantResult]
    seconds: float
    render_groups: int
    previews: dict = field(default_factory=dict)

    def markdown(self) -> str:
        lines = [f"# Ablation `{self.ablation.name}`", "",
                 f"{len(self.results)} variants from `{self.ablation.base.source}`, {self.render_groups} distinct "
                 f"render(s), {self.seconds:.1f} s in all.", "",
                 "| variant | overrides | samples | bytes/sample | own time (s) | preview |",
                 "| --- | --- | --- | --- | --- | --- |"]
        for r in self.results:
            overrides = ", ".join(f"{k}={v}" for k, v in r.variant.overrides.items())
            preview = self.previews.get(r.variant.name, "")
            lines.append(f"| {r.variant.name} | {overrides} | {r.samples} | {r.bytes_per_sample:,.0f} | "
                         f"{r.seconds:.1f} | {f'![]({preview})' if preview else ''} |")
        lines += ["", "Own time is the variant's encode and write time; the first variant of each render group also "
                      "carries that group's shared render time."]
        return "\n".join(lines) + "\n"


def _slug(value) -> str:
    return str(value).replace("/", "-").replace(" ", "")


def _variants(spec: AblationSpec, source: str) -> list[tuple[str, dict]]:
    """(name, overrides) of every variant: the grid's combinations in the order written, then the listed ones.
    RecipeError, before any combination is made, for a study of more than MAX_VARIANTS variants."""
    grid = spec.grid or {}
    count = math.prod(len(values) for values in grid.values()) * bool(grid) + len(spec.variants or ())
    if count > MAX_VARIANTS:
        sizes = " x ".join(str(len(values)) for values in grid.values()) or "0"
        raise RecipeError(source, [("grid", f"{count} variants (grid {sizes}, plus {len(spec.variants or ())} "
                                            f"listed), over the {MAX_VARIANTS} one study may build (MAX_VARIANTS); "
                                            "split it into several studies")])
    combos = [] if not grid else itertools.product(*grid.values())
    return [("-".join(_slug(v) for v in combo), dict(zip(grid, combo))) for combo in combos] + \
        [(v.name, dict(v.set)) for v in spec.variants or ()]


def load_ablation(spec_path: str | Path, out: str | Path | None = None,
                  overrides: Mapping[str, Any] | None = None) -> Ablation:
    """Read and validate an ablation spec and every variant recipe it describes (before any work); ``out``
    replaces the spec's output folder; dotted ``overrides`` (``--set``) apply to the base recipe, so to every
    variant, and may not name a key a variant sets. RecipeError (one line per problem, naming the spec and
    the key)."""
    spec_path = Path(spec_path)
    source = str(spec_path)
    data = read_yaml(spec_path, "ablation spec")
    if not isinstance(data, dict):
        raise RecipeError(source, [("", "an ablation spec must be a mapping with base and a grid or variants")])
    spec = section_from_dict(AblationSpec, data, spec_path.parent, source)
    pairs = _variants(spec, source)
    if not pairs:
        raise RecipeError(source, [("grid", "a spec needs a grid or a list of variants")])
    names = [n for n, _ in pairs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise RecipeError(source, [("variants", f"variant names must be unique: {', '.join(duplicates)}")])
    if is_uri(str(out)):  # its report and previews are local files; Path() would make a folder named "s3:"
        raise RecipeError(source, [("--out", f"an ablation writes a local folder, not {out}")])
    out_dir = Path(out).resolve() if out is not None else spec.output
    overrides = dict(overrides or {})
    clashes = sorted({key for _, o in pairs for key in overrides for varied in o if overlap(key, varied)})
    if clashes:
        raise RecipeError(source, [(f"--set {key}", "the study's variants set this key; leave it to them")
                                   for key in clashes])
    base = load_recipe(spec.base, overrides)
    variants = [Variant(n, o, load_recipe(spec.base, overrides={**overrides, **o}).with_overrides(out=out_dir / n))
                for n, o in pairs]
    return Ablation(spec.name, spec_path, base, out_dir, variants)


def ablate(spec_path: str | Path, *, out: str | Path | None = None, workers: int | str | None = None,
           limit: int | None = None, executor: str | None = None, address: str | None = None,
           overwrite: bool = False, progress: bool = True, previews: bool = True,
           overrides: Mapping[str, Any] | None = None) -> AblationReport:
    """Build every variant of the spec (into ``out`` instead of the spec's output when given; with dotted
    ``overrides`` on the base recipe, see ``load_ablation``) through ``builder.build_variants``, as ``build``
    does one recipe; returns the report (also written to <output>/report.md)."""
    from .builder import build_variants

    started = time.perf_counter()
    ablation = load_ablation(spec_path, out, overrides)
    recipes = [v.recipe.with_overrides(workers=workers, limit=limit, executor=executor) for v in ablation.variants]
    labels = [{"ablation": ablation.name, "name": v.name, "overrides": v.overrides} for v in ablation.variants]
    created = _claim_study_folder(ablation)
    try:
        summaries = build_variants(recipes, labels=labels, address=address, overwrite=overwrite, progress=progress)
    except InputError:
        if created is not None:  # bad input leaves nothing behind, as a build's does
            shutil.rmtree(created, ignore_errors=True)
        raise
    results = [VariantResult(v, s.out_dir, s.samples, s.bytes, sum(s.timings.values()), s.content_hash)
               for v, s in zip(ablation.variants, summaries)]
    report = AblationReport(ablation, results, time.perf_counter() - started,
                            len({render_key(recipe) for recipe in recipes}))
    if previews:
        from .preview import panorama_preview, preview
        for r in results:
            image_path = ablation.out_dir / "previews" / f"{r.variant.name}.png"
            # a variant without panoramas (the trainer presets) shows its step's contact sheet instead
            (panorama_preview if r.variant.recipe.panorama.enabled else preview)(r.out_dir, image_path)
            report.previews[r.variant.name] = str(image_path.relative_to(ablation.out_dir))
    write_text_atomic(ablation.out_dir / "report.md", report.markdown())
    return report


def _claim_study_folder(ablation: Ablation) -> Path | None:
    """Check the study's folder may take it (``check_writable``: empty, or a study's folder already) and mark
    it as a study's; the outermost folder this created, None when the folder was there."""
    storage = LocalStorage(ablation.out_dir)
    check_writable(storage, "output", marker=STUDY_MARKER, own=(), what="ablation study")
    created = outermost_missing(ablation.out_dir)
    for stale in ablation.out_dir.glob(TEMP_PATTERN):  # a stopped run's marker, half written
        stale.unlink(missing_ok=True)
    try:
        write_text_atomic(ablation.out_dir / STUDY_MARKER, json_text({"name": ablation.name,
                                                                       "spec": str(ablation.spec_path)}))
    except OSError as err:
        raise InputError(ablation.out_dir, "output", f"cannot write the study's folder: {err.strerror or err}") \
            from None
    return created
