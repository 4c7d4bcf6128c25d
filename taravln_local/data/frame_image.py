"""What a frame may be, and the one decode that proves it is one -- bounded in bytes, pixels and work.

A2A frames are 640x360 JPEGs of about 50 KB (the authors' ``cv2.imwrite``). The bounds leave room for
other datasets in this layout (up to 4K-class frames) while refusing, before any pixel is decoded:

- files over :data:`MAX_FRAME_BYTES` (16 MiB): also caps what a backend reads and base64-encodes;
- headers claiming more than :data:`MAX_FRAME_PIXELS` (4096 x 4096 = 16.7 MP): a 12,000 x 12,000 PNG
  header over a few bytes of data is refused from the header, and Pillow's own decompression-bomb error
  (and warning) becomes the same one-line refusal instead of a traceback;
- formats other than JPEG and PNG: no plugin zoo (EPS would even start Ghostscript);
- files whose structure makes Pillow's Python-level parsers loop: more than :data:`MAX_PNG_CHUNKS` PNG
  chunks, more than :data:`MAX_JPEG_SEGMENTS` JPEG segments before the first scan (16 MiB of empty
  chunks took 6.4 s to open, of empty JPEG comments 8.6 s), or more than :data:`MAX_JPEG_SCANS` scans
  (a progressive JPEG's decode work is scans x blocks); real files have tens of each (libpng writes
  8 KB IDAT chunks, a progressive JPEG about 10 scans). Counting costs at most the cap in steps.

Within these bounds one full decode (``load()``, which unlike ``verify()`` also reads a JPEG's entropy
data, so a truncated JPEG is found) takes about 4 ms for a 640x360 frame and 0.2-0.3 s for a 4096 x 4096
one (2 shared cores; ``verify()`` took 0.04 ms and let truncated JPEGs through).

    >>> decode_frame(Path("frame_0'0.jpg").read_bytes())
    (640, 360)
    >>> decode_frame(png_header_only(12000, 12000))
    BadFrame: image header says 144,000,000 pixels, over the bound of 16,777,216 (a decompression bomb)
"""

from __future__ import annotations

import io
import re
import warnings

MAX_FRAME_BYTES = 16 << 20
MAX_FRAME_PIXELS = 4096 * 4096
MAX_JPEG_SCANS = 64
MAX_JPEG_SEGMENTS = 1024
MAX_PNG_CHUNKS = 4096
FORMATS = ("JPEG", "PNG")
_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG = b"\xff\xd8"
_SOS = b"\xff\xda"  # start-of-scan; entropy-coded data stuffs every 0xFF, so a count bounds the scans


class BadFrame(ValueError):
    """A frame that is not a decodable image within the bounds; ``str()`` is one line."""


def decode_frame(data: bytes) -> tuple[int, int]:
    """Decode ``data`` completely; its ``(width, height)``, or :class:`BadFrame` saying why not."""
    from PIL import Image, UnidentifiedImageError

    if len(data) > MAX_FRAME_BYTES:
        raise BadFrame(f"{len(data):,} bytes, over the bound of {MAX_FRAME_BYTES:,}")
    _check_structure(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(data), formats=FORMATS)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:  # Pillow's bound, above ours
        m = re.search(r"\((\d+) pixels\)", str(e))
        claimed = f"{int(m.group(1)):,}" if m else "more than"
        raise BadFrame(f"image header says {claimed} pixels, over the bound of {MAX_FRAME_PIXELS:,} "
                       "(a decompression bomb)") from None
    except UnidentifiedImageError:
        raise BadFrame(f"unreadable image (not a {' or '.join(FORMATS)} image)") from None
    except Exception as e:  # a broken header: Pillow's plugins raise OSError, SyntaxError, struct.error, ...
        raise BadFrame(f"unreadable image ({_first_line(e)})") from None
    with im:
        w, h = im.size
        if w * h > MAX_FRAME_PIXELS:
            raise BadFrame(f"image header says {w}x{h} = {w * h:,} pixels, over the bound of {MAX_FRAME_PIXELS:,}")
        try:
            im.load()
        except Exception as e:  # truncated or corrupt pixel data, whatever the plugin raises for it
            raise BadFrame(f"unreadable image ({_first_line(e)})") from None
    return w, h


def _check_structure(data: bytes) -> None:
    """:class:`BadFrame` for a PNG or JPEG whose chunk, segment or scan count is over its bound."""
    if data.startswith(_PNG):
        if _png_chunks(data, MAX_PNG_CHUNKS) > MAX_PNG_CHUNKS:
            raise BadFrame(f"PNG with more than {MAX_PNG_CHUNKS:,} chunks")
    elif data.startswith(_JPEG):
        if _jpeg_header_segments(data, MAX_JPEG_SEGMENTS) > MAX_JPEG_SEGMENTS:
            raise BadFrame(f"JPEG with more than {MAX_JPEG_SEGMENTS:,} segments before its first scan")
        scans = data.count(_SOS)
        if scans > MAX_JPEG_SCANS:
            raise BadFrame(f"JPEG with {scans:,} scans, over the bound of {MAX_JPEG_SCANS}")


def _png_chunks(data: bytes, cap: int) -> int:
    """Chunks up to ``IEND`` (counting stops past ``cap``); a broken layout is left to the decoder."""
    pos, n = len(_PNG), 0
    while pos + 8 <= len(data) and n <= cap:
        n += 1
        if data[pos + 4:pos + 8] == b"IEND":
            break
        pos += 12 + int.from_bytes(data[pos:pos + 4], "big")
    return n


def _jpeg_header_segments(data: bytes, cap: int) -> int:
    """Markers and fill bytes before the first start-of-scan, which Pillow walks one by one in Python."""
    pos, n = len(_JPEG), 0
    while pos + 4 <= len(data) and n <= cap and data[pos] == 0xFF:
        n += 1
        marker = data[pos + 1]
        if marker == 0xDA:
            break
        if marker == 0xFF:  # a fill byte
            pos += 1
        elif marker == 0x01 or 0xD0 <= marker <= 0xD9:  # markers without a length
            pos += 2
        else:
            pos += 2 + int.from_bytes(data[pos + 2:pos + 4], "big")
    return n


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
