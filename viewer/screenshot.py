"""A picture of a recording as a user would see it: the Rerun viewer, headless, on the CPU.

    python -m viewer.screenshot REC.rrd OUT.png [--time SECONDS]

Runs the native viewer headless (software Vulkan: Debian's mesa-vulkan-drivers), opens the
recording with its default blueprint, pauses at the given time (default: the end), waits for the
views to settle and saves a screenshot. `plotted_pixels` counts the pixels drawn in the estimators'
and the truth's colours, so a blank picture, or one without plotted data, can be told apart.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path

import numpy as np

from ridelog.viewer.style import PALETTE, TRUTH


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def take_screenshot(rrd: Path, png: Path, at_time: float | None = None, settle_s: float = 4.0) -> Path:
    """Render `rrd` in a headless viewer and write `png`."""
    from rerun.experimental import ViewerClient

    executable = Path(sys.executable).parent / "rerun"
    client = ViewerClient.spawn(
        headless=True, port=_free_port(), hide_welcome_screen=True, detach_process=False,
        executable_path=str(executable) if executable.exists() else None,
    )
    try:
        client.open(str(Path(rrd).resolve()))
        if at_time is None:
            import rerun.chunk as rc

            store = rc.RrdReader(rrd).stream().collect()
            at_time = _last_time(store)
        client.set_time("time", duration=at_time, play_state="paused")
        time.sleep(settle_s)
        png.parent.mkdir(parents=True, exist_ok=True)
        png.write_bytes(client.take_screenshot())
    finally:
        client.quit()
    return png


def _last_time(store) -> float:
    table = store.reader(index="time", contents={"/camera/image/observed": ["Points2D:positions"]}).to_arrow_table()
    times = table.column("time").to_pylist()
    return max(t.total_seconds() if hasattr(t, "total_seconds") else float(t) / 1e9 for t in times)


def plotted_pixels(png: Path, tolerance: int = 28) -> dict[str, int]:
    """Pixels within `tolerance` (per channel) of each series colour."""
    from PIL import Image

    image = np.asarray(Image.open(png).convert("RGB"), dtype=int)
    colours = {"truth": TRUTH, **PALETTE}
    return {name: int((np.abs(image - np.array(rgb)).max(axis=2) <= tolerance).sum()) for name, rgb in colours.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("rrd", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--time", type=float, help="time to show [s] (default: the last frame)")
    args = parser.parse_args(argv)
    take_screenshot(args.rrd, args.png, args.time)
    counts = plotted_pixels(args.png)
    print(f"wrote {args.png}; plotted pixels: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
