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

import difflib
import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import InputError
from .recipe import Recipe, load_recipe
from .samples import render_key
from .shards import write_text_atomic

SPEC_KEYS = ("base", "name", "output", "grid", "variants")
VARIANT_KEYS = ("name", "set")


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


def _spec_error(path: Path, field_path: str, message: str) -> InputError:
    return InputError(path, field_path, message)


def _check_keys(data: dict, allowed: tuple[str, ...], path: Path, prefix: str) -> None:
    for key in data:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else f"; allowed: {', '.join(allowed)}"
            raise _spec_error(path, f"{prefix}{key}", f"unknown key{hint}")


def _grid_variants(grid, path: Path) -> list[tuple[str, dict]]:
    if not isinstance(grid, dict) or not grid:
        raise _spec_error(path, "grid", "must be a mapping of dotted recipe keys to lists of values")
    for key, options in grid.items():
        if not isinstance(options, list) or not options:
            raise _spec_error(path, f"grid.{key}", "must be a non-empty list of values")
    keys = list(grid)
    return [("-".join(_slug(v) for v in combo), dict(zip(keys, combo)))
            for combo in itertools.product(*(grid[k] for k in keys))]


def _listed_variants(variants, path: Path) -> list[tuple[str, dict]]:
    if not isinstance(variants, list):
        raise _spec_error(path, "variants", "must be a list of {name, set} mappings")
    listed = []
    for i, item in enumerate(variants):
        if not isinstance(item, dict):
            raise _spec_error(path, f"variants[{i}]", "must be a mapping with name and set")
        _check_keys(item, VARIANT_KEYS, path, f"variants[{i}].")
        if not isinstance(item.get("name"), str) or not item["name"]:
            raise _spec_error(path, f"variants[{i}].name", "must be a non-empty string")
        overrides = item.get("set", {})
        if not isinstance(overrides, dict):
            raise _spec_error(path, f"variants[{i}].set", "must be a mapping of dotted recipe keys to values")
        listed.append((item["name"], overrides))
    return listed


def load_ablation(spec_path: str | Path, out: str | Path | None = None) -> Ablation:
    """Read and validate an ablation spec and every variant recipe it describes (before any work); ``out``
    replaces the spec's output folder."""
    spec_path = Path(spec_path)
    try:
        data = yaml.safe_load(spec_path.read_text())
    except FileNotFoundError:
        raise _spec_error(spec_path, "", "file not found") from None
    except yaml.YAMLError as err:
        raise _spec_error(spec_path, "", f"invalid YAML: {str(err).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise _spec_error(spec_path, "", "an ablation spec must be a mapping")
    _check_keys(data, SPEC_KEYS, spec_path, "")
    if not isinstance(data.get("base"), str):
        raise _spec_error(spec_path, "base", "required: the base recipe's path, relative to this file")
    base_path = spec_path.parent / data["base"]
    base = load_recipe(base_path)
    name = data.get("name") or spec_path.stem
    if out is not None:
        out_dir = Path(out).resolve()
    elif data.get("output"):
        out_dir = (spec_path.parent / data["output"]).resolve()
    else:
        out_dir = (spec_path.parent / "build" / "ablations" / name).resolve()
    pairs = (_grid_variants(data["grid"], spec_path) if "grid" in data else []) + \
        (_listed_variants(data["variants"], spec_path) if "variants" in data else [])
    if not pairs:
        raise _spec_error(spec_path, "grid", "a spec needs a grid or a list of variants")
    names = [n for n, _ in pairs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise _spec_error(spec_path, "variants", f"variant names must be unique: {', '.join(duplicates)}")
    variants = [Variant(n, o, load_recipe(base_path, overrides=o).with_overrides(out=out_dir / n))
                for n, o in pairs]
    return Ablation(name, spec_path, base, out_dir, variants)


def ablate(spec_path: str | Path, *, out: str | Path | None = None, workers: int | None = None,
           limit: int | None = None, executor: str | None = None, address: str | None = None,
           overwrite: bool = False, progress: bool = True, previews: bool = True) -> AblationReport:
    """Build every variant of the spec (into ``out`` instead of the spec's output when given) through
    ``builder.build_variants``, as ``build`` does one recipe; returns the report (also written to
    <output>/report.md)."""
    from .builder import build_variants

    started = time.perf_counter()
    ablation = load_ablation(spec_path, out)
    recipes = [v.recipe.with_overrides(workers=workers, limit=limit, executor=executor) for v in ablation.variants]
    labels = [{"ablation": ablation.name, "name": v.name, "overrides": v.overrides} for v in ablation.variants]
    summaries = build_variants(recipes, labels=labels, address=address, overwrite=overwrite, progress=progress)
    results = [VariantResult(v, s.out_dir, s.samples, s.bytes, sum(s.timings.values()), s.content_hash)
               for v, s in zip(ablation.variants, summaries)]
    report = AblationReport(ablation, results, time.perf_counter() - started,
                            len({render_key(recipe) for recipe in recipes}))
    if previews:
        from .preview import panorama_preview
        for r in results:
            image_path = ablation.out_dir / "previews" / f"{r.variant.name}.png"
            panorama_preview(r.out_dir, image_path)
            report.previews[r.variant.name] = str(image_path.relative_to(ablation.out_dir))
    write_text_atomic(ablation.out_dir / "report.md", report.markdown())
    return report
