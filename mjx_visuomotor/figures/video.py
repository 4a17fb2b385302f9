"""Episode videos: a closed-loop episode as an MP4 (and a small GIF), the views the policy saw side by side.

    frames = video.episode_frames({"hand": hand, "external_0": ext}, success)   # (T, H, W, 3) uint8
    video.write_mp4(path, frames, fps=10)
    video.write_gif(path, frames[::2], fps=5, width=320)

Each frame is the hand view and the external view at the policy's own resolution, scaled up by a whole factor
(nearest neighbour: the pixels the policy saw, not a resampled picture), with a strip underneath giving the step
and the outcome so far: "placed" in green from the step the cube is on the target, "failed" in red on the last
frame of an episode that never got there. MP4s go through imageio-ffmpeg's own ffmpeg binary (H.264, yuv420p,
so every common player opens them); GIFs through Pillow. Both are written to a temporary file beside the target
and renamed into place, so an interrupted write leaves no half file.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

STRIP = 22  # px of caption under the views
MIN_VIEW = 192  # each view is scaled up by the smallest whole factor that makes it at least this tall
GREEN, RED, WHITE = (40, 170, 60), (200, 40, 40), (235, 235, 235)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one bitmap size only
        return ImageFont.load_default()


def episode_frames(views: Mapping[str, np.ndarray], success: Sequence[bool] | np.ndarray, *,
                   title: str = "") -> np.ndarray:
    """(T, H', W', 3) uint8 frames of one episode: `views` name -> (T, H, W, 3) uint8 images, laid out left to
    right in the given order; success: (T,) whether the task is done after each step. ValueError on shapes that
    do not agree."""
    from PIL import Image, ImageDraw

    if not views:
        raise ValueError("episode_frames needs at least one view")
    arrays = [np.asarray(v) for v in views.values()]
    t, h = arrays[0].shape[0], arrays[0].shape[1]
    for name, a in zip(views, arrays, strict=True):
        if a.ndim != 4 or a.shape[-1] != 3 or a.dtype != np.uint8 or a.shape[:2] != (t, h):
            raise ValueError(f"view {name!r} has shape {a.shape} {a.dtype}; every view must be (T={t}, H={h}, W, 3) "
                             f"uint8")
    ok = np.asarray(success, bool)
    if ok.shape != (t,):
        raise ValueError(f"success has shape {ok.shape}; expected ({t},), one per frame")
    scale = -(-MIN_VIEW // h)
    row = np.concatenate([a.repeat(scale, 1).repeat(scale, 2) for a in arrays], axis=2)
    height, width = row.shape[1] + STRIP, row.shape[2]
    height, width = height + height % 2, width + width % 2  # H.264 in yuv420p needs even sides
    first = int(np.argmax(ok)) if ok.any() else None
    font = _font(14)
    out = np.zeros((t, height, width, 3), np.uint8)
    for i in range(t):
        img = Image.new("RGB", (width, height))
        img.paste(Image.fromarray(row[i]), (0, 0))
        draw = ImageDraw.Draw(img)
        y = row.shape[1] + 3
        draw.text((6, y), f"{title}  step {i + 1}/{t}".strip(), fill=WHITE, font=font)
        if first is not None and i >= first:
            label, colour = f"placed at step {first + 1}", GREEN
        elif first is None and i == t - 1:
            label, colour = "failed", RED
        else:
            label, colour = "", WHITE
        if label:
            w = draw.textlength(label, font=font)
            draw.text((width - w - 6, y), label, fill=colour, font=font)
            draw.rectangle([0, 0, width - 1, row.shape[1] - 1], outline=colour, width=3)
        out[i] = np.asarray(img)
    return out


def _check_frames(frames) -> np.ndarray:
    f = np.asarray(frames)
    if f.ndim != 4 or f.shape[-1] != 3 or f.dtype != np.uint8 or len(f) == 0:
        raise ValueError(f"frames have shape {f.shape} {f.dtype}; expected (T >= 1, H, W, 3) uint8")
    return f


def _check_fps(fps) -> float:
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 240:
        raise ValueError(f"fps={fps!r} must be a number in (0, 240]")
    return float(fps)


@contextlib.contextmanager
def _ffmpeg_subprocess():
    """imageio-ffmpeg starts ffmpeg with subprocess (fork + exec): the child runs no Python, so JAX's warning that
    forking a multithreaded process may deadlock does not apply to it."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        yield


