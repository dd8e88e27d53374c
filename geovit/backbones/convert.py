"""``geovit convert-checkpoint IN OUT --format F``: adapt a pretrained file to VideoViT.

Builds the encoder that matches the checkpoint (dim, depth and patch from the shapes,
heads from the dim: 384 -> 6, 768 -> 12, 1024 -> 16, 1280 -> 16), loads the weights through
:func:`geovit.backbones.loading.apply_converted` and writes ``encoder.state_dict()`` with
``torch.save``. The load report and the encoder's constructor arguments are printed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from geovit.backbones.formats import KNOWN_FORMATS
from geovit.backbones.loading import (
    apply_converted,
    convert_checkpoint,
    encoder_kwargs_for,
    read_checkpoint,
)
from geovit.backbones.report import CheckpointError
from geovit.backbones.vit import VideoViT

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geovit convert-checkpoint",
        description="Convert a video/image ViT checkpoint into a GeoViT VideoViT state dict.",
    )
    parser.add_argument("input", type=Path, metavar="IN", help="pretrained checkpoint file")
    parser.add_argument("output", type=Path, metavar="OUT", help="where to write the state dict")
    parser.add_argument("--format", default="auto", choices=("auto", *KNOWN_FORMATS))
    parser.add_argument("--frames", type=int, default=None, help="pretraining clip length")
    parser.add_argument("--img-size", type=int, default=224, help="pretraining resolution (px)")
    parser.add_argument("--num-heads", type=int, default=None, help="override the head count")
    return parser


def _not_a_checkpoint(path: Path) -> str | None:
    """Why ``path`` cannot be a ``torch.save`` file (a zip archive, or a legacy pickle that
    starts with the pickle protocol opcode), or None when it may be one."""
    if not path.is_file():
        return None  # read_checkpoint names the missing file
    with path.open("rb") as file:
        head = file.read(4)
    if head.startswith(b"PK") or head[:1] == b"\x80":
        return None
    return (
        f"not a PyTorch checkpoint: {path} (neither the zip archive of torch.save nor a "
        f"pickle; it starts with {head!r})"
    )


def main(argv: list[str] | None = None) -> int:
    """Run the converter; returns 0 on success, 2 on a checkpoint error (message on stderr)."""
    args = build_parser().parse_args(argv)
    try:
        problem = _not_a_checkpoint(args.input)
        if problem is not None:
            raise CheckpointError(problem)
        state_dict = read_checkpoint(args.input)
        converted = convert_checkpoint(
            state_dict,
            args.format,
            frames=args.frames,
            img_size=args.img_size,
            source=str(args.input),
        )
        del state_dict
        kwargs = encoder_kwargs_for(converted, num_heads=args.num_heads)
        encoder = VideoViT(**kwargs)  # type: ignore[arg-type]
        report = apply_converted(encoder, converted)
    except (CheckpointError, FileNotFoundError) as err:
        # the format hint is shared with the config's pretrained_format: here it is --format
        message = str(err).replace("pass format= one of", "pass --format, one of")
        print(f"geovit convert-checkpoint: error: {message}", file=sys.stderr)
        return 2
    args.output.parent.mkdir(parents=True, exist_ok=True)
    torch.save(encoder.state_dict(), args.output)
    # The full report is this tool's output, so it goes to stdout (the loader logs one line).
    print(report.summary())
    print("encoder: VideoViT(" + ", ".join(f"{k}={v!r}" for k, v in kwargs.items()) + ")")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
