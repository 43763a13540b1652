"""Frame sources of `flatport measure`: a video file (OpenCV's video I/O) or a folder / glob of images.

A source has `frame_count`, `size` (width, height) [px], `name` (the file name the exports carry) and
`read(i)` -> uint8 RGB (H, W, 3). Frames whose size differs from the rig's image_size are refused, naming both.
A small cache keeps the frames last read (stepping back and forth, and the snap reading the same frame).
"""

import collections
import glob
from pathlib import Path

import numpy as np

from flatport import opencv_adapter

CACHE_FRAMES = 16
GREY_FRAMES = 4


class _Images:
    def __init__(self, files, label):
        self.files = files
        self.frame_count = len(files)
        self.name = label
        first = opencv_adapter.read_image(files[0])
        self.size = (int(first.shape[1]), int(first.shape[0]))

    def read(self, i):
        img = opencv_adapter.read_image(self.files[i])
        if img.dtype != np.uint8:
            img = (img >> 8).astype(np.uint8)
        return np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img


class FrameSource:
    """Frames of one camera; `option` ("--left") names the source in errors."""

    def __init__(self, spec, option, image_size=None):
        self.option = option
        path = Path(spec)
        if path.is_dir():
            files = sorted(f for f in path.iterdir() if f.is_file() and opencv_adapter.can_read_image(f))
            if not files:
                raise ValueError(f"{option} {spec}: the folder holds no images OpenCV can read")
            self._src = _Images(files, path.name)
        elif path.is_file():
            if opencv_adapter.can_read_image(path):
                self._src = _Images([path], path.name)
            else:
                self._src = opencv_adapter.VideoReader(path)
                self._src.name = path.name
        elif any(c in str(spec) for c in "*?["):
            files = sorted(Path(f) for f in glob.glob(str(spec)) if opencv_adapter.can_read_image(f))
            if not files:
                raise ValueError(f"{option} {spec}: the pattern matches no images OpenCV can read")
            self._src = _Images(files, Path(str(spec)).parent.name or "images")
        else:
            raise ValueError(f"{option} {spec}: no such file, folder or glob")
        self.frame_count = int(self._src.frame_count)
        self.size = tuple(self._src.size)
        self.name = self._src.name
        self.spec = str(spec)
        if image_size is not None and tuple(image_size) != self.size:
            w, h = image_size
            raise ValueError(
                f"{option} {spec}: frames are {self.size[0]}x{self.size[1]} px but the rig's image_size is "
                f"{w}x{h}; measure the videos the rig was calibrated for (or recalibrate at this size)"
            )
        self._cache = collections.OrderedDict()
        self._grey = collections.OrderedDict()

    def check_index(self, i):
        """The frame index as an int, or ValueError when outside the decoder's count."""
        try:
            k = int(i)
        except (TypeError, ValueError):
            raise ValueError(f"frame must be an integer, got {i!r}") from None
        if k != i or not 0 <= k < self.frame_count:
            raise ValueError(f"{self.option}: frame {i!r} is outside 0..{self.frame_count - 1}")
        return k

    def read(self, i):
        k = self.check_index(i)
        if k in self._cache:
            self._cache.move_to_end(k)
            return self._cache[k]
        img = np.ascontiguousarray(self._src.read(k))
        if (img.shape[1], img.shape[0]) != self.size:
            raise ValueError(f"{self.option}: frame {k} is {img.shape[1]}x{img.shape[0]} px, not {self.size}")
        self._cache[k] = img
        while len(self._cache) > CACHE_FRAMES:
            self._cache.popitem(last=False)
        return img

    def grey(self, i):
        """Frame i as float64 grey (H, W), kept for the last few frames (each snap reads two)."""
        k = self.check_index(i)
        if k not in self._grey:
            self._grey[k] = opencv_adapter.rgb_to_gray(self.read(k)).astype(np.float64)
            while len(self._grey) > GREY_FRAMES:
                self._grey.popitem(last=False)
        self._grey.move_to_end(k)
        return self._grey[k]
