"""Reading GeoViT checkpoints safely, and ``init_from``: weights of an earlier stage.

Every checkpoint file goes through :func:`load_checkpoint`: ``torch.load(weights_only=True)``
(pickled code is refused, never run) after a CRC check of the zip archive, so that a
truncated or damaged file is named as such instead of failing deep inside ``torch.load`` or,
worse, loading damaged weights. Lightning's own checkpoints (``state_dict``, loops, optimizer
and scheduler states, callback states, ``hyper_parameters``) hold only tensors and plain
Python values, which ``weights_only=True`` accepts without allow-listing any global.

``init_from`` moves only weights: optimizer, schedule and step stay fresh (the Trainer's
``ckpt_path`` is the exact-resume path). Every key is accounted for: loaded, ignored by an
explicit prefix list, or an error that names it.
"""

from __future__ import annotations

import pickle
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

PREFIX = "model."  # the task module stores the network as ``self.model``
_ZIP_MAGIC = b"PK\x03\x04"
_BLOCK = re.compile(r"(?:^|\.)encoder\.blocks\.(\d+)\.")


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, refused, or does not fit the model; names the file."""


def _earlier_checkpoints(path: Path) -> str:
    """``"; earlier checkpoints beside it, newest first: a.ckpt, b.ckpt"`` (or ``""``)."""
    try:
        others = [p for p in path.parent.glob("*.ckpt") if p.is_file() and p.name != path.name]
    except OSError:
        return ""
    if not others:
        return "; no other checkpoint is beside it"
    others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    names = ", ".join(p.name for p in others[:3])
    return f"; earlier checkpoints beside it, newest first: {names} (pass one of them instead)"


def _check_archive(path: Path, option: str) -> None:
    """Refuse a zip checkpoint that is truncated or fails a member's CRC-32.

    ``torch.save`` writes an uncompressed zip with a CRC-32 per member. ``torch.load`` reports
    a missing end record (truncation) as a bare ``OSError`` and never checks the CRCs, so
    damaged tensor bytes would load silently. Members stored with CRC 0 (a writer that skipped
    them) are not checked. Costs one read of the file.
    """
    with path.open("rb") as file:
        head = file.read(4)
    if head != _ZIP_MAGIC:
        return  # not a zip: torch's legacy format, or not a checkpoint (torch.load says which)
    unreadable = f"{option} {path} is not a readable checkpoint"
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        raise CheckpointError(
            f"{unreadable} (truncated: its zip archive has no end record)"
            + _earlier_checkpoints(path)
        ) from err
    with archive:
        for info in archive.infolist():
            if info.CRC == 0 and info.file_size > 0:
                continue
            try:
                with archive.open(info) as member:
                    while member.read(1 << 24):
                        pass
            except (zipfile.BadZipFile, OSError, EOFError) as err:
                raise CheckpointError(
                    f"{unreadable} (corrupt: {err})" + _earlier_checkpoints(path)
                ) from err


def load_checkpoint(
    path: str | Path, *, option: str = "init_from", verify: bool = True, mmap: bool = False
) -> Any:
    """The content of a checkpoint file, read with ``torch.load(weights_only=True)`` on the CPU.

    Args:
        path: a local file (Lightning ``.ckpt``, a plain state dict, ...).
        option: the option that named the file, for the messages (``"--ckpt_path"``).
        verify: run the CRC check first (skip it only for a file already verified).
        mmap: memory-map the tensors (zip files only), to peek at the metadata cheaply.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: truncated or corrupt (the message lists the earlier checkpoints in
            the same folder), or carrying pickled objects other than tensors and plain values
            (refused: the payload never runs).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{option} {path} does not exist")
    if verify:
        _check_archive(path, option)
    if mmap:
        with path.open("rb") as file:
            mmap = file.read(4) == _ZIP_MAGIC  # torch maps zip archives only
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as err:
        text = str(err)
        blocked = re.search(r"GLOBAL ([\w.]+)", text)
        if blocked:
            raise CheckpointError(
                f"{option} {path} is refused: it carries a pickled {blocked.group(1)!r}, "
                "and checkpoints are read with weights_only=True (tensors and plain values "
                "only) so that a file cannot run code; nothing in it was executed (if you trust "
                "it, load it yourself and save only its state_dict)"
            ) from err
        reason = text.strip().splitlines()[-1] if text.strip() else type(err).__name__
        raise CheckpointError(
            f"{option} {path} is not a readable checkpoint ({reason})" + _earlier_checkpoints(path)
        ) from err
    except (RuntimeError, EOFError, OSError, ValueError) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else "file ends early"
        raise CheckpointError(
            f"{option} {path} is not a readable checkpoint (truncated or corrupt: {reason})"
            + _earlier_checkpoints(path)
        ) from err


