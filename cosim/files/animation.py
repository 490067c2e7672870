"""The run as an animation in both images, like the paper's Figs. 7 (static helix) and 11
(deforming target): at each shown frame the reference path as the cameras see it then, the
performed path so far and the laser spot.

A GIF (Pillow), which every browser and viewer plays: at most ``MAX_FRAMES`` frames of the
run, evenly spread over it, at ``FPS`` frames per second. The axes are drawn once and only the
moving parts at each frame (blitting), so that it takes about a second; sweeps and studies leave
it out unless asked. matplotlib is imported inside the functions only.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.files.plots import (
    ERROR_COLOR,
    SIDES,
    _image_size,
    _view,
    image_references,
    new_figure,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from cosim.run.closed_loop import RunResult

__all__ = ["FPS", "MAX_FRAMES", "animation_frames", "write_animation"]

MAX_FRAMES = 60     # frames of the run drawn at most
FPS = 10            # animation frames per second
DPI = 80
COLORS = 96         # GIF palette


def animation_frames(count: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Indices of the run's frames that the animation shows: all of ``count`` up to
    ``max_frames``, else ``max_frames`` spread evenly, the first and last included."""
    if count <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.linspace(0, count - 1, min(count, max_frames)).round().astype(int))


class _Panel:
    """One image's artists, updated frame by frame."""

    def __init__(self, ax: Axes, side: str, references: np.ndarray, spot: np.ndarray):
        self.references, self.spot = references, spot
        (self.reference,) = ax.plot([], [], ".-", color="k", lw=1.0, ms=3,
                                    label="reference (as seen now)")
        (self.trail,) = ax.plot([], [], color=ERROR_COLOR, lw=1.2, label="performed so far")
        (self.glow,) = ax.plot([], [], "o", color=ERROR_COLOR, ms=16, alpha=0.25)
        (self.laser,) = ax.plot([], [], "o", mfc="w", mec=ERROR_COLOR, mew=2.5, ms=8,
                                label="laser spot")
        ax.set_title(f"{side.capitalize()} image", fontsize=10)
        self.artists = (self.reference, self.trail, self.glow, self.laser)
        for artist in self.artists:
            artist.set_animated(True)

    def show(self, k: int) -> None:
        reference = self.references[min(k, len(self.references) - 1)]
        self.reference.set_data(*reference.T)
        self.trail.set_data(*self.spot[: k + 1].T)
        for artist in (self.glow, self.laser):
            artist.set_data(self.spot[k : k + 1, 0], self.spot[k : k + 1, 1])


def _panels(result: RunResult, title: str) -> tuple[Any, list[_Panel], Any]:
    """The figure (both images around the path, at their aspect), its panels and the text
    that tells the time."""
    fig = new_figure(10, 5.4, dpi=DPI)
    axes = fig.subplots(1, 2)
    references = image_references(result)
    panels = []
    for ax, side in zip(axes, SIDES, strict=True):
        spot = np.column_stack([result.frames[f"true_{side}_u"],
                                result.frames[f"true_{side}_v"]])
        panels.append(_Panel(ax, side, references[side], spot))
        width, height = _image_size(result, side)
        (u0, u1), (v0, v1) = _view(references[side], spot, minimum=40.0)
        ax.set(xlim=(max(u0, 0), min(u1, width)), ylim=(min(v1, height), max(v0, 0)),
               aspect="equal", xlabel="u (px)", ylabel="v (px)")
        ax.set_facecolor("0.97")
        ax.grid(alpha=0.2)
    fig.legend(handles=panels[0].artists[:2] + panels[0].artists[3:], fontsize=8,
               loc="outside lower center", ncols=3)
    clock = fig.suptitle(f"{title}\n(time and errors)", fontsize=9)  # two lines of room
    clock.set_animated(True)
    return fig, panels, clock


def _frame_text(result: RunResult, k: int, title: str) -> str:
    frames = result.frames
    return (f"{title}\nt = {frames['time'][k]:.2f} s (frame {k}):  e_L = "
            f"{frames['e_L_px'][k]:.3g} px,  e_R = {frames['e_R_px'][k]:.3g} px,  "
            f"e_w = {frames['e_w_mm'][k]:.3g} mm")


def _render(result: RunResult, title: str, indices: np.ndarray) -> list[Any]:
    """The animation's frames as RGB images: the figure drawn once without its moving parts,
    then at each frame that background with the moving parts drawn over it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    fig, panels, clock = _panels(result, title)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    fig.set_layout_engine("none")  # the layout is done: keep it
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in indices:
        canvas.restore_region(background)
        for panel in panels:
            panel.show(int(k))
            for artist in panel.artists:
                panel.reference.axes.draw_artist(artist)
        clock.set_text(_frame_text(result, int(k), title))
        fig.draw_artist(clock)
        images.append(Image.frombuffer("RGBA", canvas.get_width_height(),
                                       bytes(canvas.buffer_rgba())).convert("RGB"))
    return images


def _palette(images: list[Any]) -> Any:
    """One GIF palette for all frames, from a few of them side by side."""
    from PIL import Image

    width, height = images[0].size
    sheet = Image.new("RGB", (width * len(images), height))
    for n, image in enumerate(images):
        sheet.paste(image, (n * width, 0))
    return sheet.quantize(COLORS, method=Image.Quantize.MEDIANCUT)


def write_animation(result: RunResult, out_dir: Path, *, title: str = "",
                    max_frames: int = MAX_FRAMES, fps: int = FPS) -> Path | None:
    """Write ``animation.gif`` of the run into ``out_dir``, complete or not at all, and return
    its path (None for a run without frames): ``animation_frames`` of the run, looping.

    Parameters
    ----------
    result : RunResult
        A finished closed-loop run.
    out_dir : Path
        Destination folder.
    title : str
        Shown above the images, with the time and the errors of each frame.
    max_frames : int
        Frames of the run drawn at most.
    fps : int
        Animation frames per second.
    """
    from PIL import Image

    indices = animation_frames(len(result.frames["time"]), max_frames)
    if not len(indices):
        return None
    images = _render(result, title, indices)
    palette = _palette([images[0], images[len(images) // 2], images[-1]])
    frames = [image.quantize(palette=palette, dither=Image.Dither.NONE) for image in images]
    path = Path(out_dir) / "animation.gif"
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    frames[0].save(partial, format="GIF", save_all=True, append_images=frames[1:],
                   duration=round(1000 / fps), loop=0)
    os.replace(partial, path)
    return path
