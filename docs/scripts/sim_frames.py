"""Draws docs/sim_frames.png from a simulated scene folder: per row one frame's RGB, SLAM left,
SLAM right and RGB ray depth (near = yellow, far = blue, 0 = black).

    egovox sim --seed 7 --seconds 10 --out /tmp/scene
    python3 docs/scripts/sim_frames.py /tmp/scene docs/sim_frames.png 10 50 90

Needs numpy and Pillow.
"""
import sys
from pathlib import Path

import numpy as np
from PIL import Image

GAP = 10


def depth_colour(path: Path, far_mm: float = 6000.0) -> Image.Image:
    d = np.asarray(Image.open(path)).astype(np.float32)
    t = np.clip(d / far_mm, 0.0, 1.0)[..., None]
    near, far = np.array([230, 190, 30.0]), np.array([30, 60, 230.0])
    rgb = (near * (1 - t) + far * t).astype(np.uint8)
    rgb[d == 0] = 0
    return Image.fromarray(rgb)


def main() -> None:
    scene, out, frames = Path(sys.argv[1]), Path(sys.argv[2]), [int(f) for f in sys.argv[3:]]
    rows = []
    for f in frames:
        tiles = [
            Image.open(scene / "rgb" / f"vignette{f:07d}.jpg").convert("RGB"),
            Image.open(scene / "slam_left" / f"frame{f:07d}.png").convert("RGB"),
            Image.open(scene / "slam_right" / f"frame{f:07d}.png").convert("RGB"),
            depth_colour(scene / "depth" / f"depth{f:07d}.png"),
        ]
        rows.append(tiles)
    width = sum(t.width for t in rows[0]) + GAP * (len(rows[0]) - 1)
    height = sum(max(t.height for t in r) for r in rows) + GAP * (len(rows) - 1)
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    y = 0
    for r in rows:
        x = 0
        for t in r:
            canvas.paste(t, (x, y))
            x += t.width + GAP
        y += max(t.height for t in r) + GAP
    canvas.save(out, optimize=True)


if __name__ == "__main__":
    main()