def read_state_dict(path: str | Path, *, option: str = "init_from") -> dict[str, torch.Tensor]:
    """The model weights of a Lightning ``.ckpt`` (``state_dict``, ``model.`` prefix) or a plain
    state dict, read by :func:`load_checkpoint` (``option`` names the file's option)."""
    payload = load_checkpoint(path, option=option)
    state = payload.get("state_dict", payload) if isinstance(payload, dict) else None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{option} {path} holds no state dict of tensors")
    if any(key.startswith(PREFIX) for key in state):
        state = {k[len(PREFIX) :]: v for k, v in state.items() if k.startswith(PREFIX)}
    return state


def describe_weights(state: Mapping[str, torch.Tensor]) -> str:
    """The encoder size a state dict holds, e.g. ``"ViT embed_dim 32, 2 blocks, patch 16"``.

    Works with or without the ``model.`` prefix; ``"no ViT encoder weights"`` if it has none.
    """
    patch = next((v for k, v in state.items() if k.endswith("encoder.patch_embed.weight")), None)
    if patch is None or patch.ndim != 4:
        return "no ViT encoder weights"
    blocks = {int(m.group(1)) for key in state if (m := _BLOCK.search(key))}
    count = max(blocks) + 1 if blocks else 0
    return (
        f"ViT embed_dim {patch.shape[0]}, {count} block{'s' if count != 1 else ''}, "
        f"patch {patch.shape[-1]}"
    )


def state_problems(
    target: Mapping[str, torch.Tensor],
    source: Mapping[str, torch.Tensor],
    *,
    ignore: list[str] | None = None,
    strict: bool = True,
) -> list[str]:
    """What keeps ``source`` from loading into a model whose state dict is ``target``.

    Args:
        target: the model's ``state_dict()``.
        source: the checkpoint's.
        ignore: key prefixes of ``target`` that may be missing or of another shape.
        strict: also report missing and unexpected keys (not only shape mismatches).

    Returns:
        Up to three entries (shape mismatches, keys missing from the checkpoint, keys the
        model does not have), each with a count and the first four keys; empty when it fits.
    """
    ignore = ignore or []
    covered = lambda key: any(key.startswith(prefix) for prefix in ignore)  # noqa: E731
    mismatched = [
        f"{k}: checkpoint {tuple(source[k].shape)} vs model {tuple(v.shape)}"
        for k, v in target.items()
        if k in source and source[k].shape != v.shape and not covered(k)
    ]
    missing = [k for k in target if k not in source and not covered(k)] if strict else []
    unexpected = [k for k in source if k not in target] if strict else []
    problems = []
    if mismatched:
        problems.append(f"shape mismatch ({len(mismatched)}): {mismatched[:4]}")
    if missing:
        problems.append(f"missing from the checkpoint ({len(missing)}): {missing[:4]}")
    if unexpected:
        problems.append(f"not in this model ({len(unexpected)}): {unexpected[:4]}")
    return problems


def load_weights(
    model: nn.Module, path: str | Path, *, ignore: list[str], option: str = "init_from"
) -> str:
    """Copy ``path``'s weights into ``model``; return a one-paragraph report.

    ``option`` names the option that gave ``path``, for the messages.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: an unreadable or refused file (see :func:`load_checkpoint`); a model
            key missing from the checkpoint or of another shape (naming the key and both
            shapes), unless a prefix in ``ignore`` covers it; or a checkpoint key the model
            does not have (a checkpoint of another task or size).
    """
    source = read_state_dict(path, option=option)
    target = model.state_dict()
    problems = state_problems(target, source, ignore=ignore)
    if problems:
        raise CheckpointError(
            f"{option} {path} does not fit this model (another task or size?): "
            f"checkpoint {describe_weights(source)}, model {describe_weights(target)}; "
            + "; ".join(problems)
            + ". List key prefixes in init_ignore to leave them at their initial values."
        )
    loaded = {k: v for k, v in source.items() if k in target and v.shape == target[k].shape}
    model.load_state_dict(loaded, strict=False)
    skipped = sorted(k for k in target if k not in loaded)
    return f"{option} {path}: loaded {len(loaded)} of {len(target)} tensors" + (
        f"; left at initial values (init_ignore): {skipped}" if skipped else ""
    )
