"""What a checkpoint conversion did: the :class:`LoadReport` and the loader's error type."""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field

__all__ = ["CheckpointError", "LoadReport", "summarise_keys"]


class CheckpointError(ValueError):
    """A checkpoint cannot be read or reconciled with the encoder; the message names the key."""


@dataclass
class LoadReport:
    """Everything a conversion used, changed, made up, dropped or left missing.

    Attributes:
        format: the checkpoint format that was applied (e.g. ``"mae_st"``).
        source: the file (or ``"<state dict>"``) the weights came from.
        detected: True when ``format`` was found by ``format="auto"``.
        used: source keys consumed by the conversion.
        resized: ``(key, old shape, new shape, how)`` for every tensor whose shape changed.
        regenerated: encoder keys built from a formula, not read (with a short reason).
        dropped: source keys that are not part of the encoder (decoders, heads, cls, masks).
        missing: encoder keys left at their initial values (only those explicitly allowed).
        notes: anything else a user should know (approximations, zero biases, ...).
        pos_embed_residual: relative (Frobenius) difference between the position tables the
            encoder adds to each frame, at the checkpoint's grid, and the paper's rule applied
            to the checkpoint (the per-half means of its temporal slots, or of its joint
            table); 0 = exact. None until the weights are fitted to an encoder.
    """

    format: str
    source: str = "<state dict>"
    detected: bool = False
    used: list[str] = field(default_factory=list)
    resized: list[tuple[str, tuple[int, ...], tuple[int, ...], str]] = field(default_factory=list)
    regenerated: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pos_embed_residual: float | None = None

    def summary(self) -> str:
        """Multi-line human-readable summary; block indices are folded into ranges."""
        how = "detected by format='auto'" if self.detected else "given explicitly"
        lines = [f"checkpoint {self.source}: format {self.format!r} ({how})"]
        lines.append(f"  used ({len(self.used)}): " + ", ".join(summarise_keys(self.used)))
        lines.append(f"  resized ({len(self.resized)}):")
        lines += [f"    {k}: {list(a)} -> {list(b)} ({h})" for k, a, b, h in self.resized]
        lines.append(f"  regenerated ({len(self.regenerated)}):")
        lines += [f"    {r}" for r in self.regenerated]
        lines.append(f"  dropped ({len(self.dropped)}): " + ", ".join(summarise_keys(self.dropped)))
        lines.append(f"  missing ({len(self.missing)}): " + ", ".join(summarise_keys(self.missing)))
        if self.pos_embed_residual is not None:
            r = self.pos_embed_residual
            lines.append(
                f"  position tables: residual {r:.3g} vs the paper's per-half means "
                f"({'exact' if r <= 1e-6 else 'approximate'})"
            )
        lines.append(f"  notes ({len(self.notes)}):")
        lines += [f"    {n}" for n in self.notes]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


_INDEX = re.compile(r"\.(\d+)\.")


def summarise_keys(keys: list[str]) -> list[str]:
    """Fold keys that differ only in their first integer index: ``blocks.[0-23].norm1.weight``.

    Indices that are not one contiguous range are listed (``[0,2,5]``). Order of first
    appearance is kept.
    """
    groups: dict[str, list[int]] = defaultdict(list)
    order: list[str] = []
    for key in keys:
        match = _INDEX.search(key)
        pattern = key if match is None else key[: match.start()] + ".{}." + key[match.end() :]
        if pattern not in groups:
            order.append(pattern)
        if match is not None:
            groups[pattern].append(int(match.group(1)))
        else:
            groups[pattern]
    out = []
    for pattern in order:
        idx = sorted(set(groups[pattern]))
        if not idx:
            out.append(pattern)
            continue
        if len(idx) == 1:
            label = str(idx[0])
        elif idx == list(range(idx[0], idx[-1] + 1)):
            label = f"[{idx[0]}-{idx[-1]}]"
        else:
            label = "[" + ",".join(map(str, idx)) + "]"
        out.append(pattern.replace("{}", label, 1))
    return out
