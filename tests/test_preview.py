"""Contact sheets: the documented layout, every panel showing its stored image, and the CLI."""
from pathlib import Path

import numpy as np
import pytest

from dataforge.cli import main
from dataforge.depth import palette as depth_palette
from dataforge.description import DatasetDescription
from dataforge.errors import InputError
from dataforge.images import decode_image
from dataforge import preview as preview_module
from dataforge.preview import (CAPTION, GAP, LINE, MARGIN, MIN_TEXT_WIDTH, SECTION, contact_sheet,
                               default_sample_id, font_file, panorama_preview, panorama_sheet, preview, read_rows,
                               sheet_font, step_row, text_script, text_width, wrap_text)


def text_lines(*texts, width):
    return sum(len(wrap_text(text, width - 2 * MARGIN)) for text in texts)


def sheet_texts(row):
    """The header, instruction and actions texts the preview module documents for a row."""
    x, y, z = row["position"]
    header = (f"{row['sample_id']} | scene {row['scene_id']} | step {row['step']} of 0..{row['num_steps'] - 1} | "
              f"position ({x:.2f}, {y:.2f}, {z:.2f}) m | heading {np.degrees(row['yaw']):.1f} deg")
    actions = "next actions: " + " | ".join(f"{i + 1}. {a['text']}" for i, a in enumerate(row["actions"]))
    return header, f"instruction: {row['instruction']}", actions


def assert_panels_show(sheet, boxes, sources):
    """Each named box of the sheet holds exactly its source image, and none is blank."""
    for name, image in sources.items():
        x, y, w, h = boxes[name]
        assert (h, w) == image.shape[:2], name
        np.testing.assert_array_equal(sheet[y:y + h, x:x + w], image, err_msg=name)
        assert image.std() > 0, f"{name} is blank"


def step_sources(row):
    sources = {"rgb": decode_image(row["rgb"]["bytes"])}
    for column in ("history", "pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth"):
        for i, image in enumerate(row.get(column, [])):
            sources[f"{column}[{i}]"] = decode_image(image["bytes"])
    return sources


def test_the_default_sample_is_the_middle_step_of_the_first_episode(eco_cubemap):
    first = read_rows(eco_cubemap, ["demo/1/0"])["demo/1/0"]
    assert default_sample_id(eco_cubemap) == f"demo/1/{first['num_steps'] // 2}"


def test_cubemap_sheet_has_the_documented_layout_and_shows_every_image(eco_cubemap, tmp_path):
    sample_id = default_sample_id(eco_cubemap)
    out = preview(eco_cubemap, tmp_path / "sheets" / "sheet.png")
    sheet = decode_image(out.read_bytes())
    row = step_row(eco_cubemap, sample_id)
    rendered, boxes = contact_sheet(row, DatasetDescription.read(eco_cubemap))
    np.testing.assert_array_equal(sheet, rendered)

    n_history = len(row["history"])
    assert n_history == 4
    width = 2 * MARGIN + max((n_history + 1) * 48 + n_history * GAP, 2 * (4 * 40 + 3 * GAP) + SECTION, MIN_TEXT_WIDTH)
    lines = text_lines(*sheet_texts(row), width=width) + 1  # + the legend line
    height = 2 * MARGIN + 6 * GAP + lines * LINE + (CAPTION + 36) + 2 * (CAPTION + 40)
    assert sheet.shape == (height, width, 3)

    assert_panels_show(sheet, boxes, step_sources(row))
    # history then "now" in one row; t's faces on the left, t+1's SECTION further right; depth under RGB
    assert [boxes[f"history[{i}]"][0] for i in range(4)] + [boxes["rgb"][0]] == \
        [MARGIN + i * (48 + GAP) for i in range(5)]
    assert boxes["next_pano_rgb[0]"][0] == MARGIN + 4 * 40 + 3 * GAP + SECTION
    assert boxes["pano_depth[2]"][1] == boxes["pano_rgb[2]"][1] + 40 + GAP + CAPTION
    assert boxes["pano_rgb[0]"][1] == boxes["rgb"][1] + 36 + GAP + CAPTION
    legend = boxes["depth_legend"]
    palette = depth_palette(DatasetDescription.read(eco_cubemap).depth_encoding.colormap)
    np.testing.assert_array_equal(sheet[legend[1], legend[0]], palette[0])  # dmin at the left


def test_equirect_sheet_fills_in_history_stored_as_references(eco_equirect, eco_cubemap):
    sample_id = default_sample_id(eco_equirect)
    row = step_row(eco_equirect, sample_id)
    stored = read_rows(eco_equirect, [sample_id])[sample_id]
    assert stored["history"] == [] and len(stored["history_steps"]) == 4
    referenced = read_rows(eco_equirect, [f"demo/1/{s}" for s in stored["history_steps"]])
    assert row["history"] == [referenced[f"demo/1/{s}"]["rgb"] for s in stored["history_steps"]]
    # the same poses and camera as the cubemap build, whose history is embedded
    assert row["history"] == step_row(eco_cubemap, sample_id)["history"]

    sheet, boxes = contact_sheet(row, DatasetDescription.read(eco_equirect))
    assert_panels_show(sheet, boxes, step_sources(row))
    assert boxes["pano_rgb[0]"][2:] == (48, 24) and "pano_rgb[1]" not in boxes
    assert boxes["next_pano_depth[0]"][0] == MARGIN + 48 + SECTION
    assert sheet.shape[1] == 2 * MARGIN + MIN_TEXT_WIDTH


