"""A picture of any shape into the authors' 640x360 frame: letterboxed or cropped, never stretched.

The authors' recordings are 16:9 (1280x720) and ``cv2.resize`` takes them to 640x360 unchanged in shape.
Other footage (4:3 phones, portrait clips, drones) has to be boxed:

- ``letterbox`` (the default) scales the whole picture to fit inside 640x360 and pads the rest with black:
  everything the labeller saw stays in view -- the landmark at the edge of a wide lens included;
- ``crop`` scales the picture to cover 640x360 and cuts the centre out: no bars, the edges are lost.

A 16:9 picture gives the same frame either way. The choice is recorded with the episode (its
``.prepared.json``) and is part of its fingerprint, so changing it redoes the episode.

    >>> fit_image(Image.new("RGB", (640, 480), "red"), "letterbox").getbbox()   # 4:3: bars left and right
    (80, 0, 560, 360)
    >>> fit_image(Image.new("RGB", (640, 480), "red"), "crop").getbbox()        # 4:3: top and bottom cut
    (0, 0, 640, 360)
"""

from __future__ import annotations

from PIL import Image

WIDTH, HEIGHT = 640, 360  # the authors' frame size (preprocess ``output_size``)
FITS = ("letterbox", "crop")
BAR = (0, 0, 0)


def fit_image(image: Image.Image, fit: str, size: tuple[int, int] = (WIDTH, HEIGHT),
              stretch: tuple[float, float] = (1, 1)) -> Image.Image:
    """``image`` (RGB, upright) boxed into ``size`` by ``fit`` (one of :data:`FITS`), in one resize.

    ``stretch`` scales the stored pixels to the displayed picture (an anamorphic file's sample aspect ratio:
    ``(4/3, 1)`` shows a 1440x1080 picture as 1920x1080); the box is worked out on the displayed picture and
    taken from the stored one, so no widened copy is ever made."""
    if fit not in FITS:
        raise ValueError(f"fit must be one of {', '.join(FITS)}; got {fit!r}")
    width, height = size
    w, h = image.size
    sx, sy = stretch
    if (w, h) == size and sx == sy == 1:
        return image
    shown_w, shown_h = w * sx, h * sy
    if fit == "crop":
        scale = max(width / shown_w, height / shown_h)
        box_w, box_h = width / scale / sx, height / scale / sy  # the part of the source that is kept
        left, top = (w - box_w) / 2, (h - box_h) / 2
        return image.resize(size, Image.Resampling.BILINEAR, box=(left, top, left + box_w, top + box_h))
    scale = min(width / shown_w, height / shown_h)
    inner = (max(1, min(width, round(shown_w * scale))), max(1, min(height, round(shown_h * scale))))
    canvas = Image.new("RGB", size, BAR)
    canvas.paste(image.resize(inner, Image.Resampling.BILINEAR), ((width - inner[0]) // 2, (height - inner[1]) // 2))
    return canvas
