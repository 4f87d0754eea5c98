"""Depth encodings: normalisation formulas, colour-mapped RGB and millimetre round trips."""
import json

import numpy as np
import pytest

from dataforge import depth
from dataforge.depth import DepthEncoding
from dataforge.recipe import DepthConfig
from dataforge.images import decode_image, encode_image

ENCODINGS = [DepthEncoding(mode, 0.25, 12.0, colormap)
             for mode in ("linear", "inverse", "log") for colormap in ("turbo", "jet", "gray")]


def depth_at(n, enc):
    """The documented formulas, solved for depth."""
    if enc.mode == "linear":
        return enc.dmin + n * (enc.dmax - enc.dmin)
    if enc.mode == "inverse":
        return 1.0 / (1.0 / enc.dmin + n * (1.0 / enc.dmax - 1.0 / enc.dmin))
    return enc.dmin * (enc.dmax / enc.dmin) ** n


def half_step_in_metres(d, enc):
    """Largest error of rounding to the nearest of L levels: half a step times |dd/dn| at its worst within
    half a step of d (dd/dn is monotonic in n for every mode, so the worst is at an end)."""
    half = 0.5 / (enc.levels - 1)
    n = depth.normalize(d, enc).astype(np.float64)
    ends = depth_at(np.clip(np.stack([n - half, n + half]), 0, 1), enc)
    if enc.mode == "linear":
        slope = np.full_like(ends, enc.dmax - enc.dmin)
    elif enc.mode == "inverse":
        slope = ends ** 2 * (1.0 / enc.dmin - 1.0 / enc.dmax)
    else:
        slope = ends * np.log(enc.dmax / enc.dmin)
    return half * slope.max(axis=0)


def sample_depths(enc, rng):
    """(3, 40, 50) depths log-uniform over the range, a few beyond each end, and some no-hit pixels."""
    d = np.exp(rng.uniform(np.log(enc.dmin), np.log(enc.dmax), (3, 40, 50))).astype(np.float32)
    d[0, 0, :5] = [enc.dmin, enc.dmax, enc.dmin / 2, enc.dmax * 3, np.float32(1e-3)]
    d[1, :3] = [0.0], [np.nan], [np.inf]
    return d


@pytest.mark.parametrize("enc", ENCODINGS, ids=lambda e: f"{e.mode}-{e.colormap}")
def test_rgb_round_trip_is_within_one_quantisation_step(enc):
    d = sample_depths(enc, np.random.default_rng(0))
    rgb = depth.encode_rgb(d, enc)
    assert rgb.shape == d.shape + (3,) and rgb.dtype == np.uint8
    decoded = depth.decode_rgb(rgb, enc)
    hit = np.isfinite(d) & (d > 0)
    clipped = np.clip(d, enc.dmin, enc.dmax)
    assert np.all(np.abs(decoded - clipped)[hit] <= half_step_in_metres(clipped, enc)[hit] * 1.0001 + 1e-6)
    assert np.all(decoded[~hit] == 0.0) and np.all(rgb[~hit] == 0)


@pytest.mark.parametrize("enc", ENCODINGS[::3], ids=lambda e: e.mode)
def test_normalize_follows_the_documented_formulas(enc):
    d = np.array([enc.dmin, enc.dmax, depth_at(0.5, enc), depth_at(0.2, enc), 100.0, 0.01])
    np.testing.assert_allclose(depth.normalize(d, enc), [0, 1, 0.5, 0.2, 1, 0], atol=1e-6)
    inside = np.linspace(enc.dmin, enc.dmax, 101)
    np.testing.assert_allclose(depth.denormalize(depth.normalize(inside, enc), enc), inside, rtol=1e-5)


def test_log_and_inverse_steps_are_finer_near_the_camera():
    linear, inverse, log = (DepthEncoding(m, 0.25, 12.0, "turbo") for m in ("linear", "inverse", "log"))
    near, far = np.array([0.5]), np.array([10.0])
    assert half_step_in_metres(near, inverse) < half_step_in_metres(near, log) < half_step_in_metres(near, linear)
    assert half_step_in_metres(far, linear) < half_step_in_metres(far, log) < half_step_in_metres(far, inverse)
    # log keeps the relative step constant: about ln(48) / 255 / 2 = 0.76 %
    np.testing.assert_allclose(half_step_in_metres(np.array([0.5, 5.0]), log) / [0.5, 5.0], 0.0076, rtol=0.01)


def test_no_hit_is_nan_when_normalised_and_zero_metres_when_decoded():
    enc = DepthEncoding("linear", 0.0, 10.0, "turbo")
    n = depth.normalize(np.array([0.0, -1.0, np.nan, np.inf, 5.0]), enc)
    np.testing.assert_array_equal(np.isnan(n), [True, True, True, True, False])
    np.testing.assert_array_equal(depth.denormalize(n, enc), [0, 0, 0, 0, 5.0])


