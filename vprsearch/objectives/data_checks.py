"""A data folder read once before a run starts, so that its defects refuse the run.

``vprsearch evaluate`` reads a whole folder and refuses a 0-byte or corrupt image, ground
truth out of range, conditions whose frames differ, a split with no queries. A run used
to check only that the folder had image files, and then every trial failed on the same
defect. :func:`read_check` runs the format's own reader (through ``data.loader.load_data``,
the very call a trial makes) at 8x8 pixels: every file is decoded and every index checked
as a trial would, while the arrays stay small. It then holds the decoded size at the
run's image size (images x H x W x 3 bytes) to ``limits.memory_limit`` before any trial
allocates it. Reading takes about a second for Nordland's 4 768 frames.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..limits import gib, memory_limit

__all__ = ["layout_hint", "read_check"]

_CHECK_SIZE = (8, 8)  # the loader's smallest side: decodes every file, keeps the arrays small


def layout_hint(root: Path, data_format: str) -> str:
    """``' (... looks like a vprbench folder ...)'`` when the folder has another format's layout."""
    layouts = (
        ("vprbench", ("query", "ref")),
        ("utm", ("database", "queries")),
    )
    for fmt, folders in layouts:
        if fmt != data_format and all((root / f).is_dir() for f in folders):
            return f" ({root} has {'/ and '.join(folders)}/, the {fmt} layout: try --data-format {fmt})"
    return ""


def read_check(spec: dict[str, Any], image_size: tuple[int, int]) -> str | None:
    """None when the reader accepts the folder and its decoded size fits, else the one-line
    refusal (the reader's own words, with a hint when another format fits the folder)."""
    from ..data.loader import load_data

    try:
        data = load_data(dict(spec), _CHECK_SIZE)
    except (ValueError, OSError) as e:  # DataError is a ValueError
        msg = " ".join(str(e).split())
        return f"{msg}{layout_hint(Path(spec['path']), spec.get('format', ''))}"
    info = data.info
    images = info["train_images"] + sum(info[f"{s}_{k}"] for s in ("val", "test") for k in ("database", "queries"))
    need = images * int(image_size[0]) * int(image_size[1]) * 3
    limit = memory_limit()
    if limit is not None and need > limit:
        return (
            f"{spec['path']}: {images} images at {image_size[0]}x{image_size[1]} need {gib(need)} decoded, "
            f"above the limit of {gib(limit)} (half this machine's memory); use a smaller image_size"
        )
    return None
