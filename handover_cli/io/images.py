"""Image files to pixels: which suffixes count as images (`IMAGE_EXTENSIONS`, the one list extract, the frame
planner and the labeller use), robust decoding of one file's bytes into RGB uint8 in the orientation a viewer
shows (EXIF applied), with Pillow's bomb limit as an error rather than a crash, very large images decoded reduced
(`DecodedImage.scale` maps decoded pixels back to the oriented original), 16-bit and float greys mapped onto
0..255, alpha dropped and palettes looked up; and what a browser is sent for an image file (`browser_image`).
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

# Every image suffix extract reads: the one list, used by the frame planner (so by extract and the labeller's plan).
IMAGE_EXTENSIONS = frozenset(
    {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".gif", ".ppm", ".pgm", ".pnm"}
)
# The formats (Pillow's names) every browser shows as they are, with their media types; the labeller sends the
# others extract reads (TIFF, PNM, ...) as PNG. An MPO is a camera's JPEG with extra views: browsers show the first.
BROWSER_FORMATS = {
    "JPEG": "image/jpeg",
    "MPO": "image/jpeg",
    "PNG": "image/png",
    "BMP": "image/bmp",
    "WEBP": "image/webp",
    "GIF": "image/gif",
}
# Pillow's own decompression-bomb limit (about 89 megapixels); larger images get an error status.
MAX_PIXELS = 89_478_485
# Images whose longer side exceeds this are decoded reduced (memory, and MTCNN's pyramid on huge inputs);
# every coordinate is scaled back to the original pixels afterwards.
DECODE_MAX_SIDE = 4096
_SIXTEEN_BIT_MODES = ("I;16", "I;16L", "I;16B", "I;16N", "I")
_EXIF_ORIENTATION = 0x0112

# We check the pixel count ourselves (below) and report it as the frame's status.
warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)


class DecodeError(Exception):
    """Why one image could not be decoded; becomes the frame's status."""


@dataclass
class DecodedImage:
    rgb: np.ndarray
    width: int
    height: int
    scale: tuple[float, float]


def decode_image(data: bytes) -> DecodedImage:
    """Bytes of an image file -> RGB uint8 in the orientation a viewer shows; raise DecodeError."""
    if not data:
        raise DecodeError("empty file (0 bytes)")
    try:
        with Image.open(io.BytesIO(data)) as image:
            width, height = image.size
            if width * height > MAX_PIXELS:
                raise DecodeError(f"image too large ({width}x{height} = {width * height} pixels; limit {MAX_PIXELS})")
            longer = max(width, height)
            if longer > DECODE_MAX_SIDE:
                # JPEG decodes at 1/2, 1/4 or 1/8 directly, much cheaper than decoding whole and shrinking.
                image.draft(image.mode, (width * DECODE_MAX_SIDE // longer, height * DECODE_MAX_SIDE // longer))
            if image.getexif().get(_EXIF_ORIENTATION) in (5, 6, 7, 8):
                width, height = height, width
            rgb = to_rgb(ImageOps.exif_transpose(image))
    except DecodeError:
        raise
    except Image.DecompressionBombError as err:
        raise DecodeError(f"image too large ({err})") from err
    except UnidentifiedImageError as err:
        raise DecodeError("cannot decode image (not an image format Pillow can read)") from err
    except Exception as err:  # Pillow's plugins raise many types for broken files
        raise DecodeError(f"cannot decode image ({type(err).__name__}: {err})") from err
    rgb = _reduce(rgb)
    decoded_h, decoded_w = rgb.shape[:2]
    return DecodedImage(rgb, width, height, (width / decoded_w, height / decoded_h))


def _reduce(rgb: np.ndarray) -> np.ndarray:
    height, width = rgb.shape[:2]
    longer = max(width, height)
    if longer <= DECODE_MAX_SIDE:
        return rgb
    size = (max(1, round(width * DECODE_MAX_SIDE / longer)), max(1, round(height * DECODE_MAX_SIDE / longer)))
    return np.array(Image.fromarray(rgb).resize(size, Image.Resampling.BOX))


def to_rgb(image: Image.Image) -> np.ndarray:
    """Any Pillow mode -> H x W x 3 uint8. 16-bit grey maps 0..65535 onto 0..255 (Pillow would clip at 255);
    alpha is dropped (the stored colours are kept); palettes are looked up."""
    if image.mode in _SIXTEEN_BIT_MODES:
        grey = np.clip(np.rint(np.asarray(image, dtype=np.float64) / 257.0), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))
    if image.mode == "F":
        values = np.asarray(image, dtype=np.float64)
        grey = np.clip(np.rint(values * 255.0), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2))
    if image.mode == "P" and "transparency" in image.info:
        image = image.convert("RGBA")
    if image.mode != "RGB":
        image = image.convert("RGB")
    return np.array(image, dtype=np.uint8)


def browser_image(data: bytes) -> tuple[str, bytes]:
    """(media type, body) a browser is sent for an image file's bytes: the file itself where browsers show its
    format, else its pixels as `decode_image` gives them to the models (EXIF applied), as PNG. The type comes from
    the content, never from the name; anything Pillow does not read as an image raises DecodeError."""
    try:
        with Image.open(io.BytesIO(data)) as image:
            kind = BROWSER_FORMATS.get(image.format or "")
    except Exception as err:  # Pillow raises many types for what is not an image
        raise DecodeError("not an image") from err
    if kind is not None:
        return kind, data
    output = io.BytesIO()
    Image.fromarray(decode_image(data).rgb).save(output, "PNG")
    return "image/png", output.getvalue()
