"""The inputs of `flatport measure`'s tests, benchmark and browser check: a fish of known length swimming past
the demo rig (scaled to 320 x 240 px), 30 frames rendered by data_synth and written as MP4 by OpenCV, and the
rig as the JSON `flatport calibrate-stereo` writes."""

from pathlib import Path

SCALE = 0.25  # the typical 1280 x 960 rig at 320 x 240: 30 frames render in seconds
N_FRAMES = 30
FISH_LENGTH = 0.4  # [m]


def demo_rig(scale=None):
    """The demo rig (data_synth.stereo_rig, 0.2 m baseline) scaled to SCALE."""
    from flatport import data_synth

    return data_synth.scaled_rig(data_synth.stereo_rig(baseline=0.2), SCALE if scale is None else scale)


def save_rig(rig, path):
    """The rig as the JSON `flatport calibrate-stereo` writes."""
    from flatport import calib

    calib.StereoRig(rig.left, rig.right, rig.R, rig.t, rig.image_size).save(path)


def make_inputs(folder, n_frames=N_FRAMES):
    """Write rig.json, left.mp4, right.mp4 into `folder`; return (paths dict, data_synth.FishVideo, rig)."""
    from flatport import data_synth, opencv_adapter

    folder = Path(folder)
    rig = demo_rig()
    video = data_synth.fish_video(rig, n_frames=n_frames, length=FISH_LENGTH)
    paths = {"rig": folder / "rig.json", "left": folder / "left.mp4", "right": folder / "right.mp4"}
    save_rig(rig, paths["rig"])
    opencv_adapter.write_video(paths["left"], video.left, fps=25.0)
    opencv_adapter.write_video(paths["right"], video.right, fps=25.0)
    return paths, video, rig
