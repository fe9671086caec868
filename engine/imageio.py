"""Image I/O for photonbench: linear float EXR + tone-mapped sRGB PNG, atomic writes.

All images inside the harness are ``numpy.ndarray`` of shape ``(H, W, 3)``,
``float32``, *linear* Rec.709/sRGB primaries, row 0 at the top.

* :func:`write_image` writes ``<stem>.exr`` (float32 RGB, ZIP compression)
  and ``<stem>.png`` (8-bit sRGB preview) side by side.
* :func:`read_exr` reads any single-part scanline/tiled EXR with ``R``, ``G``,
  ``B`` channels (half or float), including Mitsuba 3's own film output
  (which may carry ``A`` and AOV layers such as ``albedo.R``; those are
  ignored unless a ``layer`` is requested).
* :func:`write_atomic_bytes` / :func:`write_atomic_text` are generic
  "temp file in the same directory + ``os.replace``" helpers, so a reader
  never sees a half-written file and a failed write leaves nothing behind.

Uses the OpenEXR 3.x Python bindings (``OpenEXR.File``); the legacy 1.x
``InputFile``/``OutputFile`` API is not used.
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
from pathlib import Path
from typing import IO, Iterator

import numpy as np

__all__ = [
    "ImageError",
    "write_image",
    "write_exr",
    "write_png",
    "read_exr",
    "to_srgb",
    "to_srgb8",
    "write_atomic_bytes",
    "write_atomic_text",
    "atomic_output",
]


class ImageError(ValueError):
    """An image could not be read or written (one-line, user-facing message)."""


# ----------------------------------------------------------------------------
# Atomic writes
# ----------------------------------------------------------------------------


def _temp_name(target: Path) -> Path:
    # Hidden, unique, same directory (so os.replace is an atomic rename on
    # the same file system).  ".tmp" suffix makes leftovers easy to spot.
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb", **open_kwargs) -> Iterator[IO]:
    """Context manager yielding a file object whose contents replace ``path`` atomically.

    The data goes to a temporary file in the destination directory; on a clean
    exit it is flushed, fsync'ed and ``os.replace``'d onto ``path``; on any
    exception the temporary file is removed and ``path`` is left untouched.
    Parent directories are created.  The new file gets the usual permissions
    (0666 minus the umask), not the 0600 of ``tempfile``.
    """
    if "w" not in mode or "+" in mode or "a" in mode:
        raise ValueError(f"atomic_output needs a plain write mode ('w' or 'wb'), got {mode!r}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(target)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomic_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file + ``os.replace``); returns the path."""
    with atomic_output(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_atomic_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; no newline translation. Returns the path."""
    return write_atomic_bytes(path, text.encode(encoding))


# ----------------------------------------------------------------------------
# Tone mapping
# ----------------------------------------------------------------------------


def _check_rgb(rgb, what: str = "image") -> np.ndarray:
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ImageError(f"{what} must have shape (H, W, 3), got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ImageError(f"{what} is empty (shape {arr.shape})")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ImageError(f"{what} must be a float array (linear radiance), got dtype {arr.dtype}")
    return arr


def to_srgb(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB -> display sRGB in [0, 1] (float64).

    ``rgb * 2**exposure``, NaN -> 0, clipped to [0, 1], then the sRGB OETF
    (IEC 61966-2-1, via ``colour.models.eotf_inverse_sRGB``).  This is the
    one tone map used everywhere in the harness (PNG previews, panels, SSIM
    and CIEDE2000 inputs), so "tone-mapped sRGB" always means the same thing.
    """
    from colour.models import eotf_inverse_sRGB  # lazy: colour takes ~1.5 s to import

    lin = np.asarray(rgb, dtype=np.float64) * (2.0 ** float(exposure))
    lin = np.clip(np.nan_to_num(lin, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.clip(eotf_inverse_sRGB(lin), 0.0, 1.0)


def to_srgb8(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB ``uint8`` array (same shape), via :func:`to_srgb`, rounded."""
    return np.rint(to_srgb(rgb, exposure) * 255.0).astype(np.uint8)


# ----------------------------------------------------------------------------
# Encoding
# ----------------------------------------------------------------------------


def _encode_exr(rgb: np.ndarray, half: bool = False) -> bytes:
    import OpenEXR

    dtype = np.float16 if half else np.float32
    channels = {c: np.ascontiguousarray(rgb[:, :, i], dtype=dtype) for i, c in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    buf = io.BytesIO()
    OpenEXR.File(header, channels).write(buf)
    return buf.getvalue()


def _encode_png(rgb8: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb8, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _exr_and_png_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    p = Path(path)
    if p.suffix.lower() == ".exr":
        exr = p
    elif p.suffix == "":
        exr = p.with_suffix(".exr")
    else:
        raise ImageError(f"write_image expects a .exr path (or no suffix), got {str(p)!r}")
    return exr, exr.with_suffix(".png")


def write_exr(path: str | os.PathLike, rgb: np.ndarray, *, half: bool = False) -> Path:
    """Write only the EXR (float32, or half with ``half=True``), atomically."""
    arr = _check_rgb(rgb)
    return write_atomic_bytes(path, _encode_exr(arr, half))


def write_png(path: str | os.PathLike, rgb: np.ndarray, *, exposure: float = 0.0) -> Path:
    """Write only the tone-mapped 8-bit sRGB PNG of a linear image, atomically."""
    arr = _check_rgb(rgb)
    return write_atomic_bytes(path, _encode_png(to_srgb8(arr, exposure)))


def write_image(
    path: str | os.PathLike, rgb: np.ndarray, *, exposure: float = 0.0, half: bool = False
) -> tuple[Path, Path]:
    """Write ``rgb`` (H, W, 3) linear as ``<stem>.exr`` + ``<stem>.png``; returns both paths.

    ``path`` should end in ``.exr`` (a suffix-less path gets ``.exr`` appended).
    The EXR holds the exact float32 values (NaN/inf are preserved, which is
    what you want when debugging); the PNG is ``to_srgb8(rgb, exposure)``.
    Both files are fully encoded in memory first and then each written
    atomically, so an encoding error writes nothing and no partial file is
    ever visible.  Parent directories are created.
    """
    arr = _check_rgb(rgb)
    exr_path, png_path = _exr_and_png_paths(path)
    exr_bytes = _encode_exr(arr, half)
    png_bytes = _encode_png(to_srgb8(arr, exposure))
    write_atomic_bytes(exr_path, exr_bytes)
    write_atomic_bytes(png_path, png_bytes)
    return exr_path, png_path


# ----------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------


def read_exr(path: str | os.PathLike, *, layer: str | None = None) -> np.ndarray:
    """Read the RGB channels of an EXR as float32 ``(H, W, 3)``.

    Reads ``R``, ``G``, ``B`` (half, float or uint; other channels such as
    ``A`` or Mitsuba AOV layers are ignored).  With ``layer="albedo"`` it reads
    ``albedo.R``, ``albedo.G``, ``albedo.B`` instead.  Only the first part of a
    multi-part file is read.  Raises :class:`ImageError` for a missing file, a
    file that is not OpenEXR, an unreadable/truncated file, or missing
    channels.
    """
    import OpenEXR

    p = Path(path)
    if not p.exists():
        raise ImageError(f"image file not found: {p}")
    if not p.is_file():
        raise ImageError(f"not a regular file: {p}")
    if not OpenEXR.isOpenExrFile(str(p)):
        raise ImageError(f"not an OpenEXR file (bad magic number): {p}")
    try:
        exr = OpenEXR.File(str(p), separate_channels=True)
        channels = exr.channels()
    except Exception as exc:  # the bindings raise bare RuntimeError
        msg = " ".join(str(exc).split())
        raise ImageError(f"cannot read EXR {p} (corrupt or truncated?): {msg}") from exc

    prefix = f"{layer}." if layer else ""
    names = [prefix + c for c in "RGB"]
    missing = [n for n in names if n not in channels]
    if missing:
        found = ", ".join(sorted(channels)) or "none"
        raise ImageError(
            f"EXR {p} has no {'/'.join(missing)} channel(s) (found: {found})"
        )
    planes = [np.asarray(channels[n].pixels) for n in names]
    shapes = {pl.shape for pl in planes}
    if len(shapes) != 1 or planes[0].ndim != 2:
        raise ImageError(
            f"EXR {p}: channels {', '.join(names)} have different/subsampled sizes "
            f"{sorted(shapes)}; only full-resolution RGB is supported"
        )
    return np.ascontiguousarray(np.stack(planes, axis=-1).astype(np.float32, copy=False))
