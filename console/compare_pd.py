"""``jimi compare-pd``: the direct-drive-arm study of the five PD variants, on the stand.

Each variant runs the ``swing`` task (the foot lifted, then a 1.3 s quintic joint motion,
hip -0.5 rad and knee +0.6 rad, with the same joint gains) through ``jimi control``'s loop,
over UDP by default. The variants are ranked by their RMS joint tracking error, best first,
and the error of each over time is drawn to a PNG.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Final

from backend.control.names import PD_VARIANTS, TaskName
from console.control_run import ControlRunError

#: Plot size [px] and the colour of each variant's curve.
PLOT_SIZE: Final = (900, 500)
COLOURS: Final = ((200, 30, 30), (230, 140, 20), (40, 120, 200), (120, 60, 180), (20, 150, 60))


def compare_pd(*, headless: bool = False) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run the five variants; returns (JSON report, error series by name for the plot)."""
    from console.stand_run import run_headless, run_udp

    runner = run_headless if headless else run_udp
    rows, series = [], {}
    for name in PD_VARIANTS:
        result = runner(name, TaskName.SWING.value, keep_series=True)
        series[name] = result.pop("joint_error_series")
        rows.append(
            {
                "name": name,
                "rms_error_rad": result["rms_error_rad"],
                "peak_error_rad": result["peak_error_rad"],
                "final_error_rad": result["final_error_rad"],
            }
        )
    rows.sort(key=lambda row: row["rms_error_rad"])
    report = {
        "scenario": "stand",
        "task": TaskName.SWING.value,
        "transport": "headless" if headless else "udp",
        "variants": rows,
    }
    return report, series


def write_plot(path: Path, series: dict[str, Any]) -> None:
    """Draw |q_d - q| over time of every variant to a PNG (log scale of the error)."""
    import numpy as np

    try:
        from PIL import Image, ImageDraw
    except ImportError as err:  # Pillow comes with rerun-sdk; say so if it is missing
        raise ControlRunError(f"--plot needs Pillow (installed with rerun-sdk): {err}") from None
    width, height = PLOT_SIZE
    left, right, top, bottom = 70, 200, 20, 40
    image = Image.new("RGB", PLOT_SIZE, "white")
    draw = ImageDraw.Draw(image)
    t_all = np.concatenate([np.asarray(s[0]) for s in series.values()])
    e_all = np.concatenate([np.asarray(s[1]) for s in series.values()])
    t0, t1 = float(t_all.min()), float(t_all.max())
    lo = float(np.log10(max(e_all.min(), 1e-6)))
    hi = float(np.log10(max(e_all.max(), 1e-6))) + 1e-9

    def xy(t: Any, e: Any) -> list[tuple[float, float]]:
        x = left + (t - t0) / max(t1 - t0, 1e-9) * (width - left - right)
        y = top + (hi - np.log10(np.maximum(e, 1e-6))) / (hi - lo) * (height - top - bottom)
        return list(zip(x.tolist(), y.tolist(), strict=True))

    draw.rectangle((left, top, width - right, height - bottom), outline="black")
    for decade in range(int(np.floor(lo)), int(np.ceil(hi)) + 1):
        y = top + (hi - decade) / (hi - lo) * (height - top - bottom)
        if top <= y <= height - bottom:
            draw.line((left, y, width - right, y), fill=(220, 220, 220))
            draw.text((5, y - 6), f"1e{decade} rad", fill="black")
    draw.text((left, height - bottom + 10), f"t = {t0:.2f} s", fill="black")
    draw.text((width - right - 70, height - bottom + 10), f"t = {t1:.2f} s", fill="black")
    for k, (name, (t, e)) in enumerate(series.items()):
        colour = COLOURS[k % len(COLOURS)]
        draw.line(xy(np.asarray(t), np.asarray(e)), fill=colour, width=2)
        draw.text((width - right + 10, top + 20 * k), name, fill=colour)
    image.save(path, format="PNG")


def cmd_compare_pd(args: argparse.Namespace) -> int:
    """Rank the five PD variants and print the table (or JSON)."""
    report, series = compare_pd(headless=args.headless)
    if args.plot:
        write_plot(Path(args.plot), series)
        report["plot"] = args.plot
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"PD variants on the stand's swing ({report['transport']}), best first:")
    print(f"  {'variant':22} {'rms [rad]':>12} {'peak [rad]':>12}")
    for row in report["variants"]:
        print(f"  {row['name']:22} {row['rms_error_rad']:12.5f} {row['peak_error_rad']:12.5f}")
    if args.plot:
        print(f"plot: {args.plot}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``jimi compare-pd`` to the CLI."""
    parser = subparsers.add_parser(
        "compare-pd",
        help="rank the five PD variants of the direct-drive-arm study on the stand",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--plot",
        metavar="FILE.png",
        default="compare-pd.png",
        help="where to draw the errors (default compare-pd.png; '' for none)",
    )
    parser.add_argument("--headless", action="store_true",
                        help="in-process emulator on simulated time instead of UDP")  # fmt: skip
    parser.add_argument("--json", action="store_true")
    parser.set_defaults(run=cmd_compare_pd)
