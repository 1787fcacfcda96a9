"""Argument types (a bad value is a one-line argparse error) and the shared options."""

from __future__ import annotations

import argparse
from pathlib import Path

from conductor.perception.box_refine import BOX_REFINES
from conductor.sim.presets import DEFAULT_WORLD, WORLDS


def non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if value < 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def unit_interval(text: str) -> float:
    value = non_negative(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be within [0, 1], got {text}")
    return value


def int_list(text: str) -> list[int]:
    """``N,N,...`` or ``LO-HI`` (inclusive) or ``LO-HI:STEP``."""
    try:
        if "-" in text and "," not in text:
            span, _, step = text.partition(":")
            lo, hi = (int(x) for x in span.split("-"))
            out = list(range(lo, hi + 1, int(step) if step else 1))
        else:
            out = [int(x) for x in text.split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected N,N,... or LO-HI[:STEP], got {text!r}"
        ) from None
    if not out or min(out) < 0 or len(out) > 1000:
        raise argparse.ArgumentTypeError("need 1..1000 non-negative integers")
    return out


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {text}")
    return value


def seed_value(text: str) -> int:
    """A seed for numpy's generators: an integer in [0, 2**32)."""
    value = _int_at_least(text, 0)
    if value >= 2**32:
        raise argparse.ArgumentTypeError(f"must be below 2**32, got {text}")
    return value


def image_path(text: str) -> Path:
    """A picture to write: .png, .svg or .pdf."""
    path = Path(text)
    if path.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise argparse.ArgumentTypeError(f"must end in .png, .svg or .pdf, got {text!r}")
    return path


def positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    return _int_at_least(text, 0)


PRESETS = ("locale-a", "locale-b", "sweep")
STUDY_PRESETS = ("locale-a", "locale-b")


def add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", type=Path, metavar="FILE", help="also write the figures as JSON to FILE"
    )


def add_threads(parser: argparse.ArgumentParser, default: int = 2) -> None:
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=default,
        help="compute threads (torch and numpy's BLAS)",
    )


def add_encoder_dtype(
    parser: argparse.ArgumentParser, default: str = "fp32", where: str = ""
) -> None:
    from conductor.perception.model import ENCODER_DTYPES

    parser.add_argument(
        "--encoder-dtype",
        choices=("auto", *ENCODER_DTYPES),
        default=default,
        help=f"{where}the contributors' backbone arithmetic: fp32, bf16 (autocast; about 2x "
        "faster on CPUs with AVX512-BF16 or AMX, features within about 1 %% of fp32's), or "
        "auto (bf16 where the CPU has native bf16 kernels, else fp32)",
    )


def add_warp_sampling(parser: argparse.ArgumentParser, default: str = "bilinear") -> None:
    from conductor.perception.fusion import WARP_SAMPLINGS

    parser.add_argument(
        "--warp-sampling",
        choices=WARP_SAMPLINGS,
        default=default,
        help="how the edge resamples each contributor's map on the RSU grid: bilinear (as "
        "the shipped weights were trained; blends neighbouring cells) or nearest (each cell "
        "arrives whole)",
    )


def add_lattice(
    parser: argparse.ArgumentParser, default: str = "off", flag: str = "--lattice", where: str = ""
) -> None:
    parser.add_argument(
        flag,
        choices=("on", "off"),
        default=default,
        help=f"{where}on: every contributor rasterises its sweep on the locale's lattice (axes a "
        "quarter turn of the locale's, centre on a whole output cell), so the edge's warp "
        "moves whole cells instead of blending them; off: the grid centred on the sensor",
    )


def add_box_refine(
    parser: argparse.ArgumentParser, where: str = "", flag: str = "--box-refine", note: str = ""
) -> None:
    parser.add_argument(
        flag,
        choices=BOX_REFINES,
        default="on",
        help=f"{where}on: every contributor uplinks its own detections with its features and "
        "the edge moves each fused box towards the fused contributors' boxes of the same "
        "object (decisions/2026-12-25-box-refinement.md); add: also publishes the objects "
        "their boxes hold that the fused map lacks (2026-12-25-eval-region.md); off: the "
        "fused map's own boxes, as the paper" + note,
    )


def add_config(parser: argparse.ArgumentParser, world_default: str | None = DEFAULT_WORLD) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE.toml",
        help="TOML file overriding the preset's simulator fields (unknown keys are an error)",
    )
    add_world(parser, world_default)


def add_world(parser: argparse.ArgumentParser, default: str | None = DEFAULT_WORLD) -> None:
    """``default`` None: the option is only for a simulated locale (a recording has its
    own world), and the command resolves an absent one to ``DEFAULT_WORLD``."""
    unset = f" (default: {DEFAULT_WORLD} with --simulate)" if default is None else ""
    parser.add_argument(
        "--world",
        choices=WORLDS,
        default=default,
        help="the simulator's world: ideal, or realistic (sensor model, Pandar64 layouts, "
        "street furniture, vehicles as parts, CAV pose error, unsynchronised sweeps); "
        "--config applies on top" + unset,
    )


def add_timing(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument(
        "--timing",
        choices=("measured", "modelled"),
        default=default,
        help="edge stage times: this machine's clock, or the cost profile's eq. 1 at each "
        "update's load (what the edge would take on the profile's hardware)",
    )