@pytest.mark.parametrize("colormap", ["turbo", "jet"])
def test_colormap_entries_are_distinct_so_decoding_is_unambiguous(colormap):
    colours = depth.palette(colormap).astype(int)
    assert colours.shape == (256, 3)
    distances = np.linalg.norm(colours[:, None] - colours[None], axis=-1)
    np.fill_diagonal(distances, np.inf)
    assert distances.min() >= 2.0  # distinct; neighbours as close as 2 levels, so lossy codecs blur a step
    assert np.linalg.norm(colours, axis=1).min() > 70  # black (no hit) is far from every entry
    # encoded through OpenCV's colormap, and converted from its BGR to RGB: turbo's far end is red
    assert colours[-1, 0] > colours[-1, 2]


def test_gray_keeps_black_for_no_hit():
    enc = DepthEncoding("linear", 0.0, 2.55, "gray")
    rgb = depth.encode_rgb(np.array([0.0, 1e-9, 2.55]), enc)
    np.testing.assert_array_equal(rgb, [[0, 0, 0], [1, 1, 1], [255, 255, 255]])
    assert enc.levels == 255


def test_decoding_needs_only_the_recorded_dict():
    enc = DepthEncoding("log", 0.3, 20.0, "jet")
    record = json.loads(json.dumps(enc.to_dict()))
    assert DepthEncoding.from_dict(record) == enc
    d = sample_depths(enc, np.random.default_rng(1))
    rgb = depth.encode_rgb(d, enc)
    # what a consumer without dataforge does: nearest palette colour -> n -> the mode's formula
    colours = np.asarray(record["palette"])
    index = np.argmin(((rgb[..., None, :].astype(int) - colours) ** 2).sum(-1), axis=-1)
    metres = record["dmin"] * (record["dmax"] / record["dmin"]) ** (index / (len(colours) - 1))
    metres[np.all(rgb == record["no_hit_rgb"], axis=-1)] = 0.0
    np.testing.assert_allclose(metres, depth.decode_rgb(rgb, enc), rtol=1e-6)


def test_from_dict_rejects_a_palette_this_opencv_does_not_have():
    record = DepthEncoding.from_config(DepthConfig()).to_dict()
    record["palette"][3] = [1, 2, 3]
    with pytest.raises(ValueError, match="palette"):
        DepthEncoding.from_dict(record)


def test_decode_after_jpeg_stays_within_a_few_steps():
    enc = DepthEncoding("linear", 0.0, 10.0, "turbo")
    d = np.tile(np.linspace(0.5, 9.5, 224, dtype=np.float32), (224, 1))
    decoded = depth.decode_rgb(decode_image(encode_image(depth.encode_rgb(d, enc), "jpeg", 95)), enc)
    step = 10.0 / 255
    assert np.median(np.abs(decoded - d)) < 2 * step and np.percentile(np.abs(decoded - d), 99) < 6 * step


def test_millimetre_round_trip():
    d = np.array([0.0, np.nan, -2.0, 1e-4, 0.0014, 0.0016, 1.2344, 1.2346, 65.535, 70.0], dtype=np.float32)
    mm = depth.encode_mm(d)
    assert mm.dtype == np.uint16
    np.testing.assert_array_equal(mm, [0, 0, 0, 1, 1, 2, 1234, 1235, 65535, 65535])
    metres = np.random.default_rng(2).uniform(0.001, 65.5, (4, 32, 32)).astype(np.float32)
    assert np.abs(depth.decode_mm(depth.encode_mm(metres)) - metres).max() <= 0.0005 + 1e-6
    assert depth.decode_mm(np.array([0, 1500], np.uint16)).tolist() == [0.0, 1.5]


@pytest.mark.parametrize("kwargs, message", [
    (dict(dmin=2.0, dmax=2.0), "dmin < dmax"),
    (dict(dmin=5.0, dmax=1.0), "dmin < dmax"),
    (dict(dmin=-1.0, dmax=1.0), "dmin < dmax"),
    (dict(dmin=0.0, dmax=np.inf), "finite"),
    (dict(mode="log", dmin=0.0), "dmin > 0"),
    (dict(mode="inverse", dmin=0.0), "dmin > 0"),
    (dict(mode="disparity"), "mode"),
    (dict(colormap="viridis"), "colormap"),
])
def test_invalid_parameters_raise_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DepthEncoding(**{"mode": "linear", "dmin": 0.0, "dmax": 10.0, "colormap": "turbo", **kwargs})


def test_a_recipe_depth_section_gives_its_encoding():
    assert DepthEncoding.from_config(DepthConfig()) == DepthEncoding("log", 0.1, 10.0, "turbo")
    assert DepthEncoding.from_config(DepthConfig(encoding="inverse", dmin=0.5, dmax=20.0, colormap="gray")) == \
        DepthEncoding("inverse", 0.5, 20.0, "gray")


def test_bad_arrays_raise_value_error():
    with pytest.raises(ValueError, match="uint8"):
        depth.decode_rgb(np.zeros((4, 4, 3), np.float32), DepthEncoding.from_config(DepthConfig()))
    with pytest.raises(ValueError, match="uint16"):
        depth.decode_mm(np.zeros((4, 4), np.int32))