def _tmp(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


def write_mp4(path: str | os.PathLike, frames, fps: float = 10) -> pathlib.Path:
    """Write (T, H, W, 3) uint8 frames (even H and W) as an H.264 MP4, atomically; returns the path."""
    import imageio_ffmpeg

    f, fps = _check_frames(frames), _check_fps(fps)
    if f.shape[1] % 2 or f.shape[2] % 2:
        raise ValueError(f"frames are {f.shape[2]}x{f.shape[1]} px; H.264 (yuv420p) needs even sides")
    path = pathlib.Path(path)
    tmp = _tmp(path)
    try:
        with _ffmpeg_subprocess():
            writer = imageio_ffmpeg.write_frames(str(tmp), (f.shape[2], f.shape[1]), fps=fps, codec="libx264",
                                                 pix_fmt_out="yuv420p", macro_block_size=1, quality=8,
                                                 ffmpeg_log_level="error")
            writer.send(None)
            for frame in f:
                writer.send(np.ascontiguousarray(frame))
            writer.close()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_gif(path: str | os.PathLike, frames, fps: float = 5, width: int | None = 320) -> pathlib.Path:
    """Write frames as a looping GIF (scaled to `width` px wide when given, for a README), atomically."""
    from PIL import Image

    f, fps = _check_frames(frames), _check_fps(fps)
    images = [Image.fromarray(x) for x in f]
    if width is not None and width < f.shape[2]:
        size = (width, round(f.shape[1] * width / f.shape[2]))
        images = [im.resize(size, Image.Resampling.LANCZOS) for im in images]
    path = pathlib.Path(path)
    tmp = _tmp(path)
    try:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps),
                       loop=0, optimize=True)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_mp4(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """Decode an MP4 back to (T, H, W, 3) uint8 frames and ffmpeg's metadata (fps, size): what tests check."""
    import imageio_ffmpeg

    with _ffmpeg_subprocess():
        reader = imageio_ffmpeg.read_frames(str(path))
        meta = next(reader)
        w, h = meta["size"]
        frames = [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8), meta


class EpisodeVideos:
    """Writes closed-loop episodes as MP4s into `folder` as their rollouts arrive (an `on_rollout` callback of
    `scoring.closed_loop_success`): the first `limit` episodes, `PREFIXepisode_NNN_placed.mp4` or `..._failed.mp4`
    (NNN the episode id), and `PREFIXpreview.gif` (the first of them, every other frame, 320 px wide). The control
    rate is 20 Hz, so the default 10 frames/s plays at half speed. `paths` lists what was written."""

    def __init__(self, folder: str | os.PathLike, limit: int = 10, *, fps: float = 10, title: str = "",
                 gif: bool = True, prefix: str = ""):
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
            raise ValueError(f"limit={limit!r} must be an int >= 1")
        self.folder, self.limit, self.fps, self.title, self.gif = pathlib.Path(folder), limit, _check_fps(fps), \
            title, gif
        self.prefix = prefix
        self.paths: list[pathlib.Path] = []

    def __call__(self, res) -> None:
        if len(self.paths) >= self.limit + (1 if self.gif else 0) or not res.images:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        views = ["hand"] + sorted(k for k in res.images if k != "hand")
        for i in range(res.batch_size):
            if sum(p.suffix == ".mp4" for p in self.paths) >= self.limit:
                break
            ok = res.success[i]
            frames = episode_frames({v: res.images[v][i] for v in views if v in res.images}, ok, title=self.title)
            name = f"{self.prefix}episode_{int(res.episode_ids[i]):03d}_{'placed' if ok[-1] else 'failed'}"
            self.paths.append(write_mp4(self.folder / f"{name}.mp4", frames, self.fps))
            if self.gif and not any(p.suffix == ".gif" for p in self.paths):
                self.paths.append(write_gif(self.folder / f"{self.prefix}preview.gif", frames[::2], self.fps / 2))