def test_the_last_step_shows_its_own_panorama_as_the_next_one(eco_cubemap):
    first = read_rows(eco_cubemap, ["demo/1/0"])["demo/1/0"]
    last = step_row(eco_cubemap, f"demo/1/{first['num_steps'] - 1}")
    assert last["next_pano_rgb"] == last["pano_rgb"] and last["actions"][0]["kind"] == "stop"
    sheet, boxes = contact_sheet(last, DatasetDescription.read(eco_cubemap))
    assert_panels_show(sheet, boxes, step_sources(last))


def test_panorama_preview_puts_rgb_faces_above_depth_faces(eco_cubemap, tmp_path):
    out = panorama_preview(eco_cubemap, tmp_path / "previews" / "pano.png")
    image = decode_image(out.read_bytes())
    sample_id = default_sample_id(eco_cubemap)
    row = read_rows(eco_cubemap, [sample_id])[sample_id]
    sheet, boxes = panorama_sheet(row, DatasetDescription.read(eco_cubemap))
    np.testing.assert_array_equal(image, sheet)
    width = 2 * MARGIN + 4 * 40 + 3 * GAP
    title_lines = len(wrap_text(sample_id, width - 2 * MARGIN))
    assert image.shape == (2 * MARGIN + 2 * GAP + title_lines * LINE + 2 * (CAPTION + 40), width, 3)
    sources = {f"{c}[{j}]": decode_image(row[c][j]["bytes"]) for c in ("pano_rgb", "pano_depth") for j in range(4)}
    assert_panels_show(image, boxes, sources)
    assert all(boxes[f"pano_depth[{j}]"][1] > boxes[f"pano_rgb[{j}]"][1] for j in range(4))


def test_wrap_text_keeps_every_line_within_the_width():
    pixels = text_width

    text = "Walk out of the office through the door behind you and stop next to the teal tv stand."
    lines = wrap_text(text, 150)
    assert " ".join(lines) == text and len(lines) > 1 and max(map(pixels, lines)) <= 150
    assert pixels(lines[0] + " " + lines[1].split()[0]) > 150  # each line is as full as it can be
    word = wrap_text("x" * 200, 100)
    assert "".join(word) == "x" * 200 and max(map(pixels, word)) <= 100


def test_an_unknown_sample_names_the_field(eco_cubemap, tmp_path):
    with pytest.raises(InputError) as err:
        preview(eco_cubemap, tmp_path / "x.png", sample_id="demo/1/9999")
    assert err.value.field == "sample" and "demo/1/9999" in str(err.value)


def test_cli_preview_writes_the_chosen_sample(eco_cubemap, tmp_path, capsys):
    out = tmp_path / "step3.png"
    assert main(["preview", str(eco_cubemap), "--sample", "demo/2/3", "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"demo/2/3 -> {out}"
    sheet, _ = contact_sheet(step_row(eco_cubemap, "demo/2/3"), DatasetDescription.read(eco_cubemap))
    np.testing.assert_array_equal(decode_image(out.read_bytes()), sheet)
    assert main(["preview", str(tmp_path), "-o", str(out)]) == 2
    assert "meta/info.json: missing" in capsys.readouterr().err


def test_without_a_panorama_the_sheet_has_the_frames_and_text_only(eco_small, eco_cache, tmp_path, monkeypatch):
    from dataforge.builder import build
    from dataforge.recipe import load_recipe

    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml").with_overrides(
        out=tmp_path / "mono", overrides={**eco_small, "inputs.limit": 1, "panorama.enabled": False,
                                          "tasks": ["action"]})
    dataset_dir = build(recipe, progress=False).out_dir
    row = step_row(dataset_dir, default_sample_id(dataset_dir))
    sheet, boxes = contact_sheet(row, DatasetDescription.read(dataset_dir))
    assert set(boxes) == {"rgb"} | {f"history[{i}]" for i in range(4)}
    assert_panels_show(sheet, boxes, step_sources(row))
    width = 2 * MARGIN + MIN_TEXT_WIDTH
    lines = text_lines(*sheet_texts(row), width=width)
    assert sheet.shape == (2 * MARGIN + 3 * GAP + lines * LINE + CAPTION + 36, width, 3)
    with pytest.raises(InputError) as err:
        panorama_preview(dataset_dir, tmp_path / "pano.png")
    assert err.value.field == "panorama.enabled"


HINDI = "बाएं मुड़ें और सीढ़ियों के पास रुकें"
TELUGU = "ఎడమవైపు తిరిగి మెట్ల దగ్గర ఆగండి"


@pytest.mark.parametrize("text, script", [(HINDI, "devanagari"), (TELUGU, "telugu")])
def test_hindi_and_telugu_instructions_are_drawn_with_real_glyphs(text, script):
    """RxR instructions: every character has a glyph in the font picked for its script (none is drawn as the
    empty box of a missing glyph). ./dev setup installs the fonts."""
    assert text_script(text) == script
    assert font_file(script) is not None, f"no {script} font: run ./dev setup"
    font = sheet_font(script, 14)
    missing = np.asarray(font.getmask("\ue000"))  # a private-use character, in no font
    for ch in set(text) - {" "}:
        mask = np.asarray(font.getmask(ch))
        assert mask.any() and (mask.shape != missing.shape or (mask != missing).any()), ch
    image, _ = sheet_with_text(text)
    assert (image != image[0, 0]).any()


def test_without_a_font_for_the_script_the_text_still_draws_and_a_warning_names_the_package(
        tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(preview_module, "FONT_DIRS", (str(tmp_path),))
    preview_module.font_file.cache_clear()
    preview_module.sheet_font.cache_clear()
    try:
        image, _ = sheet_with_text(HINDI)
    finally:
        preview_module.font_file.cache_clear()
        preview_module.sheet_font.cache_clear()
    assert image.shape[1] == 300
    assert "apt-get install fonts-lohit-deva" in caplog.text


def sheet_with_text(text):
    sheet = preview_module._Sheet(300)
    sheet.add_text(text)
    return sheet.draw()
