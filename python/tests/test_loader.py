"""mimic.LeRobotDataset and mimic.Loader against what LeRobot 0.4.4's reader returned."""

import json

import numpy as np
import pytest

import mimic
from conftest import FIXTURES

EXPECTED = json.loads((FIXTURES / "lerobot" / "tiny_v30_a.expected.json").read_text())
CHUNK = EXPECTED["chunk_size"]
DELTAS = {"action": [i / EXPECTED["fps"] for i in range(CHUNK)]}


V30 = FIXTURES / "lerobot" / "tiny_v30_a"


@pytest.mark.parametrize("name", ["tiny_v30_a", "tiny_v21_a"])
def test_items_equal_lerobots(name):
    ds = mimic.LeRobotDataset(FIXTURES / "lerobot" / name, delta_timestamps=DELTAS)
    v30 = mimic.LeRobotDataset(V30)
    assert len(ds) == EXPECTED["total_frames"]
    assert [e[2] - e[1] for e in ds.episodes] == EXPECTED["episode_lengths"]
    for s in EXPECTED["samples"]:
        item = ds[s["index"]]
        ctx = f"{name} index {s['index']}"
        for key in ("index", "episode_index", "frame_index"):
            assert item[key] == s[key], ctx
        assert item["task"] == s["task"], ctx
        assert item["timestamp"] == pytest.approx(s["timestamp"], abs=1e-6), ctx
        assert item["observation.state"].dtype == np.float32 and item["observation.state"].shape == (14,)
        np.testing.assert_allclose(item["observation.state"], s["observation.state"], atol=1e-6, err_msg=ctx)
        assert item["action"].shape == (CHUNK, 14), ctx
        np.testing.assert_allclose(item["action"], s["action"], atol=1e-6, err_msg=ctx)
        assert item["action_is_pad"].dtype == np.bool_
        assert item["action_is_pad"].tolist() == s["action_is_pad"], ctx
        img = item["observation.images.top"]
        assert list(img.shape) == s["image_shape_chw"] and img.dtype == np.float32, ctx
        assert 0.0 <= img.min() and img.max() <= 1.0
        np.testing.assert_allclose(img.mean(axis=(1, 2)), s["image_channel_mean"], atol=0.01, err_msg=ctx)
        if name == "tiny_v30_a":
            # LeRobot read these pixels from this very file (AV1 decoders may differ by a level or so).
            for yx, rgb in s["image_pixels"].items():
                y, x = map(int, yx.split(","))
                np.testing.assert_allclose(img[:, y, x], rgb, atol=0.03, err_msg=f"{ctx} pixel {yx}")
        else:
            # The v2.1 copy holds the same frames, encoded again into other files: close to the
            # v3.0 frame on the whole, single pixels may move by an encoding step.
            other = v30[s["index"]]["observation.images.top"]
            assert np.abs(img - other).mean() < 0.01, ctx


def test_history_offsets_and_resize():
    ds = mimic.LeRobotDataset(FIXTURES / "lerobot" / "tiny_v30_a",
                              delta_timestamps={"observation.state": [-0.04, -0.02, 0.0], "observation.images.top": [-0.02, 0.0]},
                              image_size=(48, 64))
    first, later = ds[0], ds[5]
    assert first["observation.state"].shape == (3, 14)
    assert first["observation.state_is_pad"].tolist() == [True, True, False]
    # Clamped inside the episode: the padded rows repeat the first frame.
    np.testing.assert_array_equal(first["observation.state"][0], first["observation.state"][2])
    assert later["observation.state_is_pad"].tolist() == [False, False, False]
    np.testing.assert_array_equal(later["observation.state"][0], ds[3]["observation.state"][2])
    assert later["observation.images.top"].shape == (2, 3, 48, 64)
    assert later["observation.images.top_is_pad"].tolist() == [False, False]


def test_bad_requests_are_clear_errors():
    root = FIXTURES / "lerobot" / "tiny_v30_a"
    with pytest.raises(ValueError, match="does not have"):
        mimic.LeRobotDataset(root, delta_timestamps={"observation.velocity": [0.0]})
    with pytest.raises(ValueError, match="not a frame time"):
        mimic.LeRobotDataset(root, delta_timestamps={"action": [0.013]})
    with pytest.raises(ValueError, match="meta"):
        mimic.LeRobotDataset(root / "meta")
    ds = mimic.LeRobotDataset(root)
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_loader_visits_every_row_once_in_a_seeded_order():
    root = FIXTURES / "lerobot" / "tiny_v30_a"
    loader = mimic.Loader(root, batch_size=32, shuffle=True, seed=4, workers=2, delta_timestamps=DELTAS)
    assert len(loader) == 5
    seen = []
    for batch in loader:
        assert batch["action"].shape[1:] == (CHUNK, 14)
        assert batch["observation.images.top"].shape[1:] == (3, 96, 128)
        assert batch["action_is_pad"].shape == (len(batch["index"]), CHUNK)
        seen.extend(batch["index"].tolist())
    assert sorted(seen) == list(range(EXPECTED["total_frames"]))
    again = mimic.Loader(root, batch_size=32, shuffle=True, seed=4, workers=1, delta_timestamps=DELTAS)
    assert next(iter(again))["index"].tolist() == seen[:32]
    # The second epoch is another order; a batch holds the rows of its indices.
    second = [i for b in loader for i in b["index"].tolist()]
    assert second != seen and sorted(second) == sorted(seen)
    ds = loader.dataset
    b = ds.batch([3, 77])
    np.testing.assert_array_equal(b["action"][1], ds[77]["action"])
    np.testing.assert_array_equal(b["observation.images.top"][0], ds[3]["observation.images.top"])
