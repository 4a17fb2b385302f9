"""Episode videos: frames laid out and marked, MP4s that decode back to the same frames, and `mjxv evaluate
--video` writing one playable MP4 per closed-loop episode of the session's smoke run."""

import json

import numpy as np
import pytest
from PIL import Image

from mjx_visuomotor import cli
from mjx_visuomotor.figures import video


def _views(t=6, h=48, seed=0):
    rng = np.random.default_rng(seed)
    return {"hand": rng.integers(0, 255, (t, h, h, 3), np.uint8),
            "external_0": rng.integers(0, 255, (t, h, h, 3), np.uint8)}


def test_frames_show_both_views_at_a_whole_scale_and_mark_the_outcome():
    views = _views()
    placed = np.array([False, False, False, True, True, True])
    frames = video.episode_frames(views, placed)
    scale = 4  # ceil(192 / 48)
    assert frames.shape == (6, 48 * scale + video.STRIP, 2 * 48 * scale, 3) and frames.dtype == np.uint8
    # the views are the policy's pixels, scaled by nearest neighbour (away from the outcome border)
    inner = frames[0, 8:48 * scale - 8, 8:48 * scale - 8]
    np.testing.assert_array_equal(inner, views["hand"][0].repeat(scale, 0).repeat(scale, 1)[8:-8, 8:-8])
    np.testing.assert_array_equal(frames[0, 8:48 * scale - 8, 48 * scale + 8:-8],
                                  views["external_0"][0].repeat(scale, 0).repeat(scale, 1)[8:-8, 8:-8])
    # green border from the step the cube is placed, none before it
    assert tuple(frames[3, 0, 100]) == video.GREEN and tuple(frames[5, 0, 100]) == video.GREEN
    assert tuple(frames[2, 0, 100]) != video.GREEN
    failed = video.episode_frames(views, np.zeros(6, bool))
    assert tuple(failed[-1, 0, 100]) == video.RED and tuple(failed[-2, 0, 100]) != video.RED
    # odd sizes are padded to even ones (H.264 in yuv420p)
    odd = video.episode_frames({"hand": _views(h=45)["hand"]}, placed)
    assert odd.shape[1] % 2 == 0 and odd.shape[2] % 2 == 0


def test_bad_frames_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="external_0"):
        video.episode_frames({"hand": _views()["hand"], "external_0": np.zeros((5, 48, 48, 3), np.uint8)},
                             np.zeros(6, bool))
    with pytest.raises(ValueError, match="one per frame"):
        video.episode_frames(_views(), np.zeros(5, bool))
    with pytest.raises(ValueError, match="even sides"):
        video.write_mp4(tmp_path / "never.mp4", np.zeros((3, 45, 46, 3), np.uint8))
    with pytest.raises(ValueError, match="fps"):
        video.write_mp4(tmp_path / "never.mp4", np.zeros((3, 46, 46, 3), np.uint8), fps=0)
    assert not any(tmp_path.iterdir()), "a refused write left a file"


def test_mp4_decodes_to_the_frames_written_and_gif_loops(tmp_path):
    rng = np.random.default_rng(1)
    # smooth frames (H.264 is lossy: noise would not survive): a moving gradient
    x = np.linspace(0, 255, 96)
    frames = np.stack([np.stack([np.add.outer(x, x)[:, ::-1] / 2 + 4 * t, np.tile(x, (96, 1)),
                                 np.full((96, 96), 40 * (t % 3))], -1) for t in range(12)])
    frames = np.clip(frames + rng.normal(0, 0.5, frames.shape), 0, 255).astype(np.uint8)
    path = video.write_mp4(tmp_path / "a.mp4", frames, fps=10)
    back, meta = video.read_mp4(path)
    assert back.shape == frames.shape and meta["fps"] == 10
    assert np.abs(back.astype(float) - frames).mean() < 3.0  # lossy, but the same picture
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind
    gif = video.write_gif(tmp_path / "a.gif", frames, fps=5, width=48)
    with Image.open(gif) as im:
        assert im.n_frames == 12 and im.size == (48, 48) and im.info["loop"] == 0


def test_evaluate_video_writes_one_playable_mp4_per_episode(smoke_run, tmp_path, capsys):
    out = tmp_path / "videos"
    rc = cli.main(["evaluate", "--checkpoint", str(smoke_run), "--video", str(out), "--episodes", "4", "--json",
                   "--no-progress", "--workers", "1"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0
    mp4 = sorted(out.glob("*.mp4"))
    assert len(mp4) == 4 and (out / "preview.gif").is_file()
    placed = res["closed_loop"]["episode_success"]
    assert [p.name for p in mp4] == [f"episode_{i:03d}_{'placed' if ok else 'failed'}.mp4"
                                     for i, ok in enumerate(placed)]
    frames, _ = video.read_mp4(mp4[0])
    size = 48  # the smoke preset's frames, shown at 4x
    assert frames.shape == (40, 4 * size + video.STRIP, 2 * 4 * size, 3)  # one frame per control step
    assert res["videos"] == [str(p) for p in [mp4[0], out / "preview.gif", *mp4[1:]]]
    # a folder that holds videos already is refused before any work
    rc = cli.main(["evaluate", "--checkpoint", str(smoke_run), "--video", str(out), "--episodes", "4"])
    assert rc == 2 and "holds episode videos already" in capsys.readouterr().err
    rc = cli.main(["evaluate", "--checkpoint", str(smoke_run), "--video", str(out / "x"), "--episodes", "0"])
    assert rc == 2 and "--episodes is 0" in capsys.readouterr().err
