"""The dataset card (README.md) written next to the data. Its YAML header is the Hugging Face metadata:
``configs`` (every table, each split's files) so that ``datasets.load_dataset(<folder>)`` finds them, and
licence, task and size categories and ``dataset_info`` features, so that the Hub shows and filters it."""
from __future__ import annotations

import yaml

from .depth import NO_HIT_RGB, DepthEncoding
from .description import DEFAULT_TABLE, INFO, DatasetDescription, made_with


# The Hugging Face size bucket of a row count: (upper bound, name), the first bound above the count.
SIZE_CATEGORIES = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"),
                   (10_000_000, "1M<n<10M"), (100_000_000, "10M<n<100M"), (float("inf"), "n>100M"))
TASK_CATEGORIES = ("robotics", "image-text-to-text")


def card_header(description: DatasetDescription) -> dict:
    """The card's YAML metadata: licence (the recipe's ``license``), task and size categories, the tables as
    Hugging Face configs (each split's files) and their features (``dataset_info``)."""
    d = description
    tables = {name: d.tables[name] for name in d.table_names}
    return {
        "pretty_name": d.name,
        "license": d.recipe["license"],
        "task_categories": list(TASK_CATEGORIES),
        "size_categories": [size_category(d.counts.steps)],
        "tags": ["vision-language-navigation", "dataforge"],
        "configs": [{"config_name": name, **({"default": True} if name == DEFAULT_TABLE else {}),
                     "data_files": [{"split": split, "path": path} for split, path in table.data_files.items()]}
                    for name, table in tables.items()],
        "dataset_info": [{"config_name": name, "features": [card_feature(column, f.hf)
                                                            for column, f in table.features.items()]}
                         for name, table in tables.items()],
    }


def size_category(rows: int) -> str:
    return next(name for bound, name in SIZE_CATEGORIES if rows < bound)


def card_feature(name: str | None, hf) -> dict:
    """A column's Hugging Face feature (JSON form) in the card's ``dataset_info`` form: ``dtype`` (with
    ``image``), ``sequence`` for a list, ``list`` of named fields for a list of structs."""
    named = {"name": name} if name is not None else {}
    if isinstance(hf, list):  # a list of structs, written [{field: feature}]
        return {**named, "list": [card_feature(key, sub) for key, sub in hf[0].items()]}
    if hf["_type"] == "Sequence":
        inner = card_feature(None, hf["feature"])
        return {**named, "sequence": inner["dtype"] if set(inner) == {"dtype"} else inner}
    return {**named, "dtype": "image" if hf["_type"] == "Image" else hf["dtype"]}


def dataset_card(description: DatasetDescription) -> str:
    """Markdown card for a built dataset, from its description."""
    d = description
    counts, panorama, conventions = d.counts, d.panorama, d.conventions
    tables = {name: d.tables[name] for name in d.table_names}
    splits = list(tables[DEFAULT_TABLE].data_files)
    lines = [
        "---",
        yaml.safe_dump(card_header(d), sort_keys=False, width=1000).rstrip(),
        "---",
        "",
        f"# {d.name}",
        "",
        f"Built by dataforge {d.dataforge_version} from a recipe with hash `{d.recipe_hash[:16]}`; "
        f"content hash `{d.content_hash[:16]}`.",
        "",
        f"- step rows: {counts.steps}, instruction-reasoning rows: {counts.reasoning}, "
        f"episodes: {counts.episodes}, shards: {counts.shards}",
        f"- panorama: {panorama.format} ({', '.join(panorama.faces)}); depth: {panorama.depth}",
        f"- depth encoding: {_depth_text(d.depth_encoding)}",
        f"- conventions: {conventions.frame}; quaternions {conventions.quaternion}",
        f"- {made_with(d.renderer.to_dict(), d.libraries)}",
        *([balance_line(d.balance)] if d.balance is not None else []),
        "",
        f"Hugging Face splits: {', '.join(f'`{s}`' for s in splits)}, the episode splits (each row's `split` "
        "column), the same names as `dataforge.open(..., split=...)` takes.",
        "",
        "```python",
        "from datasets import load_dataset",
        f"steps = load_dataset(\"<this folder>\", \"steps\", split=\"{splits[0]}\")        # images decode to PIL",
        f"reasoning = load_dataset(\"<this folder>\", \"reasoning\", split=\"{splits[0]}\")",
        "",
        "import pyarrow.dataset as ds",
        f"table = ds.dataset(\"<this folder>/{tables['steps'].path.rsplit('/', 1)[0]}\").to_table(",
        "    columns=[\"sample_id\", \"rgb\", \"actions_text\"], filter=ds.field(\"episode_id\") == \"1\")",
        "```",
        "",
        "## Tasks",
        "",
        "| task | inputs | target |",
        "| --- | --- | --- |",
    ]
    for name, task in d.tasks.items():
        lines.append(f"| {name} | {', '.join(task.inputs)} | {task.target} |")
    if d.dagger is not None:
        lines += ["", "## Closed-loop metrics", "", _dagger_text(d.dagger), "", "| metric | mean |", "| --- | --- |"]
        lines += [f"| {name} | {value:g} |" for name, value in d.dagger.metrics.items()
                  if isinstance(value, float)]
    for name, table in tables.items():
        lines += ["", f"## Columns of `{name}`", "", "| column | type | description |", "| --- | --- | --- |"]
        for column, feature in table.features.items():
            lines.append(f"| {column} | `{feature.dtype}` | {feature.description} |")
    return "\n".join(lines) + "\n"


def balance_line(balance) -> str:
    """The card's line on action rebalancing: how, and the rows per class before and after."""
    config = balance.config
    target = config["target"] if config["target"] == "uniform" else \
        " : ".join(f"{name} {weight:g}" for name, weight in config["target"].items())
    counts = {when: ", ".join(f"{name} {n}" for name, n in c.items())
              for when, c in (("before", balance.counts_before), ("after", balance.counts_after))}
    return (f"- action balance: by {config['by']} to {target}, by {config['method']} (seed {config['seed']}); "
            f"samples per class before: {counts['before']}; after: {counts['after']} (`{balance.file}`: one row "
            "per sample, duplicates refer to their row's images; `dataforge.open(DIR, balanced=True)`)")


def _depth_text(encoding: DepthEncoding) -> str:
    """One line on how depth colours map to metres (the palette itself is in meta/info.json)."""
    return (f"`{encoding.mode}` from {encoding.dmin:g} m to {encoding.dmax:g} m through the "
            f"`{encoding.colormap}` palette ({encoding.levels} colours, listed in {INFO} "
            f"`depth_encoding`); black {NO_HIT_RGB} = no hit")


def _dagger_text(dagger) -> str:
    """Who drove the rollouts and the metrics' one-line summary (VLN-CE's definitions)."""
    from .dagger import summary_line

    config = dagger.config
    return (f"Rollouts of policy `{config['policy']}`, DAgger round {config['round']} (beta = {config['p']}^round), "
            f"labelled with the {'expert' if config['labels'] == 'expert' else 'executed'} actions: "
            f"{summary_line(dagger.metrics)}; one row per rollout in table `rollouts`.")
